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

import sys
import time
from dataclasses import dataclass

from rclpy.node import Node

from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Path
from navq_msgs.msg import Decision, EpisodeResult
from navq_msgs.srv import StartEpisode
from std_msgs.msg import Header
from visualization_msgs.msg import MarkerArray

from navq_core.agent.spaces import TEXT_SPACE, image_space, observation_space
from navq_core.agent.inputs import featurize
from navq_core.constants import REVERIE_MAX_STEPS
from navq_core.episode import EpisodeLedger, Outcome
from navq_core.errors import NavqInputError
from navq_core.features import SceneFeatures
from navq_core.observations import BBOX, parse_observations
from navq_core.observations.duet import DUET_VIEW_DIM, DUET_VIEW_MODEL, ImageObservations, valid_model_name
from navq_core.scene import Scene
from navq_core.sim.env import NavEnv
from navq_core.sim.scenes import SCENE_SOURCES, EpisodeSource, SourceConfig, make_source
from navq_core.synth.episodes import SPLIT_EPISODE_SEEDS
from navq_core.types import Episode, Observation as SimObservation
from navq_ros import diagnostics, qos, topics
from navq_ros.conversions import result_to_msg
from navq_ros.episode_pub import EpisodePublisher
from navq_ros.markers import graph_markers, trajectory_path
from navq_ros.nodes.common import draining_subscription, spin_node
from navq_ros.params import DIAGNOSTICS_PERIOD, Param, TypedParams
from navq_ros.sources import DECISION_SOURCE

ENCODER_KINDS = ("minilm", "hash", "clip")
TIMEOUT_CHECK_S = 0.1  # how often the decision timeout is checked


def _encoder_spec(spec: str) -> str:
    kind = spec.strip().partition(":")[0]
    return "" if kind in ENCODER_KINDS else f"encoder must be a text encoder spec ({', '.join(ENCODER_KINDS)}[:...]), got {spec!r}"


def _observations_spec(spec: str) -> str:
    try:
        parse_observations(spec)
    except NavqInputError as err:
        return str(err)
    return ""


def _view_model_spec(name: str) -> str:
    return "" if valid_model_name(name) else f"view_model {name!r}: letters, digits, '.', '_' and '-' only"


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
    Param("reverie.observations", "bbox", "the views' observation model: bbox (REVERIE's 3 m boxes), sightline or sightline:RANGE "
          "(what a camera sees within RANGE m; :distance-words adds 'across the room'): the agent checkpoint's (navq launch --checkpoint sets it)", read_only=True,
          check=_observations_spec),
    Param("reverie.view_features", "", "an image agent's DUET-layout view-feature HDF5 file (\"\": text observations only); "
          "the views' texts then go along as the Q-model's text space (Observation.q_data)", read_only=True),
    Param("reverie.object_features", "", "an image agent's DUET-layout object-feature HDF5 file (directions, sizes, obj_ids)",
          read_only=True),
    Param("reverie.view_feat_dim", DUET_VIEW_DIM, "columns kept per image row: the image agent's view_dim (navq launch --checkpoint sets it)",
          read_only=True, low=1, high=100_000),
    Param("reverie.view_model", DUET_VIEW_MODEL, "the image model that made the files: the image agent's (navq launch --checkpoint sets it)",
          read_only=True, check=_view_model_spec),
    Param("encoder", "minilm", "text encoder spec of the view and object features: the agent checkpoint's "
          "(minilm, hash, hash:<dim>, clip:<model>:<weights>)", read_only=True, check=_encoder_spec),
    Param("max_steps", REVERIE_MAX_STEPS, "decision budget per episode (REVERIE 15, SOON 20); applies to the next episode",
          low=1, high=1000),
    Param("decision_timeout_s", 30.0, "end the episode as a failure when no decision comes for this long (0 = wait forever)",
          low=0.0, high=86_400.0),
    Param("min_listeners", 1, "refuse start_episode while fewer subscribers than this get observation (1: the agent; "
          "a driver that also listens, and the Q-model, count too)", low=0, high=1000),
    Param("frame_id", "map", "frame of every pose, path and marker"),
    DIAGNOSTICS_PERIOD,
    DECISION_SOURCE,
)


@dataclass(frozen=True)
class SimParams:
    """PARAMS as one value (``a.b`` -> ``a_b``), rebuilt after every accepted set."""

    scene_source: str
    synthetic_split: str
    synthetic_house_offset: int
    synthetic_num_houses: int
    synthetic_episodes_per_house: int
    reverie_data_dir: str
    reverie_split: str
    reverie_scans: tuple[str, ...]
    reverie_max_episodes: int
    reverie_observations: str
    reverie_view_features: str
    reverie_object_features: str
    reverie_view_feat_dim: int
    reverie_view_model: str
    encoder: str
    max_steps: int
    decision_timeout_s: float
    min_listeners: int
    frame_id: str
    diagnostics_period_s: float
    decision_source: str

    def source(self) -> SourceConfig:
        return SourceConfig(kind=self.scene_source, split=self.synthetic_split, house_offset=self.synthetic_house_offset,
                            num_houses=self.synthetic_num_houses, episodes_per_house=self.synthetic_episodes_per_house,
                            data_dir=self.reverie_data_dir, reverie_split=self.reverie_split, scans=self.reverie_scans,
                            max_episodes=self.reverie_max_episodes, observations=self.reverie_observations, image=self.image())

    def image(self) -> ImageObservations | None:
        """An image agent's observations (None: text only)."""
        if not (self.reverie_view_features or self.reverie_object_features):
            return None
        if self.scene_source != "reverie":
            raise NavqInputError("reverie.view_features / object_features are for scene_source reverie", "sim_node")
        if not (self.reverie_view_features and self.reverie_object_features):
            raise NavqInputError("image observations need both reverie.view_features and reverie.object_features", "sim_node")
        return ImageObservations(self.reverie_view_features, self.reverie_object_features, self.reverie_view_feat_dim, self.reverie_view_model)


@dataclass
class _Run:
    """The running episode's scene side (its books, ids and step are the ledger's)."""

    index: int
    episode: Episode
    scene: Scene
    features: SceneFeatures
    env: NavEnv


class SimNode(Node):
    """Runs one episode at a time on the configured scenes."""

    def __init__(self, **kwargs) -> None:
        super().__init__("sim_node", **kwargs)
        self.params = TypedParams(self, PARAMS, SimParams)
        from navq_core.encoders import default_cache_dir, make_text_encoder

        p = self.params.current
        self.source: EpisodeSource = make_source(p.source())
        self.encoder = make_text_encoder(p.encoder, cache_dir=default_cache_dir())
        self.ledger = EpisodeLedger()
        self._run: _Run | None = None  # set exactly while the ledger has an episode running
        self._next_index = 0
        self._steps = diagnostics.Stats()  # observation -> decision round trips

        self._episode_pub = EpisodePublisher(self, self.ledger)  # instruction + observations (navq_ros/episode_pub.py)
        self._result_pub = self.create_publisher(EpisodeResult, topics.EPISODE_RESULT, qos.STEP)
        self._path_pub = self.create_publisher(Path, topics.TRAJECTORY, qos.VIEW)
        self._markers_pub = self.create_publisher(MarkerArray, topics.GRAPH_MARKERS, qos.LATCHED)
        self._diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, qos.VIEW)
        self._rejections = diagnostics.RejectionLog(self.get_logger().warning)
        screen = self._episode_pub.decision_screen(lambda: self.params.current.decision_source, self._rejections)
        self._decision_sub = draining_subscription(self, Decision, topics.DECISION, self._on_decision, qos.STEP_IN, screen=screen)
        self._start_srv = self.create_service(StartEpisode, topics.START_EPISODE, self._on_start)
        self._timeout_timer = self.create_timer(TIMEOUT_CHECK_S, self._check_timeout)
        self._diag_timer = self.create_timer(p.diagnostics_period_s, self._publish_diagnostics)
        self.get_logger().info(f"ready: {len(self.source)} episodes from {self.source.name}, features {self.encoder.name}")

    # ------------------------------------------------------------------ start
    def _on_start(self, request: StartEpisode.Request, response: StartEpisode.Response) -> StartEpisode.Response:
        response.num_episodes = len(self.source)
        pub = self._episode_pub
        refusal = self.ledger.refusal(pub.listeners, self.params.current.min_listeners, pub.observation_topic)
        if refusal:
            response.message = refusal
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
            self.ledger.discard()
            self._run = None
            response.message = f"cannot start episode {episode.instr_id}: {err}"
            return response
        response.accepted = True
        response.episode_id = self.ledger.running.episode_id
        response.instr_id = episode.instr_id
        response.index = index
        response.message = f"started {episode.instr_id} in {episode.scan}"
        return response

    def _pick(self, request: StartEpisode.Request) -> int:
        if request.index < -1:  # topics.PROBE_INDEX among them: always refused
            raise NavqInputError(f"episode index {request.index} is not -1 (the next) or 0-{len(self.source) - 1}", "start_episode")
        if request.instr_id:
            return self.source.index_of(request.instr_id)
        if request.index < 0:
            return self._next_index % len(self.source)
        if request.index >= len(self.source):
            raise NavqInputError(f"episode index {request.index} out of range (0-{len(self.source) - 1})", "start_episode")
        return int(request.index)

    def _begin(self, index: int, episode: Episode) -> None:
        p = self.params.current
        scene = self.source.scene(episode.scan)
        features = self.source.features(episode.scan, self.encoder)
        env = NavEnv(scene, episode, p.max_steps)
        obs = env.reset()
        run = self.ledger.begin(episode.instr_id, env, time.monotonic(), ground_truth=episode)
        self._run = _Run(index, episode, scene, features, env)
        self._next_index = index + 1
        stamp = self.get_clock().now().to_msg()
        self._markers_pub.publish(graph_markers(scene.graph, episode.goal_viewpoints, episode.start, p.frame_id, stamp))
        self._episode_pub.instruction(run.episode_id, episode.instr_id, episode.scan, episode.instruction, self._feature_space(),
                                      env.max_steps, p.frame_id, stamp)
        self.get_logger().info(f"episode {run.episode_id} (index {index}): {episode.instruction!r}")
        self._publish_observation(obs)

    def _feature_space(self) -> str:
        """The announced observation space: the encoder's, and the REVERIE observation model (synthetic houses: their own)."""
        p = self.params.current
        observations = p.reverie_observations if p.scene_source == "reverie" else BBOX
        space = observation_space(TEXT_SPACE, self.encoder.name, parse_observations(observations).name)
        image = p.image()
        return space if image is None else image_space(image.name, space)

    # ------------------------------------------------------------------ steps
    def _publish_observation(self, obs: SimObservation) -> None:
        run = self._run
        step = featurize(obs, run.features, self.encoder)
        self._publish_path()  # first: the path is not on the observation -> decision critical path
        self._episode_pub.observation(step, self.ledger.running.episode_id, [o.name for o in obs.view.objects],
                                      self.params.current.frame_id)

    def _publish_path(self) -> None:
        run = self._run
        self._path_pub.publish(trajectory_path(run.scene.graph, run.env.trajectory, run.episode.heading, self.params.current.frame_id,
                                               self.get_clock().now().to_msg()))

    def _on_decision(self, msg: Decision) -> None:
        taken = self._episode_pub.take_decision(msg, self.params.current.decision_source, self._rejections)
        if taken is None:
            return
        decision, verdict = taken
        if verdict.round_trip_ms is not None:
            self._steps.add(verdict.round_trip_ms)
        if not verdict.accepted:
            if verdict.ends:
                self._end(Outcome.REJECTED, verdict.end_reason)
            return
        env = self._run.env
        obs = env.step(decision.action)
        if obs is not None:
            self._publish_observation(obs)
            return
        if not decision.action.is_stop:  # the budget ran out: go where the agent last said it would end
            _, warning = env.end_at_budget(decision.fallback)
            if warning:
                self.get_logger().warning(f"episode {self.ledger.running.episode_id}: {warning}")
        self._end(Outcome.STOPPED if decision.action.is_stop else Outcome.BUDGET)

    def _check_timeout(self) -> None:
        reason = self.ledger.overdue(time.monotonic(), self.params.current.decision_timeout_s)
        if reason:
            self.get_logger().error(f"episode {self.ledger.running.episode_id}: {reason}")
            self._end(Outcome.TIMEOUT, reason)

    # ------------------------------------------------------------------ end
    def _end(self, outcome: Outcome, reason: str = "") -> None:
        end = self.ledger.end(outcome, time.monotonic(), reason)
        self._publish_path()
        self._run = None
        self._result_pub.publish(result_to_msg(end, Header(stamp=self.get_clock().now().to_msg(), frame_id=self.params.current.frame_id)))
        self.get_logger().info(
            f"episode {end.episode_id} {outcome}: success {int(end.success)} spl {end.spl:.2f} rgs {int(end.rgs)} "
            f"tl {end.tl:.2f} m, {len(end.trajectory)} viewpoints in {end.elapsed_s:.2f} s" + (f" ({reason})" if reason else ""))

    def abort(self, reason: str) -> None:
        """End a running episode as a failure (node shutdown)."""
        if self.ledger.running is not None:
            self._end(Outcome.ABORTED, reason)

    # ------------------------------------------------------------------ diagnostics
    def _publish_diagnostics(self) -> None:
        self._rejections.flush()
        run = self.ledger.running
        values = {
            "episodes_total": str(len(self.source)),
            "episodes_run": str(self.ledger.runs),
            "running": run.episode_id if run else "",
            "step": str(run.walk.steps) if run else "",
            **self._rejections.values(),
            **self.ledger.outcome_values(),
            **self._steps.values("round_trip"),
        }
        message = f"running {run.episode_id}" if run else "idle"
        status = diagnostics.status(f"{self.get_fully_qualified_name()}: simulator", "navq", diagnostics.OK, message, values)
        self._diag_pub.publish(diagnostics.array(self.get_clock().now().to_msg(), [status]))


def main(args: list[str] | None = None) -> int:
    return spin_node(args, "sim_node", __doc__, PARAMS, SimNode, lambda node: node.abort("sim_node shutting down"))


if __name__ == "__main__":
    sys.exit(main())
