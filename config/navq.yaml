# ROS 2 parameters of the navq nodes (one file for all three):
#   ros2 run navq_ros sim_node --ros-args --params-file config/navq.yaml
#   navq launch --params config/navq.yaml --checkpoint my_runs/agent/best.pt
# package://navq_ros/PATH is a file navq_ros installs (share/navq_ros/PATH), so these defaults work
# from any directory; any other path is relative to the working directory of the node.
# `<node> --help` lists each node's parameters with their ranges.
# Keys are /**/<node>: they reach the node in any namespace (navq launch --namespace, the launch
# files' namespace:=); a bare `sim_node:` key reaches only /sim_node.
/**/sim_node:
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
    reverie.observations: bbox       # the agent checkpoint's observation model: bbox | sightline:RANGE (navq launch sets it from --checkpoint)
    encoder: minilm                  # the agent checkpoint's text encoder (navq launch sets it from --checkpoint)
    max_steps: 15                    # decision budget (REVERIE 15, SOON 20)
    decision_timeout_s: 30.0         # end an episode as a failure after this long without a decision (0 = never)
    min_listeners: 1                 # refuse start_episode until this many subscribers get observations
    frame_id: map
    diagnostics_period_s: 1.0

/**/qmodel_node:
  ros__parameters:
    checkpoint: package://navq_ros/checkpoints/synthetic/navq.pt   # agent checkpoint (embedded Q-model) or qmodel.pt
    device: cpu
    threads: 1
    future_beside: true              # also run the agent's FE here (agent checkpoint with FE): agent_node only fuses
    max_sessions: 8                  # episodes whose Q-model state is kept
    executor: single                 # single | multi (inference group on a MultiThreadedExecutor; see qmodel_node --help)
    autostart: true                  # configure + activate at start-up (false: lifecycle transitions)
    diagnostics_period_s: 1.0

/**/agent_node:
  ros__parameters:
    checkpoint: package://navq_ros/checkpoints/synthetic/navq.pt   # navq.pt (NavQ) or baseline.pt (history-only)
    device: cpu
    threads: 1
    q_deadline_ms: 500.0             # wait this long for Q-features, then decide history-only
    publish_goal_pose: false         # robot: send each chosen waypoint to Nav2 on goal_pose
    goal_frame_id: map
    autostart: true
    diagnostics_period_s: 1.0

# ---- On a robot: map_bridge_node replaces sim_node (README, "Run it on your robot") ----
/**/map_bridge_node:
  ros__parameters:
    map: ""                          # the robot's map: Nav2 route-graph GeoJSON or LCAS tmap2 YAML (required)
    frame_id: ""                     # "" = the map file's frame
    mode: labels                     # labels (detector labels -> text: the shipped agents) | clip (camera images)
    encoder: minilm                  # labels mode: the agent checkpoint's text encoder (navq launch sets it from --checkpoint)
    clip.model: ViT-B-32             # clip mode: open_clip architecture ...
    clip.weights: ""                 # ... and its local weights file (never downloaded)
    clip.allow_random: false         # random weights: tests only
    cameras: ["camera/image_raw:0:0"]    # clip mode: topic:yaw_offset_deg:pitch_deg per camera
    panorama_rows: [down, level, up] # rows the sensors cover; clip mode copies them into the missing ones
    panorama_timeout_s: 5.0          # then fill the missing views
    min_score: 0.0                   # labels mode: ignore weaker detections
    sight_range_m: 0.0               # labels mode: ignore farther detections (m; 0 = all); navq launch --checkpoint sets a sightline checkpoint's range
    distance_words: false            # with sight_range_m > 0: "across the room" before detections beyond 3 m (a distance-words checkpoint; navq launch sets it)
    pose_topic: amcl_pose            # the robot pose in the map frame ...
    pose_type: amcl                  # ... as amcl (PoseWithCovarianceStamped) | odom (Odometry) | pose (PoseStamped)
    goal_interface: topic            # topic: goal_pose (bt_navigator) | action: NavigateToPose (needs nav2_msgs)
    arrival_tolerance_m: 0.3
    match_z: false                   # true: heights count too (multi-floor maps with z in the poses)
    arrival_timeout_s: 60.0          # a leg not reached in this long blocks its edge; the agent replans
    max_steps: 15
    decision_timeout_s: 60.0
    min_listeners: 1
    diagnostics_period_s: 1.0

/**/fake_robot_node:                     # the stand-in robot of navq robot-demo and the tests
  ros__parameters:
    map: ""                          # the map it drives on (navq robot-demo writes it)
    house_seed: -1                   # the synthetic house it is in
    start_node: ""
    speed_mps: 2.0                   # 0 = a robot that never moves
    rate_hz: 20.0
    sensor_period_s: 0.5
    labels: true                     # per-view object labels on detections
    camera: false                    # turn in place, rendered images on camera/image_raw
    image_size: 96
    frame_id: map
