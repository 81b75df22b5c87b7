"""agent_node: the NavQ agent (NavQPolicy, batch size 1) behind topics.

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
messages are rejected with a logged reason; the node keeps going.

With ``publish_goal_pose`` it also sends each chosen waypoint as a
``geometry_msgs/PoseStamped`` on ``goal_pose`` (Nav2's goal input on a robot).

A lifecycle node: the checkpoint is loaded in ``on_configure`` and released in
``on_cleanup``; with ``autostart`` (default) it configures and activates itself.

    ros2 run navq_ros agent_node --ros-args --params-file config/navq.yaml
"""

from __future__ import annotations

import sys
import time
from collections import OrderedDict, deque
from dataclasses import dataclass

import numpy as np
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.executors import SingleThreadedExecutor
from rclpy.lifecycle import LifecycleState, TransitionCallbackReturn

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from navq_msgs.msg import Decision, EpisodeResult, Instruction, Observation, QFeatures
from std_msgs.msg import Header

from navq_core.agent.spaces import same_space
from navq_core.agent.inputs import StepInput
from navq_core.errors import NavqInputError
from navq_core.graph.geometry import heading_elevation
from navq_ros import diagnostics, qos, topics
from navq_ros.conversions import local_to_slots, matrix, pose_stamped, q_from_msg, slot_scores, step_from_msg
from navq_ros.nodes.common import ModelLifecycleNode, autostart, spin_node, take_waiting, warm_up_step
from navq_ros.params import Param, declare_all, value

ENDED_KEPT = 64  # ids of ended episodes remembered to spot stale messages
EARLY_KEPT = 16  # messages held for an episode / step that has not arrived yet
WARN_THROTTLE_S = 5.0

PARAMS = (
    Param("checkpoint", "checkpoints/synthetic/navq.pt", "the agent checkpoint (navq.pt, or the history-only baseline.pt)",
          read_only=True),
    Param("device", "cpu", "torch device, e.g. cpu or cuda:0", read_only=True),
    Param("threads", 1, "torch CPU threads (1 is fastest for these small per-step ops)", read_only=True, low=1, high=256),
    Param("q_deadline_ms", 500.0, "how long to wait for an observation's Q-features (after its history branch) before deciding history-only "
          "(0 = never wait)", low=0.0, high=600_000.0),
    Param("publish_goal_pose", False, "also publish each chosen waypoint as a PoseStamped on goal_pose (robot / Nav2)"),
    Param("goal_frame_id", "map", "frame_id of the goal_pose messages"),
    Param("autostart", True, "configure and activate at start-up (false: wait for lifecycle transitions)", read_only=True),
    Param("diagnostics_period_s", 1.0, "period of the /diagnostics status", read_only=True, low=0.1, high=3600.0),
)


@dataclass
class _Episode:
    episode_id: str
    text_embeds: object  # (1, T, H) torch tensor
    text_mask: object  # (1, T) torch bool tensor
    state: object  # navq_core.agent.policy.EpisodeState
    next_step: int = 0


@dataclass
class _Pending:
    """An observation, observed into the map, its history branch done, waiting for its Q-features."""

    episode: _Episode
    step: StepInput
    header: Header
    received: float  # perf_counter when the observation arrived
    observed: object = None  # navq_core.agent.policy.Observed
    history: object = None  # GE, LE outputs (None: GE needs the Q-features, q_into_ge)
    observed_at: float = 0.0  # perf_counter when the history branch was done
    compute_s: float = 0.0  # model time so far


class AgentNode(ModelLifecycleNode):
    """Decides each step of the current episode."""

    def __init__(self, **kwargs) -> None:
        super().__init__("agent_node", **kwargs)
        declare_all(self, PARAMS)
        self._policy = None
        self._encoder = None
        self._space = ""  # the checkpoint's observation space, e.g. "text:minilm-l6-v2"
        self._max_text_len = 0
        self._active = False
        self._episode: _Episode | None = None
        self._pending: _Pending | None = None
        self._ended: deque[str] = deque(maxlen=ENDED_KEPT)
        self._refused: OrderedDict[str, str] = OrderedDict()  # episode -> why this agent will not run it
        self._early_obs: OrderedDict[str, Observation] = OrderedDict()  # before their instruction
        self._early_q: OrderedDict[tuple[str, int], QFeatures] = OrderedDict()  # before their observation
        self._degraded = False
        self._stats = {k: diagnostics.Stats() for k in ("decision", "inference", "q_wait")}
        self._history_only = 0
        self._rejected = 0
        # Every episode callback one at a time, also when the node is composed into a multi-threaded executor.
        self._group = MutuallyExclusiveCallbackGroup()
        self._decision_pub = None
        self._goal_pub = None
        self._subs: list = []
        self._q_sub = None
        self._deadline_timer = None  # one timer, armed per waiting step (creating one per step wakes the executor)
        self._diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, qos.VIEW)
        self._diag_timer = self.create_timer(value(self, "diagnostics_period_s"), self._publish_diagnostics)

    # ------------------------------------------------------------------ lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        import torch

        from navq_core.checkpoints import load_agent
        from navq_core.agent.policy import NavQPolicy
        from navq_core.encoders import default_cache_dir, make_text_encoder

        torch.set_num_threads(value(self, "threads"))
        path = value(self, "checkpoint")
        try:
            bundle = load_agent(path, value(self, "device"))
            self._encoder = make_text_encoder(bundle.encoder, cache_dir=default_cache_dir())
        except (NavqInputError, OSError, RuntimeError) as err:
            self.get_logger().error(f"cannot load the agent: {err}")
            return TransitionCallbackReturn.FAILURE
        self._policy = NavQPolicy(bundle.model, value(self, "device"))
        self._space = bundle.observation_space
        self._max_text_len = bundle.model.config.max_text_len
        self._warm_up()
        self._decision_pub = self.create_lifecycle_publisher(Decision, topics.DECISION, qos.STEP)
        self._goal_pub = self.create_lifecycle_publisher(PoseStamped, topics.GOAL_POSE, qos.VIEW)
        kind = "NavQ (future branch)" if self._policy.uses_future else "history-only"
        self.get_logger().info(f"loaded {kind} agent from {path}; text encoder {self._encoder.name}")
        return super().on_configure(state)

    def _warm_up(self) -> None:
        """One dummy step of each path, so the first real step does not pay torch's first-call costs."""
        import torch

        from navq_core.agent.policy import EpisodeState

        t0 = time.perf_counter()
        cfg = self._policy.model.config
        tokens = np.asarray(self._encoder.encode_tokens(["warm up"])[0][: self._max_text_len], dtype=np.float32)
        step = warm_up_step(cfg.view_dim)
        with torch.no_grad():
            embeds, mask = self._policy.encode_text([tokens])
            q = [np.zeros((len(step.candidates), cfg.q_dim), np.float32)] if self._policy.uses_future else None
            self._policy.step(embeds, mask, [EpisodeState("warm-up")], [step], q)
            if q is not None:  # and the history-only fallback
                self._policy.step(embeds, mask, [EpisodeState("warm-up")], [step], None)
        self.get_logger().debug(f"warmed up in {1e3 * (time.perf_counter() - t0):.0f} ms")

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        group = self._group
        self._q_sub = self.create_subscription(QFeatures, topics.Q_FEATURES, self._on_q_features, qos.STEP, callback_group=group)
        self._subs = [
            self.create_subscription(Instruction, topics.INSTRUCTION, self._on_instruction, qos.LATCHED, callback_group=group),
            self.create_subscription(Observation, topics.OBSERVATION, self._on_observation, qos.STEP, callback_group=group),
            self._q_sub,
            self.create_subscription(EpisodeResult, topics.EPISODE_RESULT, self._on_result, qos.STEP, callback_group=group),
        ]
        # Created cancelled; each waiting step sets its period to q_deadline_ms and resets it.
        self._deadline_timer = self.create_timer(1.0, self._on_deadline, callback_group=group, autostart=False)
        self._active = True
        self.get_logger().info("active")
        return super().on_activate(state)

    def _stop_listening(self) -> None:
        self._active = False
        self._clear_pending()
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
        self._policy = self._encoder = None
        self._episode = None

    # ------------------------------------------------------------------ messages
    def _reject(self, what: str, reason: str) -> None:
        self._rejected += 1
        self.get_logger().warning(f"rejected {what}: {reason}")

    def _on_instruction(self, msg: Instruction) -> None:
        if msg.episode_id in self._ended or (self._episode is not None and msg.episode_id == self._episode.episode_id):
            return  # the latched copy of an episode we already have (or had)
        if msg.episode_id in self._refused:
            return
        if msg.feature_space and not same_space(msg.feature_space, self._space):
            why = (f"the observations are in space {msg.feature_space}, this checkpoint was trained in {self._space} "
                   "(run the bridge / simulator in the checkpoint's mode and encoder, or use a checkpoint of that space)")
            _keep(self._refused, msg.episode_id, why)
            self._reject("instruction", f"episode {msg.episode_id}: {why}; not answering its observations")
            return
        import torch

        from navq_core.agent.inputs import encode_instruction
        from navq_core.agent.policy import EpisodeState

        instruction = encode_instruction(self._encoder, msg.text, self._max_text_len)
        tokens = instruction.tokens
        if tokens.ndim != 2 or len(tokens) == 0:
            self._reject("instruction", f"episode {msg.episode_id}: the instruction {msg.text!r} has no tokens")
            return

        with torch.no_grad():
            embeds, mask = self._policy.encode_text([tokens])
        if self._episode is not None:
            self._ended.append(self._episode.episode_id)
        self._clear_pending()
        self._degraded = False  # give the Q-model a fresh chance each episode (one deadline at most)
        self._episode = _Episode(msg.episode_id, embeds, mask, EpisodeState(msg.episode_id, instruction.goal))
        self.get_logger().info(f"episode {msg.episode_id}: {msg.text!r}")
        early = self._early_obs.pop(msg.episode_id, None)
        if early is not None:
            self._on_observation(early)

    def _on_result(self, msg: EpisodeResult) -> None:
        if self._episode is not None and msg.episode_id == self._episode.episode_id:
            self._ended.append(msg.episode_id)
            self._clear_pending()
            self._episode = None

    def _on_observation(self, msg: Observation) -> None:
        if not self._active:
            return
        ep = self._episode
        if msg.episode_id in self._refused:
            self._reject("observation", f"episode {msg.episode_id} was refused: {self._refused[msg.episode_id]}")
            return
        if msg.episode_id in self._ended:
            self._reject("observation", f"stale episode id {msg.episode_id!r}: the episode has ended")
            return
        if ep is None or msg.episode_id != ep.episode_id:  # its instruction is still on the way
            self.get_logger().debug(f"holding observation {msg.step} of episode {msg.episode_id} until its instruction arrives")
            _keep(self._early_obs, msg.episode_id, msg)
            return
        try:
            step = step_from_msg(msg, self._policy.model.config.view_dim)
        except NavqInputError as err:
            self._reject("observation", str(err))
            return
        if msg.step < ep.next_step:
            self._reject("observation", f"episode {msg.episode_id}: stale step {msg.step} (already decided up to {ep.next_step - 1})")
            return
        if self._pending is not None:
            self.get_logger().warning(f"episode {ep.episode_id}: step {msg.step} supersedes step {self._pending.step.step}")
            self._clear_pending()
        pending = _Pending(ep, step, msg.header, time.perf_counter())
        if not self._observe(pending):
            return
        if not self._policy.uses_future:
            self._decide(pending, None)
            return
        early = self._early_q.pop((msg.episode_id, msg.step), None)
        q = self._match(early, step) if early is not None else None
        if q is not None:
            self._decide(pending, q)
            return
        deadline_ms = value(self, "q_deadline_ms")
        if deadline_ms <= 0.0 or self._degraded:
            self._decide(pending, None, "Q-features missed before (degraded)" if self._degraded else "q_deadline_ms is 0")
            return
        self._pending = pending
        # The Q-features usually arrived while the history branch ran: take them now rather than
        # through another turn of the executor (a wait-set rebuild, ~1 ms of the decision here).
        while self._pending is pending and (waiting := take_waiting(self._q_sub)) is not None:
            self._on_q_features(waiting)
        if self._pending is pending:
            timer = self._deadline_timer
            timer.timer_period_ns = int(deadline_ms * 1e6)
            timer.reset()

    def _on_q_features(self, msg: QFeatures) -> None:
        if not self._active:
            return
        if msg.episode_id in self._ended:
            self._reject("q_features", f"stale episode id {msg.episode_id!r}: the episode has ended")
            return
        p = self._pending
        if p is not None and msg.episode_id == p.episode.episode_id and msg.step == p.step.step:
            q = self._match(msg, p.step)
            if q is None:
                return  # rejected: keep waiting until the deadline
            self._clear_pending()
            self._recovered()
            self._decide(p, q)
            return
        try:  # not for the waiting step: check what can be checked without its observation
            matrix(msg.data, len(msg.candidate_ids), msg.dim, "Q-features", f"q_features (episode {msg.episode_id!r}, step {msg.step})")
        except NavqInputError as err:
            self._reject("q_features", str(err))
            return
        self._recovered()
        ep = self._episode
        if ep is not None and msg.episode_id == ep.episode_id and msg.step < ep.next_step:
            now = self.get_clock().now().nanoseconds
            sent = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            self.get_logger().info(
                f"episode {msg.episode_id}: Q-features for step {msg.step} came after its decision "
                f"(Q-model {msg.inference_ms:.1f} ms, in transit {(now - sent) / 1e6:.1f} ms); raise q_deadline_ms if this repeats")
            return
        _keep(self._early_q, (msg.episode_id, msg.step), msg)

    def _match(self, msg: QFeatures, step: StepInput) -> np.ndarray | None:
        try:
            return q_from_msg(msg, [c.node_id for c in step.candidates], self._policy.model.config.q_dim)
        except NavqInputError as err:
            self._reject("q_features", str(err))
            return None

    def _on_deadline(self) -> None:
        pending = self._pending
        self._clear_pending()
        if pending is None:
            return
        self._degraded = True
        self._decide(pending, None, f"no Q-features within q_deadline_ms = {value(self, 'q_deadline_ms'):g}")

    def _recovered(self) -> None:
        if self._degraded:
            self._degraded = False
            self.get_logger().info("Q-features are back: deciding with foresight again")

    def _clear_pending(self) -> None:
        self._pending = None
        if self._deadline_timer is not None:
            self._deadline_timer.cancel()

    # ------------------------------------------------------------------ deciding
    def _observe(self, pending: _Pending) -> bool:
        """Add the observation to the map and run the history branch (while the Q-model works)."""
        import torch

        ep, step = pending.episode, pending.step
        policy = self._policy
        try:
            with torch.no_grad():
                pending.observed = policy.observe(ep.text_embeds, ep.text_mask, [ep.state], [step])
                if not policy.history_needs_q:
                    pending.history = policy.history(pending.observed, None)
        except (ValueError, RuntimeError, IndexError, KeyError, AssertionError) as err:
            self.get_logger().error(f"episode {ep.episode_id} step {step.step}: cannot observe: {err}")
            return False
        pending.observed_at = time.perf_counter()
        pending.compute_s = pending.observed_at - pending.received
        return True

    def _decide(self, pending: _Pending, q: np.ndarray | None, why_history_only: str = "") -> None:
        import torch

        from navq_core.agent.policy import decide, fallback_action

        ep, step = pending.episode, pending.step
        policy = self._policy
        t0 = time.perf_counter()
        try:
            with torch.no_grad():
                future = policy.future(pending.observed, [ep.state], [step], None if q is None else [q])
                history = pending.history if pending.history is not None else policy.history(pending.observed, future)
                result = policy.predict(pending.observed, history, future)
                action = decide(result, [ep.state], [step])[0]
                fallback = fallback_action(ep.state)
        except (ValueError, RuntimeError, IndexError, KeyError, AssertionError) as err:
            self.get_logger().error(f"episode {ep.episode_id} step {step.step}: cannot decide: {err}")
            return
        t1 = time.perf_counter()
        ep.next_step = step.step + 1
        if result.history_only:
            self._history_only += 1
            self.get_logger().warning(f"deciding history-only: {why_history_only}", throttle_duration_sec=WARN_THROTTLE_S)
        msg = self._decision_msg(pending, result, action, fallback)
        msg.q_wait_ms = 1e3 * (t0 - pending.observed_at)
        msg.inference_ms = 1e3 * (pending.compute_s + t1 - t0)
        msg.latency_ms = 1e3 * (time.perf_counter() - pending.received)
        msg.header.stamp = self.get_clock().now().to_msg()
        self._decision_pub.publish(msg)
        for name, ms in (("decision", msg.latency_ms), ("inference", msg.inference_ms), ("q_wait", msg.q_wait_ms)):
            self._stats[name].add(ms)
        if value(self, "publish_goal_pose") and not action.is_stop:
            target = ep.state.map.nodes[ep.state.map.slot(action.target) - 1].position
            dx, dy = (target - step.position)[:2]
            heading = heading_elevation(step.position, target)[0] if (dx or dy) else step.heading  # face along the move
            self._goal_pub.publish(pose_stamped(target, heading, value(self, "goal_frame_id"), msg.header.stamp))

    def _decision_msg(self, pending: _Pending, result, action, fallback) -> Decision:
        out = result.output
        slots = result.slots[0]
        n = len(slots)
        cand_slots = result.graph.cand_slots[0, : len(pending.step.candidates)].tolist()
        future = None if out.future_logits is None or result.history_only else out.future_logits[0].numpy()
        return Decision(
            header=Header(frame_id=pending.header.frame_id),
            episode_id=pending.episode.episode_id,
            step=pending.step.step,
            observation_stamp=pending.header.stamp,
            stop=action.is_stop,
            waypoint_id=action.target or "",
            object_id=(action.obj_id or "") if action.is_stop else "",
            fallback_waypoint_id=fallback.target or "",
            fallback_object_id=fallback.obj_id or "",
            history_only=result.history_only,
            slot_ids=slots,
            fused_scores=slot_scores(out.fused[0].numpy(), n),
            global_scores=slot_scores(out.global_logits[0].numpy(), n),
            local_scores=slot_scores(local_to_slots(out.local_logits[0].numpy(), cand_slots, n), n),
            future_scores=slot_scores(future, n),
            fusion_weights=out.fusion_weights[0].numpy().astype(np.float32),
        )

    # ------------------------------------------------------------------ diagnostics
    def _publish_diagnostics(self) -> None:
        configured = self._policy is not None
        if not (configured and self._active):
            level, message = diagnostics.WARN, "configured, inactive" if configured else "unconfigured"
        elif self._degraded:
            level, message = diagnostics.WARN, "degraded: deciding history-only (no Q-features)"
        else:
            level, message = diagnostics.OK, "active"
        values = {"episode": self._episode.episode_id if self._episode else "", "history_only_decisions": str(self._history_only),
                  "rejected_messages": str(self._rejected), "degraded": str(self._degraded).lower()}
        for name, stats in self._stats.items():
            values.update(stats.values(name))
        status = diagnostics.status(f"{self.get_fully_qualified_name()}: agent", "navq", level, message, values)
        self._diag_pub.publish(diagnostics.array(self.get_clock().now().to_msg(), [status]))


def _keep(buffer: OrderedDict, key, item) -> None:
    buffer[key] = item
    buffer.move_to_end(key)
    while len(buffer) > EARLY_KEPT:
        buffer.popitem(last=False)


def main(args: list[str] | None = None) -> int:
    # One thread: every episode callback is sequential anyway, and a single-threaded
    # executor hands messages over faster than the thread pool (the decision latency).
    return spin_node(args, "agent_node", __doc__, PARAMS, AgentNode, start=autostart, executor_for=lambda node: SingleThreadedExecutor())


if __name__ == "__main__":
    sys.exit(main())
