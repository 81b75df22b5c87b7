"""``navq robot-demo``: the robot path end to end, here: fake robot + map bridge + Q-model + agent.

For each synthetic unseen house it writes the house's map as a Nav2 route-graph GeoJSON,
starts fake_robot_node in that house and map_bridge_node on that map (labels or clip
mode), and runs the house's episodes: the robot is put on the episode's start through
``initialpose``, the instruction goes to ``start_episode``, every move is driven through
``goal_pose`` and detected on arrival. Episodes are scored against the houses' ground
truth here (a robot map has none). ``compare_sim`` runs the same episodes through sim_node
afterwards, with the same agent processes, and reports both.
"""

from __future__ import annotations

import json
import math
import tempfile
from pathlib import Path
from typing import NamedTuple

import numpy as np
from rclpy.qos import QoSProfile

from geometry_msgs.msg import PoseStamped, PoseWithCovariance, PoseWithCovarianceStamped
from std_msgs.msg import Header

from navq_core.errors import CommandInterrupted, NavqInputError
from navq_core.eval.metrics import EpisodeResult as ScoredEpisode
from navq_core.eval.metrics import format_metrics, summarize
from navq_core.process import Bringup
from navq_core.sim.scenes import synthetic_source
from navq_core.types import Episode
from navq_ros import qos, topics
from navq_ros.conversions import pose
from navq_ros.demo import STARTUP_TIMEOUT_S, _sink, needs_q_model, resolve_checkpoint, score_trace
from navq_ros.driver import EpisodeDriver, EpisodeTrace, ros_session
from navq_ros.launcher import launch_specs

MODES = ("labels", "clip")
PLACE_TIMEOUT_S = 30.0  # the fake robot confirms a teleport on amcl_pose well within this
SETTLE_S = 0.3  # after the robot's pose is confirmed: the bridge gets the same sample
EPISODE_TIMEOUT_S = 300.0  # a 15-step episode at demo speed, panoramas and encoding included


class RobotDriver(EpisodeDriver):
    """EpisodeDriver that can also put the fake robot somewhere (initialpose) and see it there."""

    def __init__(self, name: str = "navq_robot_driver", **kwargs) -> None:
        super().__init__(name, **kwargs)
        self._place_pub = self.create_publisher(PoseWithCovarianceStamped, topics.INITIAL_POSE, qos.VIEW)
        self._pose: np.ndarray | None = None
        self.goals = 0  # goal_pose messages seen (what Nav2 would get)
        self.create_subscription(PoseWithCovarianceStamped, topics.ROBOT_POSE, self._on_pose, QoSProfile(depth=50))
        self.create_subscription(PoseStamped, topics.GOAL_POSE, self._on_goal, qos.VIEW)

    def _on_goal(self, msg: PoseStamped) -> None:
        self.goals += 1

    def _on_pose(self, msg: PoseWithCovarianceStamped) -> None:
        p = msg.pose.pose.position
        self._pose = np.array([p.x, p.y, p.z])

    def place(self, position: np.ndarray, heading: float, frame: str = "map") -> None:
        """Teleport the fake robot and wait until its pose says it is there."""
        msg = PoseWithCovarianceStamped(header=Header(stamp=self.get_clock().now().to_msg(), frame_id=frame),
                                        pose=PoseWithCovariance(pose=pose(position, heading)))

        def there() -> bool:
            return self._pose is not None and float(np.linalg.norm(self._pose - position)) < 1e-3

        self._pose = None  # only a pose that comes from now on counts (the last one may be a dead robot's)
        for _ in range(int(PLACE_TIMEOUT_S / 0.5)):
            self._place_pub.publish(msg)
            if self.spin_until(there, 0.5):
                self.spin_for(SETTLE_S)
                return
        raise TimeoutError(f"the robot did not report the pose {position.round(2).tolist()} within {PLACE_TIMEOUT_S:g} s")


class _Done(NamedTuple):
    """A finished episode: its trace, the episode and the REVERIE scorer's result (scored once)."""

    trace: EpisodeTrace
    episode: Episode
    scored: ScoredEpisode


def run_robot_demo(episodes: int = 4, checkpoint: Path | None = None, mode: str = "labels", split: str = "val_unseen",
                   episodes_per_house: int = 2, speed_mps: float = 5.0, compare_sim: bool = False, metrics: Path | None = None,
                   params: Path | None = None, bridge: dict | None = None, robot: dict | None = None,
                   verbose: bool = False, tags: dict | None = None) -> dict:
    """Run ``episodes`` episodes on the robot path; print and return the summary (see the module docstring);
    ``tags`` join it (the run's ROS domain: navq_ros.isolation).

    ``bridge`` / ``robot``: extra map_bridge_node / fake_robot_node parameters.
    """
    from navq_core.robot.house_map import save_house_map
    from navq_core.synth import generate_house, split_seeds

    if episodes < 1:
        raise NavqInputError(f"must be >= 1, got {episodes}", "--episodes")
    if mode not in MODES:
        raise NavqInputError(f"mode must be one of {MODES}, got {mode!r}", "--mode")
    ckpt = resolve_checkpoint(checkpoint)
    with_q = needs_q_model(ckpt)
    houses = math.ceil(episodes / episodes_per_house)
    source = synthetic_source(split, 0, houses, episodes_per_house)
    runs = source.episodes[:episodes]
    seeds = split_seeds(split)[:houses]
    agents = ["qmodel_node", "agent_node"] if with_q else ["agent_node"]
    listeners = len(agents) + 1  # + this driver
    robot_traces: list[_Done] = []
    sim_traces: list[_Done] = []
    driver = None
    with tempfile.TemporaryDirectory(prefix="navq-robot-demo-") as tmp:
        tmp = Path(tmp)
        with ros_session() as own:
            interrupted = False
            try:
                # The agent side outlives the robot side and the sim side, each an episode source of its own.
                sources = {"agent_node": {"episode_sources": ["map_bridge_node", "sim_node"] if compare_sim else ["map_bridge_node"]}}
                with Bringup(launch_specs(params, str(ckpt), agents, tmp, sources), sink=_sink(verbose)) as agent_side:
                    driver = own(RobotDriver())
                    print(f"navq robot-demo: {', '.join(agents)} ({ckpt}), {mode} mode ...", flush=True)
                    for seed in seeds:
                        house = generate_house(seed)
                        todo = [e for e in runs if e.scan == house.name]
                        if not todo:
                            continue
                        map_path = save_house_map(house, tmp / f"{house.name}.geojson")
                        overrides = {
                            "map_bridge_node": {"map": str(map_path), "mode": mode, "min_listeners": listeners,
                                                "match_z": True, **(bridge or {})},  # two-floor houses: stairs stack waypoints
                            "fake_robot_node": {"map": str(map_path), "house_seed": seed, "speed_mps": speed_mps,
                                                "labels": True, "camera": mode == "clip", **(robot or {})},
                        }
                        specs = launch_specs(params, str(ckpt), ["fake_robot_node", "map_bridge_node"], tmp / house.name, overrides)
                        with Bringup(specs, sink=_sink(verbose)) as robot_side:
                            check = _checker(agent_side, robot_side)
                            driver.wait_ready(with_q, STARTUP_TIMEOUT_S, check)
                            for episode in todo:
                                driver.place(house.graph.position(episode.start), episode.heading)
                                trace = driver.run_episode(instr_id=episode.instr_id, text=episode.instruction,
                                                           timeout=EPISODE_TIMEOUT_S, check=check)
                                if trace.result.trajectory[:1] != [episode.start]:
                                    raise NavqInputError(f"episode {episode.instr_id} started at {trace.result.trajectory[:1]}, "
                                                         f"not at {episode.start}")
                                robot_traces.append(_Done(trace, episode, score_trace(trace, episode, house.graph)))
                                _report("robot", len(robot_traces), episodes, robot_traces[-1])
                    if compare_sim:
                        sim = {"scene_source": "synthetic", "synthetic.split": split, "synthetic.house_offset": 0,
                               "synthetic.num_houses": houses, "synthetic.episodes_per_house": episodes_per_house,
                               "min_listeners": listeners}
                        specs = launch_specs(params, str(ckpt), ["sim_node"], tmp / "sim", {"sim_node": sim})
                        with Bringup(specs, sink=_sink(verbose)) as sim_side:
                            check = _checker(agent_side, sim_side)
                            driver.wait_ready(with_q, STARTUP_TIMEOUT_S, check)
                            for k, episode in enumerate(runs):
                                trace = driver.run_episode(index=k, timeout=EPISODE_TIMEOUT_S, check=check)
                                sim_traces.append(_Done(trace, episode, score_trace(trace, episode, source.graph(episode.scan))))
                                _report("sim", k + 1, episodes, sim_traces[-1])
            except KeyboardInterrupt:  # Ctrl-C: the episodes that ended are still reported
                interrupted = True
            # The nodes have stopped: report before the session's teardown (see ros_session).
            if interrupted and not robot_traces:
                raise CommandInterrupted({"command": "robot-demo", "checkpoint": str(ckpt), "mode": mode, "split": split, "episodes": 0})
            summary = _summary(robot_traces, sim_traces, ckpt, mode, split, metrics, driver.goals, tags)
            if interrupted:
                print(f"interrupted after {len(robot_traces)} robot and {len(sim_traces)} sim episodes", flush=True)
                raise CommandInterrupted(summary)  # ros_session leaves as after Ctrl-C; navq prints it and exits 130
    return summary


def _checker(*bringups: Bringup):
    def check() -> None:
        for b in bringups:
            b.check()
    return check


def _report(where: str, k: int, n: int, done: _Done) -> None:
    r, result = done.trace.result, done.scored
    print(f"{where} episode {k}/{n} {r.instr_id}: {r.outcome}, success {int(result.success)}, SPL {result.spl:.2f}, "
          f"{len(r.trajectory)} waypoints", flush=True)


def _summary(robot_traces: list[_Done], sim_traces: list[_Done], ckpt: Path, mode: str, split: str, metrics: Path | None,
             goals: int, tags: dict | None = None) -> dict:
    robot = summarize([d.scored for d in robot_traces])
    houses = len({d.episode.scan for d in robot_traces})
    print(f"\nNavQ agent ({ckpt}) on {len(robot_traces)} episodes in {houses} {split} synthetic houses, through the robot path "
          f"({mode} mode)\n"
          f"{format_metrics(robot)}")
    summary: dict = {
        "command": "robot-demo", "mode": mode, "split": split, "episodes": len(robot_traces), "checkpoint": str(ckpt),
        "robot": robot.as_dict(),
        "outcomes": {o: sum(d.trace.result.outcome == o for d in robot_traces) for o in sorted({d.trace.result.outcome for d in robot_traces})},
        "goal_poses": goals,
        "history_only_steps": sum(d.trace.history_only_steps for d in robot_traces),
        **(tags or {}),
    }
    # Every trajectory and round trip: for --metrics, not for the last line.
    details = {"runs": [{"instr_id": d.episode.instr_id, "outcome": d.trace.result.outcome, "object": d.trace.result.pred_object_id,
                         "trajectory": list(d.trace.result.trajectory), "decisions": d.trace.result.step,
                         "round_trip_ms": [round(ms, 2) for ms in d.trace.result.round_trip_ms]} for d in robot_traces]}
    if sim_traces:
        sim = summarize([d.scored for d in sim_traces])
        same = sum(list(a.trace.result.trajectory) == list(b.trace.result.trajectory) for a, b in zip(robot_traces, sim_traces))
        print(f"\nthe same episodes through sim_node\n{format_metrics(sim)}\nsame trajectory in {same} of {len(sim_traces)} episodes")
        summary["sim"] = sim.as_dict()
        summary["same_trajectories"] = same
        details["sim_runs"] = [{"instr_id": d.episode.instr_id, "outcome": d.trace.result.outcome, "object": d.trace.result.pred_object_id,
                                "trajectory": list(d.trace.result.trajectory)} for d in sim_traces]
    if metrics is not None:
        metrics.parent.mkdir(parents=True, exist_ok=True)
        metrics.write_text(json.dumps({**summary, **details}, indent=1))
    return summary


__all__ = ["RobotDriver", "run_robot_demo"]
