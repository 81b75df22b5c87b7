"""qmodel_node: per-episode Q-model sessions; one QFeatures message per observation.

For each ``observation`` it appends the viewpoint to that episode's Q-model session
(:class:`navq_core.agent.qsource.ModelQSource`, an incremental K/V cache) and publishes
the predicted Q-feature of every candidate on ``q_features``.

With ``future_beside`` (default) and an agent checkpoint with a future branch (navq.pt), it
also runs the agent's FE on them, beside the Q-model
(:class:`navq_core.agent.future_beside.FutureBeside`: TE on each episode's ``instruction``,
the agent's map grown from the same observations), and sends FE's outputs in the same
message: agent_node then only fuses, and FE's time leaves the decision's critical path while
the agent's history branch runs. Episodes it joined late (or whose first observations came
before their instruction and are no longer held) get Q-features only; agent_node runs FE for
them. Inference runs in its own
MutuallyExclusiveCallbackGroup; with ``executor: multi`` a MultiThreadedExecutor keeps
parameter services and diagnostics responsive while the model runs (the default is one
thread: see :func:`make_executor`).

A node that starts (or restarts) in the middle of an episode joins it at the current
step: its Q-features then come from the trajectory seen since (like the Q-model's
training samples, which start anywhere), and ``history_nodes`` says how much it saw.

A lifecycle node: the checkpoint is loaded in ``on_configure`` and released in
``on_cleanup``; with ``autostart`` (default) it configures and activates itself.

    ros2 run navq_ros qmodel_node --ros-args --params-file config/navq.yaml

Why this file is a little over ~300 lines: beside the Q-model's sessions (one per open
episode, QModelSession in the core) it runs FE for agent_node (``future_beside``), on either
executor, and replays an early observation once its instruction comes.
"""

from __future__ import annotations

import sys
import time
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.lifecycle import LifecycleState, TransitionCallbackReturn

from diagnostic_msgs.msg import DiagnosticArray
from navq_msgs.msg import EpisodeResult, Instruction, Observation, QFeatures

from navq_core.agent.episode_gate import Admission, EpisodeGate
from navq_core.agent.inputs import StepInput, encode_instruction
from navq_core.agent.spaces import same_space
from navq_core.errors import NavqInputError
from navq_core.paths import resolve
from navq_ros import diagnostics, qos, topics
from navq_ros.cdr import StepHead
from navq_ros.conversions import q_to_msg, shape_refusal, step_from_msg
from navq_ros.nodes.common import ModelLifecycleNode, Screen, autostart, draining_subscription, spin_node, warm_up_step
from navq_ros.params import DIAGNOSTICS_PERIOD, Param

REPLAY_KEPT = 16  # steps held per episode whose instruction has not come yet (FE beside replays them then)
# What FE beside raises on a step it cannot take (the core's input checks: NavqInputError is a
# ValueError): that episode goes on with Q-features only. Anything else is a bug and surfaces.
FE_ERRORS = (ValueError,)
EXECUTORS = ("single", "multi")

PARAMS = (
    Param("checkpoint", "package://navq_ros/checkpoints/synthetic/navq.pt", "an agent checkpoint with the embedded Q-model (navq.pt), "
          "or a Q-model checkpoint (qmodel.pt): package://PKG/PATH in PKG's share directory, any other path relative to the "
          "working directory (a checkout path such as checkpoints/reverie_text/navq.pt missing there: the installed copy)", read_only=True),
    Param("device", "cpu", "torch device, e.g. cpu or cuda:0", read_only=True),
    Param("threads", 1, "torch CPU threads (1 is fastest for these small per-step ops)", read_only=True, low=1, high=256),
    Param("future_beside", True, "also run the agent's future encoder (FE) here, after the Q-model, and send its outputs with the "
          "Q-features, so that agent_node only fuses (needs an agent checkpoint with FE, e.g. navq.pt; false, or a Q-model "
          "checkpoint: agent_node runs FE)", read_only=True),
    Param("max_sessions", 8, "episodes whose Q-model state is kept (the oldest is dropped first)", low=1, high=100_000),
    Param("executor", "single", "single: one thread; multi: a MultiThreadedExecutor, inference in its own callback group "
          "(parameter services and diagnostics answer during inference; on rclpy 7.1 it stalls now and then, see make_executor)",
          read_only=True, choices=EXECUTORS),
    Param("autostart", True, "configure and activate at start-up (false: wait for lifecycle transitions)", read_only=True),
    DIAGNOSTICS_PERIOD,
)



@dataclass(frozen=True)
class QModelParams:
    checkpoint: str
    device: str
    threads: int
    future_beside: bool
    max_sessions: int
    executor: str
    autostart: bool
    diagnostics_period_s: float


def make_executor(kind: str):
    """The node's executor.

    ``multi`` runs the inference group (observation and episode_result callbacks, one at a
    time) beside the default group (parameters, lifecycle, diagnostics) on two threads. On
    rclpy 7.1 that executor now and then picks an arrived observation up only ~0.5-1 s late
    (about once per 100 steps in ``navq demo`` here, with 2 or 4 threads, with or without a
    periodic wake-up), which the agent then answers history-only; ``single`` showed no such
    stall in the same runs, so it is the default. The callback groups stay as they are either way.
    """
    if kind == "multi":
        return MultiThreadedExecutor(num_threads=2)
    return SingleThreadedExecutor()


class QModelNode(ModelLifecycleNode):
    """Q-features for every candidate of every observation."""

    def __init__(self, **kwargs) -> None:
        super().__init__("qmodel_node", PARAMS, QModelParams, **kwargs)
        self._source = None  # ModelQSource once configured
        self._in_dim = 0
        self._beside = None  # FutureBeside once configured with future_beside and an agent checkpoint with FE
        self._beside_off = "not configured"  # why FE does not run here ("" when it does)
        self._encoder = None  # the agent's text encoder (FE beside's TE input)
        self._space = ""  # the agent checkpoint's observation space
        self._max_text_len = 0
        self._replay: OrderedDict[str, list[tuple[StepInput, np.ndarray]]] = OrderedDict()  # episode -> steps before its instruction
        self._fe_stats = diagnostics.Stats()
        self._active = False
        self._gate: EpisodeGate[None] = EpisodeGate(max_open=self.params.current.max_sessions)  # sessions, ended episodes
        self._stats = diagnostics.Stats()
        self._rejections = diagnostics.RejectionLog(self.get_logger().warning)
        self._late_joins = 0
        self._inference = MutuallyExclusiveCallbackGroup()  # the model runs here, one step at a time
        self._q_pub = None
        self._subs: list = []
        self._diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, qos.VIEW)
        self._diag_timer = self.create_timer(self.params.current.diagnostics_period_s, self._publish_diagnostics)

    # ------------------------------------------------------------------ lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        import torch  # deferred with the model code: ``qmodel_node --help`` answers without loading torch

        from navq_core.agent.qsource import ModelQSource
        from navq_core.checkpoints import load_q_source

        p = self.params.current
        torch.set_num_threads(p.threads)
        try:
            path = resolve(p.checkpoint)  # navq_core.paths: the user's file, else the installed copy of a checkout path
            model, agent = load_q_source(path, p.device)
        except (NavqInputError, OSError, RuntimeError) as err:
            self.get_logger().error(f"cannot load the Q-model: {err}")
            return TransitionCallbackReturn.FAILURE
        self._source = ModelQSource(model)
        self._in_dim = model.config.in_dim
        self._beside_off = self._load_beside(agent) if p.future_beside else "future_beside is false"
        self._warm_up()
        self._q_pub = self.create_lifecycle_publisher(QFeatures, topics.Q_FEATURES, qos.STEP)
        self.get_logger().info(f"loaded Q-model from {path} ({model.config.in_dim}-d views -> {model.config.q_dim}-d Q-features)")
        beside = f"on (model {self._beside.fingerprint})" if self._beside is not None else f"off ({self._beside_off})"
        self.get_logger().info(f"FE beside the Q-model: {beside}")
        return super().on_configure(state)

    def _load_beside(self, bundle) -> str:
        """The agent's TE + FE and text encoder, for FE beside the Q-model; why not, if it cannot run."""
        from navq_core.agent.future_beside import FutureBeside
        from navq_core.encoders import default_cache_dir, make_text_encoder

        if bundle is None:
            return "a Q-model checkpoint holds no FE: agent_node runs it"
        if bundle.model.fe is None:
            return "this agent has no future encoder"
        try:
            self._encoder = make_text_encoder(bundle.encoder, cache_dir=default_cache_dir())
        except (NavqInputError, OSError, RuntimeError) as err:
            self.get_logger().warning(f"FE beside the Q-model is off: cannot load the agent's text encoder: {err}")
            return f"no text encoder: {err}"
        self._beside = FutureBeside(bundle.model, self.params.current.device)
        self._space, self._max_text_len = bundle.observation_space, bundle.model.config.max_text_len
        return ""

    def _warm_up(self) -> None:
        """Two dummy steps (and FE beside on them), so the first real one does not pay torch's first-call costs."""
        self._source.reset("warm-up")
        if self._beside is not None:
            self._beside.reset("warm-up", encode_instruction(self._encoder, "warm up", self._max_text_len))
        for k in range(2):  # the first node, then one with a move into it
            step = warm_up_step(self._in_dim, k)
            q = self._source.predict("warm-up", step)
            if self._beside is not None:
                self._beside.step("warm-up", step, q)
        self._drop("warm-up")

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._subs = [
            draining_subscription(self, Observation, topics.OBSERVATION, self._on_observation, qos.STEP_IN,
                                  screen=Screen(self._screen_observation, self._reject, with_shape=True), callback_group=self._inference),
            self.create_subscription(EpisodeResult, topics.EPISODE_RESULT, self._on_result, qos.STEP_IN, callback_group=self._inference),
        ]
        if self._beside is not None:  # the latched instruction: TE for FE beside (it comes before the episode's first observation)
            self._subs.append(draining_subscription(self, Instruction, topics.INSTRUCTION, self._on_instruction, qos.LATCHED_IN,
                                                       callback_group=self._inference))
        self._active = True
        self.get_logger().info("active")
        return super().on_activate(state)

    def _stop_listening(self) -> None:
        self._active = False
        for sub in self._subs:
            self.destroy_subscription(sub)
        self._subs = []

    def _release(self) -> None:
        if self._q_pub is not None:
            self.destroy_lifecycle_publisher(self._q_pub)
            self._q_pub = None
        self._source = self._beside = self._encoder = None
        self._beside_off = "not configured"
        self._gate.clear()
        self._replay.clear()

    # ------------------------------------------------------------------ episodes
    def _reject(self, reason: str) -> None:
        self._rejections.reject("observation", reason)

    def _open(self, episode_id: str, step: int) -> None:
        if step > 0:
            self._late_joins += 1
            self.get_logger().info(f"joining episode {episode_id} at step {step}: Q-features from the trajectory seen from here on")
        self._source.reset(episode_id)
        self._gate.max_open = self.params.current.max_sessions
        closed = self._gate.start(episode_id)  # the least recently served sessions beyond max_sessions
        if self._beside is not None:
            if step > 0:  # FE beside needs the agent's whole map: agent_node runs FE for this episode
                self._beside.release(episode_id)
            elif episode_id not in self._beside:  # the observation came before its instruction: hold the steps
                self._replay[episode_id] = []
        for old in closed:
            self._drop(old)

    def _drop(self, episode_id: str) -> None:
        self._gate.close(episode_id)
        self._replay.pop(episode_id, None)
        if self._source is not None:
            self._source.release(episode_id)
        if self._beside is not None:
            self._beside.release(episode_id)

    def _on_instruction(self, msg: Instruction) -> None:
        """TE for FE beside the Q-model; then the steps that came before it, if any were held."""
        beside = self._beside
        if beside is None or self._gate.ended(msg.episode_id) or msg.episode_id in beside:
            return
        if msg.feature_space and not same_space(msg.feature_space, self._space):
            return  # agent_node refuses this episode (and says why); its Q-features go out anyway
        if self._gate.last_step(msg.episode_id) is not None and msg.episode_id not in self._replay:
            return  # joined late, or more steps came before the instruction than were held: no FE here
        try:
            beside.reset(msg.episode_id, encode_instruction(self._encoder, msg.text, self._max_text_len))
            for step, q in self._replay.pop(msg.episode_id, []):
                beside.step(msg.episode_id, step, q)
        except FE_ERRORS as err:
            beside.release(msg.episode_id)
            self.get_logger().warning(f"episode {msg.episode_id}: no FE beside the Q-model: {err}")
        while len(beside) > self.params.current.max_sessions:
            beside.release(beside.oldest())

    def _future(self, episode_id: str, step: StepInput, q: np.ndarray):
        """FE beside the Q-model on this step: (FutureOutputs, ms), or (None, 0) when it does not run."""
        beside = self._beside
        if beside is None:
            return None, 0.0
        if episode_id not in beside:
            held = self._replay.get(episode_id)
            if held is not None:
                held.append((step, q))
                if len(held) > REPLAY_KEPT:
                    self._replay.pop(episode_id)
            return None, 0.0
        t0 = time.perf_counter()
        try:
            out = beside.step(episode_id, step, q)
        except FE_ERRORS as err:
            beside.release(episode_id)
            self.get_logger().error(f"episode {episode_id} step {step.step}: FE beside the Q-model failed, agent_node runs it: {err}")
            return None, 0.0
        ms = 1e3 * (time.perf_counter() - t0)
        self._fe_stats.add(ms)
        return out, ms

    def _on_result(self, msg: EpisodeResult) -> None:
        self._gate.end(msg.episode_id)
        self._drop(msg.episode_id)

    def _screen_observation(self, head: StepHead) -> bool:
        """Before an observation is read: an ended episode's, and what the gate turns away."""
        if not self._active or self._source is None:
            return False
        if self._gate.ended(head.episode_id):
            self._reject(f"stale episode id {head.episode_id!r}: the episode has ended")
            return False
        wrong = shape_refusal(head, expected_q_dim=self._in_dim)
        if wrong:
            self._reject(wrong)
            return False
        verdict = self._gate.admit(head.episode_id, head.step)
        if verdict.admission is Admission.REJECT:
            self._reject(verdict.reason)
            return False
        return True

    def _on_observation(self, msg: Observation) -> None:
        if not self._active or self._source is None:
            return
        if self._gate.ended(msg.episode_id):  # before the conversion: a stale message costs nothing
            self._reject(f"stale episode id {msg.episode_id!r}: the episode has ended")
            return
        try:
            step = step_from_msg(msg, expected_q_dim=self._in_dim)  # the views' text space (q_data of image views)
        except NavqInputError as err:
            self._reject(str(err))
            return
        verdict = self._gate.admit(msg.episode_id, msg.step)
        if verdict.admission is Admission.REJECT:
            self._reject(verdict.reason)
            return
        if verdict.admission is Admission.NEW:
            self._open(msg.episode_id, msg.step)
        t0 = time.perf_counter()
        try:
            q = self._source.predict(msg.episode_id, step)
        except ValueError as err:  # e.g. a trajectory longer than the model's max_nodes
            self.get_logger().error(f"episode {msg.episode_id} step {msg.step}: no Q-features: {err}")
            return
        ms = 1e3 * (time.perf_counter() - t0)
        self._gate.served(msg.episode_id, msg.step)
        self._stats.add(ms)
        fe, fe_ms = self._future(msg.episode_id, step, q)
        session = self._source.sessions[msg.episode_id]
        self._q_pub.publish(q_to_msg(
            msg.episode_id, msg.step, [c.node_id for c in step.candidates], q, history_nodes=session.num_nodes,
            inference_ms=ms, stamp=self.get_clock().now().to_msg(), frame_id=msg.header.frame_id,
            fe=fe, fe_model=self._beside.fingerprint if fe is not None else "", fe_ms=fe_ms))

    # ------------------------------------------------------------------ diagnostics
    def _publish_diagnostics(self) -> None:
        self._rejections.flush()
        configured = self._source is not None
        level = diagnostics.OK if configured and self._active else diagnostics.WARN
        message = "active" if self._active else ("configured, inactive" if configured else "unconfigured")
        values = {"sessions": str(len(self._gate.open_episodes)), **self._rejections.values(),
                  "late_joins": str(self._late_joins), "future_beside": "on" if self._beside is not None else f"off: {self._beside_off}",
                  **self._stats.values("inference"), **self._fe_stats.values("fe")}
        status = diagnostics.status(f"{self.get_fully_qualified_name()}: Q-model", "navq", level, message, values)
        self._diag_pub.publish(diagnostics.array(self.get_clock().now().to_msg(), [status]))


def main(args: list[str] | None = None) -> int:
    return spin_node(args, "qmodel_node", __doc__, PARAMS, QModelNode, start=autostart,
                     executor_for=lambda node: make_executor(node.params.current.executor))


if __name__ == "__main__":
    sys.exit(main())
