"""sim_node: the graph simulator of navq (navq_core.sim.NavEnv behind topics).

Serves ``start_episode``; for the running episode it publishes the latched instruction
and graph markers, one observation per decision step (exactly a StepInput), the walked
trajectory as a ``nav_msgs/Path``, and finally the scored ``episode_result``. It applies
each ``decision`` of the running episode and step; anything else is rejected with a
logged reason. A decision naming a node that is not on the agent's map ends the episode
as a failure (outcome ``rejected``); so does silence longer than ``decision_timeout_s``.

    ros2 run navq_ros sim_node --ros-args --params-file config/navq.yaml
"""

from __future__ import annotations

import math
import secrets
import sys
import time
from dataclasses import dataclass, field

from rclpy.node import Node

from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Path
from navq_msgs.msg import Decision, EpisodeResult, Instruction, Observation
from navq_msgs.srv import StartEpisode
from std_msgs.msg import Header
from visualization_msgs.msg import MarkerArray

from navq_core.agent.spaces import TEXT_SPACE, observation_space
from navq_core.agent.inputs import featurize
from navq_core.constants import REVERIE_MAX_STEPS
from navq_core.errors import NavqInputError
from navq_core.eval.metrics import score_episode
from navq_core.features import SceneFeatures
from navq_core.scene import Scene
from navq_core.sim.env import NavEnv
from navq_core.sim.scenes import SCENE_SOURCES, EpisodeSource, SourceConfig, make_source
from navq_core.synth.episodes import SPLIT_EPISODE_SEEDS
from navq_core.types import Action, Episode, Observation as SimObservation
from navq_ros import diagnostics, qos, topics
from navq_ros.conversions import check_decision, floats, step_to_msg
from navq_ros.markers import graph_markers, trajectory_path
from navq_ros.nodes.common import spin_node
from navq_ros.params import Param, declare_all, value

ENCODER_KINDS = ("minilm", "hash", "clip")
TIMEOUT_CHECK_S = 0.1  # how often the decision timeout is checked


def _encoder_spec(spec: str) -> str:
    kind = spec.strip().partition(":")[0]
    return "" if kind in ENCODER_KINDS else f"encoder must be a text encoder spec ({', '.join(ENCODER_KINDS)}[:...]), got {spec!r}"


PARAMS = (
    Param("scene_source", "synthetic", "where episodes come from: synthetic houses or a REVERIE-layout folder",
          read_only=True, choices=SCENE_SOURCES),
    Param("synthetic.split", "val_unseen", "synthetic split (house seeds and episode seed)", read_only=True,
          choices=tuple(SPLIT_EPISODE_SEEDS)),
    Param("synthetic.house_offset", 0, "first house: index into the split's house seeds", read_only=True, low=0, high=1_000_000),
    Param("synthetic.num_houses", 10, "number of houses", read_only=True, low=1, high=100_000),
    Param("synthetic.episodes_per_house", 2, "episodes per house", read_only=True, low=1, high=1000),
    Param("reverie.data_dir", "", "REVERIE-layout folder (connectivity/, tasks/REVERIE/...)", read_only=True),
    Param("reverie.split", "val_unseen", "REVERIE split name, e.g. val_seen", read_only=True),
    Param("reverie.scans", (), "only these scans (unset = all)", read_only=True),
    Param("reverie.max_episodes", 0, "a seeded subset of this many episodes (0 = all)", read_only=True, low=0, high=10_000_000),
    Param("encoder", "minilm", "text encoder spec of the view and object features: the agent checkpoint's "
          "(minilm, hash, hash:<dim>, clip:<model>:<weights>)", read_only=True, check=_encoder_spec),
    Param("max_steps", REVERIE_MAX_STEPS, "decision budget per episode (REVERIE 15, SOON 20); applies to the next episode",
          low=1, high=1000),
    Param("decision_timeout_s", 30.0, "end the episode as a failure when no decision comes for this long (0 = wait forever)",
          low=0.0, high=86_400.0),
    Param("min_listeners", 1, "refuse start_episode while fewer subscribers than this get observation (1: the agent; "
          "a driver that also listens, and the Q-model, count too)", low=0, high=1000),
    Param("frame_id", "map", "frame of every pose, path and marker"),
    Param("diagnostics_period_s", 1.0, "period of the /diagnostics status", read_only=True, low=0.1, high=3600.0),
)


@dataclass
class _Run:
    """The running episode."""

    episode_id: str
    index: int
    episode: Episode
    scene: Scene
    features: SceneFeatures
    env: NavEnv
    started: float  # monotonic
    sent_at: float  # monotonic time the current observation went out
    round_trips: list[float] = field(default_factory=list)  # ms, observation out -> decision in, per decision applied


class SimNode(Node):
    """Runs one episode at a time on the configured scenes."""

    def __init__(self, **kwargs) -> None:
        super().__init__("sim_node", **kwargs)
        declare_all(self, PARAMS)
        from navq_core.encoders import default_cache_dir, make_text_encoder

        self.source: EpisodeSource = make_source(self._source_config())
        self.encoder = make_text_encoder(value(self, "encoder"), cache_dir=default_cache_dir())
        self._run: _Run | None = None
        self._runs = 0  # episodes started
        self._session = secrets.token_hex(3)  # with _runs, makes episode ids unique across restarts too
        self._next_index = 0
        self._marked_episode: str | None = None
        self._outcomes: dict[str, int] = {}
        self._rejected = 0
        self._steps = diagnostics.Stats()  # observation -> decision round trips

        self._instruction_pub = self.create_publisher(Instruction, topics.INSTRUCTION, qos.LATCHED)
        self._obs_pub = self.create_publisher(Observation, topics.OBSERVATION, qos.STEP)
        self._result_pub = self.create_publisher(EpisodeResult, topics.EPISODE_RESULT, qos.STEP)
        self._path_pub = self.create_publisher(Path, topics.TRAJECTORY, qos.VIEW)
        self._markers_pub = self.create_publisher(MarkerArray, topics.GRAPH_MARKERS, qos.LATCHED)
        self._diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, qos.VIEW)
        self._decision_sub = self.create_subscription(Decision, topics.DECISION, self._on_decision, qos.STEP)
        self._start_srv = self.create_service(StartEpisode, topics.START_EPISODE, self._on_start)
        self._timeout_timer = self.create_timer(TIMEOUT_CHECK_S, self._check_timeout)
        self._diag_timer = self.create_timer(value(self, "diagnostics_period_s"), self._publish_diagnostics)
        self.get_logger().info(f"ready: {len(self.source)} episodes from {self.source.name}, features {self.encoder.name}")

    def _source_config(self) -> SourceConfig:
        return SourceConfig(
            kind=value(self, "scene_source"),
            split=value(self, "synthetic.split"),
            house_offset=value(self, "synthetic.house_offset"),
            num_houses=value(self, "synthetic.num_houses"),
            episodes_per_house=value(self, "synthetic.episodes_per_house"),
            data_dir=value(self, "reverie.data_dir"),
            reverie_split=value(self, "reverie.split"),
            scans=tuple(value(self, "reverie.scans")),
            max_episodes=value(self, "reverie.max_episodes"),
        )

    # ------------------------------------------------------------------ start
    def _on_start(self, request: StartEpisode.Request, response: StartEpisode.Response) -> StartEpisode.Response:
        response.num_episodes = len(self.source)
        if self._run is not None:
            response.message = f"episode {self._run.episode_id} is running (step {self._run.env.steps})"
            return response
        listeners, needed = self._obs_pub.get_subscription_count(), value(self, "min_listeners")
        if listeners < needed:
            response.message = f"{listeners} of {needed} subscribers of '{self._obs_pub.topic_name}' are up (is agent_node?)"
            return response
        try:
            index = self._pick(request)
        except NavqInputError as err:
            response.message = str(err)
            return response
        episode = self.source.episodes[index]
        try:
            self._begin(index, episode)
        except (NavqInputError, ValueError, KeyError) as err:  # a broken scene must not take the node down
            self.get_logger().error(f"cannot start episode {episode.instr_id}: {err}")
            self._run = None
            response.message = f"cannot start episode {episode.instr_id}: {err}"
            return response
        response.accepted = True
        response.episode_id = self._run.episode_id
        response.instr_id = episode.instr_id
        response.index = index
        response.message = f"started {episode.instr_id} in {episode.scan}"
        return response

    def _pick(self, request: StartEpisode.Request) -> int:
        if request.instr_id:
            return self.source.index_of(request.instr_id)
        if request.index < 0:
            return self._next_index % len(self.source)
        if request.index >= len(self.source):
            raise NavqInputError(f"episode index {request.index} out of range (0-{len(self.source) - 1})", "start_episode")
        return int(request.index)

    def _begin(self, index: int, episode: Episode) -> None:
        scene = self.source.scene(episode.scan)
        features = self.source.features(episode.scan, self.encoder)
        env = NavEnv(scene, episode, value(self, "max_steps"))
        obs = env.reset()
        self._runs += 1
        now = time.monotonic()
        run = _Run(f"{episode.instr_id}#{self._runs}.{self._session}", index, episode, scene, features, env, now, now)
        self._run = run
        self._next_index = index + 1
        stamp = self.get_clock().now().to_msg()
        frame = value(self, "frame_id")
        self._markers_pub.publish(graph_markers(scene.graph, episode.goal_viewpoints, episode.start, frame, stamp))
        self._instruction_pub.publish(Instruction(
            header=Header(stamp=stamp, frame_id=frame), episode_id=run.episode_id, step=0, instr_id=episode.instr_id, scan=episode.scan,
            text=episode.instruction, feature_space=observation_space(TEXT_SPACE, self.encoder.name), max_steps=env.max_steps))
        self.get_logger().info(f"episode {run.episode_id} (index {index}): {episode.instruction!r}")
        self._publish_observation(run, obs)

    # ------------------------------------------------------------------ steps
    def _publish_observation(self, run: _Run, obs: SimObservation) -> None:
        step = featurize(obs, run.features, self.encoder)
        msg = step_to_msg(step, run.episode_id, object_names=[o.name for o in obs.view.objects], frame_id=value(self, "frame_id"))
        self._publish_path(run)  # first: the path is not on the observation -> decision critical path
        msg.header.stamp = self.get_clock().now().to_msg()  # the latency clock starts here
        run.sent_at = time.monotonic()
        self._obs_pub.publish(msg)

    def _publish_path(self, run: _Run) -> None:
        stamp = self.get_clock().now().to_msg()
        self._path_pub.publish(trajectory_path(run.scene.graph, run.env.trajectory, run.episode.heading, value(self, "frame_id"), stamp))

    def _reject(self, reason: str) -> None:
        self._rejected += 1
        self.get_logger().warning(f"rejected decision: {reason}")

    def _on_decision(self, msg: Decision) -> None:
        run = self._run
        if run is None or msg.episode_id != run.episode_id:
            current = "none is running" if run is None else f"the running one is {run.episode_id}"
            self._reject(f"stale episode id {msg.episode_id!r} ({current})")
            return
        if msg.step != run.env.steps:
            self._reject(f"episode {run.episode_id}: decision for step {msg.step}, the current step is {run.env.steps}")
            return
        round_trip = 1e3 * (time.monotonic() - run.sent_at)
        self._steps.add(round_trip)
        try:
            check_decision(msg)
        except NavqInputError as err:
            self._reject(str(err))
            self._end(run, "rejected", str(err))
            return
        known = run.env.known_nodes()
        if not msg.stop and msg.waypoint_id not in known:
            reason = f"unknown waypoint {msg.waypoint_id!r}: not on the agent's map of {run.episode.scan}"
            self._reject(f"episode {run.episode_id} step {msg.step}: {reason}")
            self._end(run, "rejected", reason)
            return
        run.round_trips.append(round_trip)
        action = Action(None, msg.object_id or None) if msg.stop else Action(msg.waypoint_id)
        obs = run.env.step(action)
        if obs is not None:
            self._publish_observation(run, obs)
            return
        if not msg.stop:  # the budget ran out: go where the agent last said it would end
            target = msg.fallback_waypoint_id or None
            if target is not None and target not in known:
                self.get_logger().warning(f"episode {run.episode_id}: fallback {target!r} is not on the agent's map; staying")
                target = None
            run.env.finish(target, msg.fallback_object_id or None)
        self._end(run, "stopped" if msg.stop else "budget")

    def _check_timeout(self) -> None:
        run = self._run
        limit = value(self, "decision_timeout_s")
        if run is None or limit <= 0.0 or time.monotonic() - run.sent_at < limit:
            return
        reason = f"no decision for step {run.env.steps} within {limit:g} s"
        self.get_logger().error(f"episode {run.episode_id}: {reason}")
        self._end(run, "timeout", reason)

    # ------------------------------------------------------------------ end
    def _end(self, run: _Run, outcome: str, reason: str = "") -> None:
        env, episode = run.env, run.episode
        msg = EpisodeResult(
            header=Header(stamp=self.get_clock().now().to_msg(), frame_id=value(self, "frame_id")), episode_id=run.episode_id,
            step=env.steps, instr_id=episode.instr_id, scan=episode.scan, trajectory=list(env.trajectory),
            pred_object_id=env.pred_obj_id or "", outcome=outcome, reason=reason, stopped=outcome == "stopped",
            tl=math.nan, ne=math.nan, shortest=math.nan, round_trip_ms=floats(run.round_trips))
        try:
            result = score_episode(episode, run.scene.graph, env.trajectory, env.pred_obj_id)
        except NavqInputError as err:  # e.g. a test split without ground truth
            msg.reason = msg.reason or f"not scored: {err}"
        else:
            msg.oracle_success = result.oracle_success
            msg.tl = math.nan if result.tl is None else result.tl
            msg.ne = math.nan if result.ne is None else result.ne
            msg.shortest = result.shortest
            if outcome in ("stopped", "budget"):  # a rejected / timed-out episode is a failure
                msg.success, msg.rgs, msg.spl, msg.rgspl = result.success, result.rgs, result.spl, result.rgspl
        self._run = None
        self._outcomes[outcome] = self._outcomes.get(outcome, 0) + 1
        self._publish_path(run)
        self._result_pub.publish(msg)
        self.get_logger().info(
            f"episode {run.episode_id} {outcome}: success {int(msg.success)} spl {msg.spl:.2f} rgs {int(msg.rgs)} "
            f"tl {msg.tl:.2f} m, {len(env.trajectory)} viewpoints in {time.monotonic() - run.started:.2f} s"
            + (f" ({reason})" if reason else ""))

    def abort(self, reason: str) -> None:
        """End a running episode as a failure (node shutdown)."""
        if self._run is not None:
            self._end(self._run, "aborted", reason)

    # ------------------------------------------------------------------ diagnostics
    def _publish_diagnostics(self) -> None:
        run = self._run
        values = {
            "episodes_total": str(len(self.source)),
            "episodes_run": str(self._runs),
            "running": run.episode_id if run else "",
            "step": str(run.env.steps) if run else "",
            "rejected_decisions": str(self._rejected),
            **{f"outcome_{k}": str(v) for k, v in sorted(self._outcomes.items())},
            **self._steps.values("round_trip"),
        }
        message = f"running {run.episode_id}" if run else "idle"
        status = diagnostics.status(f"{self.get_fully_qualified_name()}: simulator", "navq", diagnostics.OK, message, values)
        self._diag_pub.publish(diagnostics.array(self.get_clock().now().to_msg(), [status]))


def main(args: list[str] | None = None) -> int:
    return spin_node(args, "sim_node", __doc__, PARAMS, SimNode, lambda node: node.abort("sim_node shutting down"))


if __name__ == "__main__":
    sys.exit(main())
