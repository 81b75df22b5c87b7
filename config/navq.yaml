# ROS 2 parameters of the navq nodes (one file for all three):
#   ros2 run navq_ros sim_node --ros-args --params-file config/navq.yaml
#   navq launch --params config/navq.yaml --checkpoint checkpoints/synthetic/navq.pt
# `<node> --help` lists each node's parameters with their ranges.
sim_node:
  ros__parameters:
    scene_source: synthetic          # synthetic | reverie
    synthetic.split: val_unseen      # train | val_seen | val_unseen | test_unseen
    synthetic.house_offset: 0        # first house: index into the split's seeds
    synthetic.num_houses: 10
    synthetic.episodes_per_house: 2
    reverie.data_dir: ""             # a REVERIE-layout folder (scene_source: reverie)
    reverie.split: val_unseen
    # reverie.scans: [8194nk5LbLH]   # only these scans (unset = all)
    reverie.max_episodes: 0          # a seeded subset (0 = all)
    encoder: minilm                  # the agent checkpoint's text encoder (navq launch sets it from --checkpoint)
    max_steps: 15                    # decision budget (REVERIE 15, SOON 20)
    decision_timeout_s: 30.0         # end an episode as a failure after this long without a decision (0 = never)
    min_listeners: 1                 # refuse start_episode until this many subscribers get observations
    frame_id: map
    diagnostics_period_s: 1.0

qmodel_node:
  ros__parameters:
    checkpoint: checkpoints/synthetic/navq.pt   # agent checkpoint (embedded Q-model) or qmodel.pt
    device: cpu
    threads: 1
    max_sessions: 8                  # episodes whose Q-model state is kept
    executor: single                 # single | multi (inference group on a MultiThreadedExecutor; see qmodel_node --help)
    autostart: true                  # configure + activate at start-up (false: lifecycle transitions)
    diagnostics_period_s: 1.0

agent_node:
  ros__parameters:
    checkpoint: checkpoints/synthetic/navq.pt   # navq.pt (NavQ) or baseline.pt (history-only)
    device: cpu
    threads: 1
    q_deadline_ms: 500.0             # wait this long for Q-features, then decide history-only
    publish_goal_pose: false         # robot: send each chosen waypoint to Nav2 on goal_pose
    goal_frame_id: map
    autostart: true
    diagnostics_period_s: 1.0
