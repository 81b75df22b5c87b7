"""EpisodeDriver: a node that runs episodes on sim_node and watches them go.

It starts episodes through the ``start_episode`` service, follows each step's
observation and decision (node, candidates, scores, the observation -> decision latency)
and returns the episode's result: what ``navq demo``, ``navq bench ros`` and the tests use.
It spins its own executor, so callers stay plain sequential code (like
nav2_simple_commander's verbs)::

    with ros_session() as own:
        driver = own(EpisodeDriver())
        driver.wait_ready(need_q_model=True, timeout=60)
        trace = driver.run_episode(index=0, timeout=60)
        print(trace.result.success, trace.result.trajectory)
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import TypeVar

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

from diagnostic_msgs.msg import DiagnosticArray
from navq_msgs.msg import Decision, EpisodeResult, Observation, QFeatures
from navq_msgs.srv import StartEpisode

from navq_core.cli import EXIT_INTERRUPTED

from navq_ros import qos, topics
from navq_ros.cdr import StepHead
from navq_ros.nodes.common import Screen, draining_subscription
from navq_ros.sources import from_source
from navq_ros.shutdown import TeardownWatchdog, settle, take_cut_short, try_shutdown

UNDECODABLE_LOG_S = 5.0  # a driver logs bytes it cannot read at most this often (it counts nothing: it is not a node under test)
SETTLE_S = 1.0  # after every node is visible: let discovery reach every pair of them
RETRY_S = 0.5  # between refused start_episode calls
# How long one start_episode round trip may take before it is sent again. Fast DDS drops a
# service response when the server has not yet matched the client's response reader (100 ms
# grace), which a loaded machine can outlast just after a new server appears.
ANSWER_S = 5.0
LATE_S = 2.0  # how long a step's messages may trail the episode's result
DIAGNOSTICS_S = 1.2  # a little over the nodes' default diagnostics period: their last counts reach the driver
# What a command leaves with when its ROS teardown hangs (navq_ros/shutdown.py) other than
# after Ctrl-C (then navq's EXIT_INTERRUPTED): its own result is not known yet, and what it
# would write after the session is lost, so it fails.
EXIT_TEARDOWN_HUNG = 1


N = TypeVar("N", bound=Node)


@contextmanager
def ros_session() -> Iterator[Callable[[N], N]]:
    """``rclpy.init()`` for a command's own nodes (its drivers); yields ``own(node) -> node``.

    On the way out, however it is left (Ctrl-C included), the owned nodes are destroyed,
    newest first, then ``rclpy.try_shutdown()`` (the Jazzy idiom; rclpy's SIGINT handler may
    have shut the context down already: after Ctrl-C they wait for that shutdown to finish,
    :func:`navq_ros.shutdown.settle`). Open a :class:`~navq_core.process.Bringup` inside
    it, so that the child processes stop before this process leaves the graph. The teardown
    is bounded as the nodes' is (:class:`~navq_ros.shutdown.TeardownWatchdog`): hung in the
    middleware, the process leaves after 5 s with ``EXIT_INTERRUPTED`` after Ctrl-C and
    ``EXIT_TEARDOWN_HUNG`` otherwise, and nothing after the ``with`` runs: write a command's
    outputs inside it, once the Bringup has ended.
    """
    rclpy.init()
    nodes: list[Node] = []
    code = EXIT_TEARDOWN_HUNG

    def own(node: N) -> N:
        nodes.append(node)
        return node

    try:
        yield own
    except KeyboardInterrupt:
        code = EXIT_INTERRUPTED
        settle()  # rclpy's signal thread may still be inside rcl_shutdown: let it finish first
        raise
    finally:
        with TeardownWatchdog(code):
            for node in reversed(nodes):
                node.destroy_node()
            try_shutdown()


@dataclass
class StepTrace:
    """One decision step as the driver saw it."""

    step: int
    node_id: str  # "" when the driver does not watch observations
    candidate_ids: list[str]
    obs_stamp_ns: int  # sim_node's stamp when it published the observation
    decision: Decision | None = None
    decided_ns: int | None = None  # when the driver received the decision (same clock)
    q_features: QFeatures | None = None

    @property
    def latency_ms(self) -> float | None:
        """Observation published -> decision received, through the processes."""
        return None if self.decided_ns is None else (self.decided_ns - self.obs_stamp_ns) / 1e6


def _ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


@dataclass
class EpisodeTrace:
    episode_id: str
    instr_id: str
    index: int
    steps: list[StepTrace] = field(default_factory=list)
    result: EpisodeResult | None = None

    @property
    def history_only_steps(self) -> int:
        """Decisions made without Q-features (the Q-model down or late)."""
        return sum(1 for s in self.steps if s.decision is not None and s.decision.history_only)


class EpisodeDriver(Node):
    """Starts episodes and records their steps (see the module docstring).

    ``watch_observations=False`` skips the (large) observation messages: the steps then
    know only their decision and its observation stamp (enough for latencies).
    ``watch_decisions=False`` skips the decisions too: the traces then have their results only
    (sim_node's round trips, trajectory and scores), and this process reads nothing per step.
    """

    def __init__(self, name: str = "navq_driver", watch_observations: bool = True, decision_source: str = "agent_node",
                 watch_decisions: bool = True, **kwargs) -> None:
        super().__init__(name, **kwargs)
        self._decision_source = decision_source  # decisions of any other node are not the episode's (navq_ros.sources)
        self._client = self.create_client(StartEpisode, topics.START_EPISODE)
        self._linked = False  # a probe has come back from the current start_episode server
        self._traces: dict[str, EpisodeTrace] = {}
        self._orphans: dict[str, list] = {}  # messages that came before the service response
        self._forgotten: set[str] = set()  # episodes whose late messages are dropped (forget)
        self._watch_observations = watch_observations
        if watch_observations:
            draining_subscription(self, Observation, topics.OBSERVATION, self._on_observation, qos.STEP_IN,
                                  screen=Screen(self._screen, self._undecodable))
        self._watch_decisions = watch_decisions
        if watch_decisions:
            draining_subscription(self, Decision, topics.DECISION, self._on_decision, qos.STEP_IN,
                                  screen=Screen(self._screen, self._undecodable, with_source=True))  # a flood must not push ours out
        self.create_subscription(QFeatures, topics.Q_FEATURES, self._on_q, qos.STEP_IN)
        self.create_subscription(EpisodeResult, topics.EPISODE_RESULT, self._on_result, qos.STEP_IN)
        self.rejected: dict[str, int] = {}  # node -> messages it rejected (its /diagnostics rejected_messages), latest
        self.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._on_diagnostics, qos.VIEW)
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self)

    # ------------------------------------------------------------------ spinning
    def _spin_once(self, timeout_s: float) -> None:
        """One executor turn. Ctrl-C reaches rclpy's SIGINT handler, which shuts the context down,
        and the executor may say so (ExternalShutdownException) before Python raises
        KeyboardInterrupt: both are the same interrupt to whoever drives the episodes. So is a
        RuntimeError from a take that Ctrl-C cut short (:func:`~navq_ros.shutdown.take_cut_short`)."""
        try:
            self._executor.spin_once(timeout_sec=timeout_s)
        except ExternalShutdownException as err:
            raise KeyboardInterrupt from err
        except RuntimeError as err:
            if not take_cut_short(self.context):
                raise
            raise KeyboardInterrupt from err

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            self._spin_once(min(left, 0.05))

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            count = next((kv.value for kv in status.values if kv.key == "rejected_messages"), None)
            node = status.name.split(": ")[0]  # "<node>: <what>" (navq_ros.diagnostics); /diagnostics is absolute
            if count is not None and count.isdigit() and (node.rsplit("/", 1)[0] or "/") == self.get_namespace():
                self.rejected[node] = int(count)  # the nodes of this driver's namespace only

    def rejected_counts(self) -> dict[str, int]:
        """Each node's rejected messages so far, after waiting out one diagnostics period."""
        self.spin_for(DIAGNOSTICS_S)
        return dict(sorted(self.rejected.items()))

    def spin_until(self, done: Callable[[], bool], timeout: float, check: Callable[[], None] | None = None) -> bool:
        """Spin until ``done()`` (True) or the timeout (False); ``check`` may raise to abort."""
        end = time.monotonic() + timeout
        while not done():
            if check is not None:
                check()
            left = end - time.monotonic()
            if left <= 0:
                return False
            self._spin_once(min(left, 0.05))
        return True

    def wait_ready(self, need_q_model: bool, timeout: float, check: Callable[[], None] | None = None) -> None:
        """Wait until sim_node serves, agent_node (and qmodel_node) listen and publish.

        Raises:
            TimeoutError: naming what is still missing.
        """
        others = 2 if need_q_model else 1  # observation subscribers besides this driver
        mine = 1 if self._watch_observations else 0

        def missing() -> list[str]:
            out = []
            if not self._client.service_is_ready():
                out.append(f"service {topics.START_EPISODE}")
            if self.count_publishers(topics.DECISION) < 1:
                out.append(f"a {topics.DECISION} publisher (agent_node)")
            if self.count_subscribers(topics.OBSERVATION) < mine + others:
                out.append(f"{others} {topics.OBSERVATION} subscriber(s) (agent_node{', qmodel_node' if need_q_model else ''})")
            if need_q_model and self.count_publishers(topics.Q_FEATURES) < 1:
                out.append(f"a {topics.Q_FEATURES} publisher (qmodel_node)")
            return out

        if not self.spin_until(lambda: not missing(), timeout, check):
            raise TimeoutError(f"nodes not ready after {timeout:g} s; missing: {'; '.join(missing())}")
        self.spin_for(SETTLE_S)
        self._linked = False  # the server may be a new one (sim_node gave way to map_bridge_node)
        self._probe(time.monotonic() + timeout, check)

    def _probe(self, end: float, check: Callable[[], None] | None) -> None:
        """Send the always-refused probe until an answer comes back: from then on the server's
        responses reach this client, so a real start's answer cannot be lost (see ANSWER_S)."""
        while not self._linked:
            future = self._client.call_async(StartEpisode.Request(index=topics.PROBE_INDEX))
            left = end - time.monotonic()
            if self.spin_until(future.done, max(0.1, min(ANSWER_S, left)), check):
                self._linked = True
            else:
                self._client.remove_pending_request(future)
                if time.monotonic() >= end:
                    raise TimeoutError(f"service {topics.START_EPISODE} answered no probe (index {topics.PROBE_INDEX}) "
                                       f"within {ANSWER_S:g} s per try")

    # ------------------------------------------------------------------ episodes
    def start_episode(self, index: int = -1, instr_id: str = "", timeout: float = 30.0,
                      check: Callable[[], None] | None = None, text: str = "") -> StartEpisode.Response:
        """Call start_episode until it is accepted (a refusal is retried until the timeout)."""
        end = time.monotonic() + timeout
        self._probe(end, check)
        while True:
            future = self._client.call_async(StartEpisode.Request(index=index, instr_id=instr_id, text=text))
            if not self.spin_until(future.done, max(0.1, end - time.monotonic()), check):
                self._linked = False
                raise TimeoutError(f"start_episode did not answer within {timeout:g} s")
            response = future.result()
            if response.accepted:
                trace = EpisodeTrace(response.episode_id, response.instr_id, response.index)
                self._traces[response.episode_id] = trace
                for msg in self._orphans.pop(response.episode_id, []):
                    self._dispatch(msg)
                return response
            if time.monotonic() > end:
                raise TimeoutError(f"start_episode refused for {timeout:g} s: {response.message}")
            self.spin_for(RETRY_S)

    def run_episode(self, index: int = -1, instr_id: str = "", timeout: float = 120.0,
                    check: Callable[[], None] | None = None, text: str = "") -> EpisodeTrace:
        """Start an episode and wait for its result (``text``: the instruction, for map_bridge_node)."""
        response = self.start_episode(index, instr_id, timeout, check, text)
        trace = self._traces[response.episode_id]
        if not self.spin_until(lambda: trace.result is not None, timeout, check):
            raise TimeoutError(f"episode {response.episode_id} did not end within {timeout:g} s")
        if self._watch_decisions:  # the result comes from sim_node, the last decision from agent_node: let the latter land too
            self.spin_until(lambda: sum(s.decision is not None for s in trace.steps) >= trace.result.step, LATE_S)
        return trace

    def trace(self, episode_id: str) -> EpisodeTrace:
        return self._traces[episode_id]

    def forget(self, episode_id: str) -> None:
        """Drop an episode's trace and whatever of it comes later (a long run keeps no history)."""
        self._traces.pop(episode_id, None)
        self._orphans.pop(episode_id, None)
        self._forgotten.add(episode_id)

    # ------------------------------------------------------------------ callbacks
    def _dispatch(self, msg) -> None:
        {Observation: self._on_observation, Decision: self._on_decision, QFeatures: self._on_q,
         EpisodeResult: self._on_result}[type(msg)](msg)

    def _known(self, msg) -> EpisodeTrace | None:
        trace = self._traces.get(msg.episode_id)
        if trace is None and msg.episode_id not in self._forgotten:
            self._orphans.setdefault(msg.episode_id, []).append(msg)
        return trace

    def _step(self, trace: EpisodeTrace, step: int) -> StepTrace:
        """The trace of a step, opened by whichever of its messages comes first."""
        found = next((s for s in reversed(trace.steps) if s.step == step), None)
        if found is None:
            found = StepTrace(step, "", [], 0)
            trace.steps.append(found)
            trace.steps.sort(key=lambda s: s.step)
        return found

    def _screen(self, head: StepHead) -> bool:
        """Read a message only for an episode not forgotten, and a decision only from decision_source."""
        if head.episode_id in self._forgotten:
            return False
        return head.source is None or from_source(head.source, self._decision_source, self.get_namespace())

    def _undecodable(self, why: str) -> None:
        self.get_logger().warning(why, throttle_duration_sec=UNDECODABLE_LOG_S)

    def _on_observation(self, msg: Observation) -> None:
        trace = self._known(msg)
        if trace is not None:
            step = self._step(trace, msg.step)
            step.node_id, step.candidate_ids = msg.node_id, [c.id for c in msg.candidates]
            step.obs_stamp_ns = _ns(msg.header.stamp)

    def _on_decision(self, msg: Decision) -> None:
        if not from_source(msg.source, self._decision_source, self.get_namespace()):
            return
        now = self.get_clock().now().nanoseconds
        trace = self._known(msg)
        step = None if trace is None else self._step(trace, msg.step)
        if step is not None and step.decision is None:
            step.decision, step.decided_ns = msg, now
            step.obs_stamp_ns = step.obs_stamp_ns or _ns(msg.observation_stamp)  # the same stamp, when both came

    def _on_q(self, msg: QFeatures) -> None:
        trace = self._known(msg)
        step = None if trace is None else self._step(trace, msg.step)
        if step is not None:
            step.q_features = msg

    def _on_result(self, msg: EpisodeResult) -> None:
        trace = self._known(msg)
        if trace is not None:
            trace.result = msg

    def destroy_node(self) -> None:
        self._executor.remove_node(self)
        self._executor.shutdown(timeout_sec=1.0)
        super().destroy_node()


__all__ = ["EpisodeDriver", "EpisodeTrace", "StepTrace"]
