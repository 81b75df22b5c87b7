"""agent_node: the NavQ agent (NavQAgent, batch size 1) behind topics.

It encodes each episode's latched ``instruction`` with the checkpoint's text encoder,
keeps the episode's topological map, and answers every ``observation`` with a
``decision``: the fused GE + LE + FE scores of every node of its map, the chosen
waypoint (or stop and a grounded object) and where to end if the step budget runs out.

Q-features: each observation is encoded and its history branch (GE + LE) run at once,
while qmodel_node computes the Q-features in its own process; the future branch and the
fusion run when the matching ``q_features`` arrive (if they came while the history branch
ran, they are taken straight from the subscription, without another executor turn). It
waits up to ``q_deadline_ms`` for them. If they do not come (the Q-model node is gone, or
late) it decides history-only (GE + LE through the fallback gate), sets ``history_only``
and warns (throttled). After a miss it stops waiting (degraded), so a dead Q-model costs
one deadline per episode, not one per step; the first Q-features to arrive again (or the
next episode) end that, and the next steps decide with foresight again. Malformed or stale
messages are rejected with a logged reason (counted, throttled); the node keeps going. A stale,
already-decided or wrong-sized observation is turned away by the head of its serialized bytes,
before it is deserialized (:mod:`navq_ros.cdr`), so a flood of them costs a raw take each. The waiting, the
deadline and degraded mode are :class:`navq_core.agent.qjoin.QJoin`'s; this node converts
messages, runs the agent and publishes.

FE beside the Q-model: when the ``q_features`` carry FE's outputs (qmodel_node's
``future_beside``) over this node's map, from this node's own model (the fingerprint of its
TE and FE weights), the node only fuses: FE ran in qmodel_node while the history branch ran
here (``Decision.future_beside``). Otherwise (another checkpoint there, a map that differs
because qmodel_node joined late, no FE outputs) it runs FE itself on the Q-features.

With ``publish_goal_pose`` it also sends each chosen waypoint as a
``geometry_msgs/PoseStamped`` on ``goal_pose`` (Nav2's goal input on a robot).

A lifecycle node: the checkpoint is loaded in ``on_configure`` and released in
``on_cleanup``; with ``autostart`` (default) it configures and activates itself.

    ros2 run navq_ros agent_node --ros-args --params-file config/navq.yaml

Why this file is longer than ~300 lines: it is the ROS side of a decision split over two
processes. The deciding is the core's (NavQAgent, QJoin, EpisodeGate, conversions); what is
left here and cannot be shared is the lifecycle (load, warm-up, lifecycle publishers), the
trust and space checks of an instruction, taking Q-features inside the observation's callback
instead of another executor turn, the one re-armed deadline timer, FE-beside's fingerprint and
map checks, and the timings each Decision carries. Split further, each part would be a
callback of this node in another file.
"""

from __future__ import annotations

import sys
import time
from collections import OrderedDict
from dataclasses import dataclass
from functools import partial

import numpy as np
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.executors import SingleThreadedExecutor
from rclpy.lifecycle import LifecycleState, TransitionCallbackReturn

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from navq_msgs.msg import Decision, EpisodeResult, Instruction, Observation, QFeatures
from std_msgs.msg import Header

from navq_core.agent.episode_gate import HELD_KEPT, Admission, EpisodeGate, remember
from navq_core.agent.inputs import StepInput, encode_instruction
from navq_core.agent.qjoin import Arrival, QJoin, StepKey
from navq_core.agent.spaces import same_space, space_mismatch
from navq_core.errors import NavqInputError
from navq_core.graph.geometry import heading_elevation
from navq_core.paths import resolve
from navq_ros import diagnostics, qos, topics
from navq_ros.cdr import StepHead
from navq_ros.conversions import decision_to_msg, fe_from_msg, matrix, pose_stamped, q_from_msg, shape_refusal, step_from_msg
from navq_ros.nodes.common import ModelLifecycleNode, Screen, autostart, draining_subscription, spin_node, take_waiting, warm_up_step
from navq_ros.params import DIAGNOSTICS_PERIOD, Param
from navq_ros.sources import check_source_names, from_source

WARN_THROTTLE_S = 5.0

PARAMS = (
    Param("checkpoint", "package://navq_ros/checkpoints/synthetic/navq.pt", "the agent checkpoint (navq.pt, or the history-only "
          "baseline.pt): package://PKG/PATH in PKG's share directory, any other path relative to the working directory (a checkout path "
          "such as checkpoints/reverie_text/navq.pt missing there: the installed copy)", read_only=True),
    Param("device", "cpu", "torch device, e.g. cpu or cuda:0", read_only=True),
    Param("threads", 1, "torch CPU threads (1 is fastest for these small per-step ops)", read_only=True, low=1, high=256),
    Param("q_deadline_ms", 500.0, "how long to wait for an observation's Q-features (after its history branch) before deciding history-only "
          "(0 = never wait)", low=0.0, high=600_000.0),
    Param("publish_goal_pose", False, "also publish each chosen waypoint as a PoseStamped on goal_pose (robot / Nav2)"),
    Param("goal_frame_id", "map", "frame_id of the goal_pose messages"),
    Param("autostart", True, "configure and activate at start-up (false: wait for lifecycle transitions)", read_only=True),
    DIAGNOSTICS_PERIOD,
    Param("episode_sources", ("sim_node",), "the nodes whose instructions start episodes here (Instruction.source: names relative "
          "to this node's namespace, or absolute); instructions from any other node are refused, logged once per source, and "
          "their observations go unanswered (so publish_goal_pose never sends their goals). The launch files set the source "
          "they bring up (map_bridge_node on a robot); * takes any source", check=check_source_names),
)

# What the agent raises on an observation or Q-features it cannot take: the core's input checks
# (NavqInputError is a ValueError). The node logs them and skips the step; anything else
# (a KeyError, a torch RuntimeError) is a bug of navq's and surfaces as one.
STEP_ERRORS = (ValueError,)


@dataclass(frozen=True)
class AgentParams:
    checkpoint: str
    device: str
    threads: int
    q_deadline_ms: float
    publish_goal_pose: bool
    goal_frame_id: str
    autostart: bool
    diagnostics_period_s: float
    episode_sources: tuple[str, ...]


@dataclass
class _Step:
    """An observation in flight: observed into the map, its history branch done, not yet decided."""

    step: StepInput
    header: Header
    received: float  # perf_counter when the observation arrived
    observed_at: float = 0.0  # perf_counter when the history branch was done
    compute_s: float = 0.0  # model time so far


def _torch():
    """torch, imported on first use: ``agent_node --help`` answers without loading it."""
    import torch

    return torch


class AgentNode(ModelLifecycleNode):
    """Decides each step of the current episode."""

    def __init__(self, **kwargs) -> None:
        super().__init__("agent_node", PARAMS, AgentParams, **kwargs)
        self._agent = None  # NavQAgent (batch size 1) once configured
        self._encoder = None
        self._space = ""  # the checkpoint's observation space, e.g. "text:minilm-l6-v2"
        self._max_text_len = 0
        self._q_dim = 0
        self._view_dim = 0
        self._image = False
        self._hidden = 0
        self._fingerprint = ""  # of this model's TE + FE (FE outputs from qmodel_node must carry it)
        self._active = False
        self._join: QJoin[_Step, QFeatures] = QJoin(self.params.current.q_deadline_ms / 1e3)
        # ended / refused episodes, the current one, observations that came before their instruction
        self._gate: EpisodeGate[Observation] = EpisodeGate(max_open=1)
        self._stats = {k: diagnostics.Stats() for k in ("decision", "inference", "q_wait")}
        self._history_only = 0
        self._future_beside = 0  # decisions fused from FE outputs computed in qmodel_node
        self._fe_here = 0  # decisions with FE run here, on Q-features
        self._rejections = diagnostics.RejectionLog(self.get_logger().warning)
        self._foreign: OrderedDict[str, None] = OrderedDict()  # sources refused (logged once each)
        # Every episode callback one at a time, also when the node is composed into a multi-threaded executor.
        self._group = MutuallyExclusiveCallbackGroup()
        self._decision_pub = None
        self._goal_pub = None
        self._subs: list = []
        self._q_sub = None
        self._deadline_timer = None  # one timer, armed per waiting step (creating one per step wakes the executor)
        self._diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, qos.VIEW)
        self._diag_timer = self.create_timer(self.params.current.diagnostics_period_s, self._publish_diagnostics)

    @property
    def _episode_id(self) -> str | None:
        return self._join.episode_id

    # ------------------------------------------------------------------ lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        from navq_core.agent.navq_agent import NavQAgent  # (imports torch: see _torch)
        from navq_core.checkpoints import load_agent
        from navq_core.encoders import default_cache_dir, make_text_encoder

        p = self.params.current
        _torch().set_num_threads(p.threads)
        try:
            path = resolve(p.checkpoint)  # navq_core.paths: the user's file, else the installed copy of a checkout path
            bundle = load_agent(path, p.device)
            self._encoder = make_text_encoder(bundle.encoder, cache_dir=default_cache_dir())
        except (NavqInputError, OSError, RuntimeError) as err:
            self.get_logger().error(f"cannot load the agent: {err}")
            return TransitionCallbackReturn.FAILURE
        self._agent = NavQAgent(bundle.model, p.device)
        self._space = bundle.observation_space
        self._image = bool(bundle.image_observations)  # image views: observations carry their text features too (q_data)
        cfg = bundle.model.config
        self._max_text_len, self._q_dim, self._view_dim, self._hidden = cfg.max_text_len, cfg.q_dim, cfg.view_dim, cfg.hidden
        if bundle.model.fe is not None:
            from navq_core.agent.future_beside import future_fingerprint

            self._fingerprint = future_fingerprint(bundle.model)
        self._warm_up()
        self._decision_pub = self.create_lifecycle_publisher(Decision, topics.DECISION, qos.STEP)
        self._goal_pub = self.create_lifecycle_publisher(PoseStamped, topics.GOAL_POSE, qos.VIEW)
        kind = "NavQ (future branch)" if self._agent.uses_future else "history-only"
        model = f"; model {self._fingerprint} (FE beside the Q-model needs the same there)" if self._fingerprint else ""
        self.get_logger().info(f"loaded {kind} agent from {path}; text encoder {self._encoder.name}{model}")
        return super().on_configure(state)

    def _warm_up(self) -> None:
        """One dummy step of each path, so the first real step does not pay torch's first-call costs."""
        t0 = time.perf_counter()
        step = warm_up_step(self._view_dim, q_dim=self._q_dim if self._image else None)
        agent = self._agent
        with _torch().no_grad():
            q = [np.zeros((len(step.candidates), self._q_dim), np.float32)]
            # With Q-features (FE here, then FE's outputs from qmodel_node: the fusion alone), then the history-only fallback.
            for q_feats, beside in ((q, False), (q, True), (None, False)) if agent.uses_future else ((None, False),):
                agent.reset([encode_instruction(self._encoder, "warm up", self._max_text_len)])
                agent.observe([step])
                fe = [np.zeros((len(agent.observed_slots[0]), self._hidden), np.float32)] if beside else None
                agent.act(q_feats, fe_outs=fe)
        self.get_logger().debug(f"warmed up in {1e3 * (time.perf_counter() - t0):.0f} ms")

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        group = self._group
        self._q_sub = self.create_subscription(QFeatures, topics.Q_FEATURES, self._on_q_features, qos.STEP_IN, callback_group=group)
        self._subs = [
            draining_subscription(self, Instruction, topics.INSTRUCTION, self._on_instruction, qos.LATCHED_IN, callback_group=group),
            draining_subscription(self, Observation, topics.OBSERVATION, self._on_observation, qos.STEP_IN,
                                  screen=Screen(self._screen_observation, partial(self._reject, "observation"), with_shape=True), callback_group=group),
            self._q_sub,
            self.create_subscription(EpisodeResult, topics.EPISODE_RESULT, self._on_result, qos.STEP_IN, callback_group=group),
        ]
        # Created cancelled; each waiting step sets its period to q_deadline_ms and resets it.
        self._deadline_timer = self.create_timer(1.0, self._on_deadline, callback_group=group, autostart=False)
        self._active = True
        self.get_logger().info("active")
        return super().on_activate(state)

    def _stop_listening(self) -> None:
        self._active = False
        self._cancel_wait()
        for sub in self._subs:
            self.destroy_subscription(sub)
        self._subs, self._q_sub = [], None
        if self._deadline_timer is not None:
            self.destroy_timer(self._deadline_timer)
            self._deadline_timer = None

    def _release(self) -> None:
        for pub in (self._decision_pub, self._goal_pub):
            if pub is not None:
                self.destroy_lifecycle_publisher(pub)
        self._decision_pub = self._goal_pub = None
        self._agent = self._encoder = None
        if self._episode_id is not None:
            self._gate.close(self._episode_id)  # not ended: a new configure takes its latched instruction again
        self._join.end()

    # ------------------------------------------------------------------ messages
    def _reject(self, what: str, reason: str) -> None:
        self._rejections.reject(what, reason)

    def _on_instruction(self, msg: Instruction) -> None:
        if self._gate.seen(msg.episode_id):
            return  # the latched copy of an episode we have, had or refused
        sources = self.params.current.episode_sources
        if not from_source(msg.source, sources, self.get_namespace()):
            why = f"from {msg.source or 'an unnamed source'}, not from this agent's episode_sources {list(sources)}"
            self._gate.refuse(msg.episode_id, why)
            self._rejections.count("instruction")
            if msg.source not in self._foreign:  # once per source: a foreign system publishes many
                remember(self._foreign, msg.source, None, HELD_KEPT)
                self.get_logger().warning(f"refused episode {msg.episode_id} {why}: its observations go unanswered")
            return
        if msg.feature_space and not same_space(msg.feature_space, self._space):
            why = (f"{space_mismatch(msg.feature_space, self._space)} "
                   "(run the bridge / simulator in the checkpoint's mode and encoder, or use a checkpoint of that space)")
            self._gate.refuse(msg.episode_id, why)
            self._reject("instruction", f"episode {msg.episode_id}: {why}; not answering its observations")
            return
        instruction = encode_instruction(self._encoder, msg.text, self._max_text_len)
        try:
            with _torch().no_grad():
                self._agent.reset([instruction])
        except ValueError as err:
            self._reject("instruction", f"episode {msg.episode_id}: the instruction {msg.text!r}: {err}")
            return
        if self._episode_id is not None:
            self._gate.end(self._episode_id)  # one episode at a time: the next one ends it
        self._cancel_wait()
        self._gate.start(msg.episode_id)
        self._join.start(msg.episode_id)  # the Q-model gets a fresh chance each episode (one deadline at most)
        self.get_logger().info(f"episode {msg.episode_id}: {msg.text!r}")
        early = self._gate.take_held(msg.episode_id)
        if early is not None:
            self._on_observation(early)

    def _on_result(self, msg: EpisodeResult) -> None:
        if msg.episode_id == self._episode_id:
            self._gate.end(msg.episode_id)
            self._cancel_wait()
            self._join.end()

    def _screen_observation(self, head: StepHead) -> bool:
        """Before an observation is read: what the gate turns away, and a step already decided."""
        if not self._active:
            return False
        verdict = self._gate.admit(head.episode_id, head.step)
        if verdict.admission is Admission.REJECT:
            self._reject("observation", verdict.reason)
            return False
        stale = self._stale_step(head.episode_id, head.step) if verdict.admission is Admission.TAKE else ""
        wrong = stale or shape_refusal(head, self._view_dim, self._q_dim if self._image else None)
        if wrong:
            self._reject("observation", wrong)
            return False
        return True

    def _stale_step(self, episode_id: str, step: int) -> str:
        """Why ``step`` of the current episode comes too late ("" if it does not)."""
        decided = self._join.next_step - 1
        return f"episode {episode_id}: stale step {step} (already decided up to {decided})" if step <= decided else ""

    def _on_observation(self, msg: Observation) -> None:
        if not self._active:
            return
        verdict = self._gate.admit(msg.episode_id, msg.step)  # (its steps are the join's to check: next_step below)
        if verdict.admission is Admission.REJECT:
            self._reject("observation", verdict.reason)
            return
        if verdict.admission is Admission.NEW:  # its instruction is still on the way
            self.get_logger().debug(f"holding observation {msg.step} of episode {msg.episode_id} until its instruction arrives")
            self._gate.hold(msg.episode_id, msg)
            return
        try:
            step = step_from_msg(msg, self._view_dim, expected_q_dim=self._q_dim if self._image else None)
            if step.q_views is not None and not self._image:
                raise NavqInputError("q_data (image views' text features) on an observation for a text agent", "observation")
        except NavqInputError as err:
            self._reject("observation", str(err))
            return
        join = self._join
        stale = self._stale_step(msg.episode_id, msg.step)
        if stale:
            self._reject("observation", stale)
            return
        if join.pending is not None:
            self.get_logger().warning(f"episode {msg.episode_id}: step {msg.step} supersedes step {join.pending.step}")
            self._cancel_wait()
        item = _Step(step, msg.header, time.perf_counter())
        if not self._observe(item):
            return
        if not self._agent.uses_future:
            self._decide(item, None)
            return
        key = StepKey(msg.episode_id, msg.step)
        early = join.take_early(key)
        matched = self._match(early, step) if early is not None else None
        if matched is not None:
            self._decide(item, *matched)
            return
        join.deadline_s = self.params.current.q_deadline_ms / 1e3
        why = join.wait(key, item, time.perf_counter())
        if why:
            self._decide(item, None, why_history_only=why)
            return
        # The Q-features usually arrived while the history branch ran: take them now rather than
        # through another turn of the executor (a wait-set rebuild, ~1 ms of the decision here).
        while join.pending_item is item and (waiting := take_waiting(self._q_sub)) is not None:
            self._on_q_features(waiting)
        if join.pending_item is item:
            timer = self._deadline_timer
            timer.timer_period_ns = int(join.deadline_s * 1e9)
            timer.reset()

    def _on_q_features(self, msg: QFeatures) -> None:
        if not self._active:
            return
        if self._gate.ended(msg.episode_id):
            self._reject("q_features", f"stale episode id {msg.episode_id!r}: the episode has ended")
            return
        key = StepKey(msg.episode_id, msg.step)
        arrival = self._join.arrival(key)
        if arrival is Arrival.JOINED:
            matched = self._match(msg, self._join.pending_item.step)
            if matched is None:
                return  # rejected: keep waiting until the deadline
        else:  # not for the waiting step: check what can be checked without its observation
            try:
                matrix(msg.data, len(msg.candidate_ids), msg.dim, "Q-features", f"q_features (episode {msg.episode_id!r}, step {msg.step})")
            except NavqInputError as err:
                self._reject("q_features", str(err))
                return
        if self._join.recover():
            self.get_logger().info("Q-features are back: deciding with foresight again")
        if arrival is Arrival.JOINED:
            self._deadline_timer.cancel()
            self._decide(self._join.joined(), *matched)
        elif arrival is Arrival.LATE:
            now = self.get_clock().now().nanoseconds
            sent = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            self.get_logger().info(
                f"episode {msg.episode_id}: Q-features for step {msg.step} came after its decision "
                f"(Q-model {msg.inference_ms:.1f} ms, in transit {(now - sent) / 1e6:.1f} ms); raise q_deadline_ms if this repeats")
        else:
            self._join.keep(key, msg)

    def _match(self, msg: QFeatures, step: StepInput) -> tuple[np.ndarray, np.ndarray | None] | None:
        """The message's (C, Dq) Q-features for ``step`` and, when usable here, FE's (G, H)
        outputs over this node's map; None (logged) when the Q-features do not fit."""
        try:
            q = q_from_msg(msg, [c.node_id for c in step.candidates], self._q_dim)
        except NavqInputError as err:
            self._reject("q_features", str(err))
            return None
        return q, self._fe_outputs(msg)

    def _fe_outputs(self, msg: QFeatures) -> np.ndarray | None:
        """FE's outputs computed in qmodel_node, if they are this model's over this map (else FE runs here)."""
        if not msg.fe_model or not self._fingerprint:
            return None
        if msg.fe_model != self._fingerprint:
            self.get_logger().warning(f"FE outputs from another model ({msg.fe_model}, this agent is {self._fingerprint}: qmodel_node "
                                      "loaded another checkpoint): running FE here", throttle_duration_sec=WARN_THROTTLE_S)
            return None
        slots = self._agent.observed_slots[0]
        if list(msg.map_node_ids) != slots:  # e.g. qmodel_node joined the episode late: its map is not this one
            self.get_logger().debug(f"episode {msg.episode_id} step {msg.step}: FE beside the Q-model ran over another map; running FE here")
            return None
        try:
            return fe_from_msg(msg, slots, self._hidden)
        except NavqInputError as err:
            self._reject("q_features", f"{err} (its Q-features are used: FE runs here)")
            return None

    def _on_deadline(self) -> None:
        self._deadline_timer.cancel()
        item = self._join.expire()
        if item is not None:
            self._decide(item, None, why_history_only=f"no Q-features within q_deadline_ms = {self.params.current.q_deadline_ms:g}")

    def _cancel_wait(self) -> None:
        self._join.cancel()
        if self._deadline_timer is not None:
            self._deadline_timer.cancel()

    # ------------------------------------------------------------------ deciding
    def _observe(self, item: _Step) -> bool:
        """Add the observation to the map and run the history branch (while the Q-model works)."""
        try:
            with _torch().no_grad():
                self._agent.observe([item.step])
        except STEP_ERRORS as err:
            self.get_logger().error(f"episode {self._episode_id} step {item.step.step}: cannot observe: {err}")
            return False
        item.observed_at = time.perf_counter()
        item.compute_s = item.observed_at - item.received
        return True

    def _decide(self, item: _Step, q: np.ndarray | None, fe: np.ndarray | None = None, why_history_only: str = "") -> None:
        step = item.step
        t0 = time.perf_counter()
        try:
            with _torch().no_grad():
                result = self._agent.act(None if q is None else [q], fe_outs=None if fe is None else [fe])
                fallback = self._agent.fallback(0)
        except STEP_ERRORS as err:
            self.get_logger().error(f"episode {self._episode_id} step {step.step}: cannot decide: {err}")
            return
        t1 = time.perf_counter()
        self._join.decided(StepKey(self._episode_id, step.step))
        if result.history_only:
            self._history_only += 1
            self.get_logger().warning(f"deciding history-only: {why_history_only}", throttle_duration_sec=WARN_THROTTLE_S)
        elif fe is not None:
            self._future_beside += 1
        elif q is not None:
            self._fe_here += 1
        action = result.actions[0]
        msg = decision_to_msg(result, fallback, self._episode_id, step.step, self.get_fully_qualified_name(),
                              Header(frame_id=item.header.frame_id), item.header.stamp)
        msg.future_beside = fe is not None and not result.history_only
        msg.q_wait_ms = 1e3 * (t0 - item.observed_at)
        msg.inference_ms = 1e3 * (item.compute_s + t1 - t0)
        msg.latency_ms = 1e3 * (time.perf_counter() - item.received)
        msg.header.stamp = self.get_clock().now().to_msg()
        self._decision_pub.publish(msg)
        for name, ms in (("decision", msg.latency_ms), ("inference", msg.inference_ms), ("q_wait", msg.q_wait_ms)):
            self._stats[name].add(ms)
        p = self.params.current
        if p.publish_goal_pose and not action.is_stop:
            target = self._agent.node_position(0, action.target)
            dx, dy = (target - step.position)[:2]
            heading = heading_elevation(step.position, target)[0] if (dx or dy) else step.heading  # face along the move
            self._goal_pub.publish(pose_stamped(target, heading, p.goal_frame_id, msg.header.stamp))

    # ------------------------------------------------------------------ diagnostics
    def _publish_diagnostics(self) -> None:
        self._rejections.flush()
        configured = self._agent is not None
        degraded = self._join.degraded
        if not (configured and self._active):
            level, message = diagnostics.WARN, "configured, inactive" if configured else "unconfigured"
        elif degraded:
            level, message = diagnostics.WARN, "degraded: deciding history-only (no Q-features)"
        else:
            level, message = diagnostics.OK, "active"
        values = {"episode": self._episode_id or "", "history_only_decisions": str(self._history_only),
                  "future_beside_decisions": str(self._future_beside), "fe_here_decisions": str(self._fe_here),
                  "degraded": str(degraded).lower(), "foreign_sources": ",".join(self._foreign), **self._rejections.values()}
        for name, stats in self._stats.items():
            values.update(stats.values(name))
        status = diagnostics.status(f"{self.get_fully_qualified_name()}: agent", "navq", level, message, values)
        self._diag_pub.publish(diagnostics.array(self.get_clock().now().to_msg(), [status]))


def main(args: list[str] | None = None) -> int:
    # One thread: every episode callback is sequential anyway, and a single-threaded
    # executor hands messages over faster than the thread pool (the decision latency).
    return spin_node(args, "agent_node", __doc__, PARAMS, AgentNode, start=autostart, executor_for=lambda node: SingleThreadedExecutor())


if __name__ == "__main__":
    sys.exit(main())
