"""sim_node + qmodel_node + agent_node as three processes over DDS, driven from this process.

One bring-up for the module (tests run in file order; the Q-model kill comes last):
the nodes walk the same trajectories with the same metrics as the in-process evaluator,
sim_node rejects bad decisions and times out a silent agent, parameters are validated,
and killing the Q-model degrades the agent to history-only until it comes back. When the
bring-up stops, every node must exit 0 on SIGINT. The module talks over UDP loopback only
(conftest.fault_env: a SIGKILLed node breaks Fast DDS shared memory for its successor).
"""

from __future__ import annotations

import math
import signal
import time
from collections.abc import Iterator
from types import SimpleNamespace

import pytest

pytest.importorskip("navq_msgs", reason="navq_msgs is not built into this environment (run `make setup`)")

from lifecycle_msgs.msg import Transition  # noqa: E402
from lifecycle_msgs.srv import ChangeState  # noqa: E402
from navq_msgs.msg import Decision  # noqa: E402
from rcl_interfaces.srv import GetParameters, SetParameters  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from conftest import SPLIT, STARTUP_S, assert_alive, brought_up, sim_overrides  # noqa: E402
from navq_ros import qos, topics  # noqa: E402
from navq_ros.driver import EpisodeDriver  # noqa: E402
from navq_core.process import Bringup  # noqa: E402
from navq_ros.launcher import launch_specs  # noqa: E402

EPISODE_S = 60.0


@pytest.fixture(scope="module")
def system(fault_env, checkpoints, overlay_dir) -> Iterator[SimpleNamespace]:
    overrides = {"sim_node": sim_overrides(min_listeners=3),  # agent, Q-model and the driver all get step 0
                 "agent_node": {"q_deadline_ms": 10_000.0}}  # never history-only by accident
    specs = launch_specs(None, str(checkpoints.navq), ["sim_node", "qmodel_node", "agent_node"], overlay_dir / "nodes", overrides)
    with brought_up(specs, fault_env, "test_driver") as (bringup, driver, log):
        yield SimpleNamespace(bringup=bringup, driver=driver, log=log, ckpt=checkpoints.navq)


def _alive(bringup: Bringup) -> None:
    assert_alive(bringup)


def _logged(system, node: str, text: str, timeout: float = 10.0) -> bool:
    """Whether ``node`` printed ``text`` (its output comes through a pipe, behind DDS: wait for it)."""
    return system.driver.spin_until(lambda: any(text in ln for ln in system.log.of(node)), timeout)


def _call(driver: EpisodeDriver, srv_type, name: str, request, timeout: float = 10.0):
    client = driver.create_client(srv_type, name)
    try:
        assert driver.spin_until(client.service_is_ready, timeout), f"service {name} not available"
        future = client.call_async(request)
        assert driver.spin_until(future.done, timeout), f"service {name} did not answer"
        return future.result()
    finally:
        driver.destroy_client(client)


def _set(driver: EpisodeDriver, node: str, name: str, value):
    result = _call(driver, SetParameters, f"/{node}/set_parameters",
                   SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()]))
    return result.results[0]


def _lifecycle(driver: EpisodeDriver, node: str, transition: int) -> bool:
    return _call(driver, ChangeState, f"/{node}/change_state", ChangeState.Request(transition=Transition(id=transition))).success


@pytest.fixture(scope="module")
def reference(checkpoints):
    """The in-process evaluator (run_batch, greedy, batch 1) on the same episodes."""
    return checkpoints.reference


@pytest.mark.slow
def test_nodes_match_the_inprocess_evaluator(system, reference) -> None:
    assert any(run.stopped for run, _ in reference) and not all(run.stopped for run, _ in reference), "want both endings"
    for k, (run, scored) in enumerate(reference):
        trace = system.driver.run_episode(index=k, timeout=EPISODE_S, check=lambda: _alive(system.bringup))
        r = trace.result
        assert r.instr_id == run.instr_id
        assert tuple(r.trajectory) == run.trajectory, f"episode {k}"
        assert (r.pred_object_id or None) == run.pred_obj_id
        assert r.stopped == run.stopped and r.outcome == ("stopped" if run.stopped else "budget")
        assert (r.success, r.oracle_success, r.rgs) == (scored.success, scored.oracle_success, scored.rgs)
        assert r.spl == pytest.approx(scored.spl) and r.rgspl == pytest.approx(scored.rgspl)
        assert r.tl == pytest.approx(scored.tl) and r.shortest == pytest.approx(scored.shortest)
        decisions = [s.decision for s in trace.steps]
        assert all(d is not None for d in decisions) and len(decisions) == r.step
        assert len(r.round_trip_ms) == r.step and 0 < min(r.round_trip_ms)  # sim_node timed each decision it applied
        assert not any(d.history_only for d in decisions), "a decision went without Q-features"
        # FE ran beside the Q-model, in qmodel_node (step 0 may come there before its instruction:
        # it is then held and replayed, or FE runs in agent_node for that step).
        assert all(d.future_beside for d in decisions[1:]), [d.future_beside for d in decisions]
        assert all(s.q_features.fe_model and len(s.q_features.map_node_ids) == len(s.decision.slot_ids) for s in trace.steps[1:])
        for d in decisions:  # every slot has a score of every branch, the weights are a softmax
            assert len(d.fused_scores) == len(d.global_scores) == len(d.local_scores) == len(d.future_scores) == len(d.slot_ids)
            assert sum(d.fusion_weights) == pytest.approx(1.0, abs=1e-4)
        assert [s.q_features.history_nodes for s in trace.steps] == sorted(s.q_features.history_nodes for s in trace.steps)


def test_sim_rejects_bad_decisions_and_times_out(system) -> None:
    driver = system.driver
    pub = driver.create_publisher(Decision, topics.DECISION, qos.STEP)
    try:
        assert driver.spin_until(lambda: pub.get_subscription_count() > 0, 10)
        me = "/agent_node"  # this test stands in for agent_node (sim_node's decision_source)
        pub.publish(Decision(episode_id="no-such-episode#9", step=0, stop=True, source=me))  # stale: nothing runs
        assert _logged(system, "sim_node", "stale episode id 'no-such-episode#9'")

        assert _lifecycle(driver, "agent_node", Transition.TRANSITION_DEACTIVATE)  # this test answers instead
        assert _set(driver, "sim_node", "min_listeners", 2).successful
        start = driver.start_episode(index=0, timeout=EPISODE_S)
        trace = driver.trace(start.episode_id)
        assert driver.spin_until(lambda: trace.steps and trace.steps[0].node_id, 10)  # step 0 is out
        pub.publish(Decision(episode_id=start.episode_id, step=5, stop=True, source=me))  # wrong step: rejected, episode goes on
        pub.publish(Decision(episode_id=start.episode_id, step=0, waypoint_id="nowhere", source=me))  # unknown node: episode fails
        assert driver.spin_until(lambda: trace.result is not None, 10)
        assert trace.result.outcome == "rejected" and "nowhere" in trace.result.reason
        assert not trace.result.success and trace.result.spl == 0.0
        assert _logged(system, "sim_node", "decision for step 5, the current step is 0")

        assert _set(driver, "sim_node", "decision_timeout_s", 1.0).successful
        t0 = time.monotonic()
        start = driver.start_episode(index=1, timeout=EPISODE_S)
        trace = driver.trace(start.episode_id)
        assert driver.spin_until(lambda: trace.result is not None, 15)
        assert trace.result.outcome == "timeout" and time.monotonic() - t0 >= 1.0
    finally:
        _set(driver, "sim_node", "decision_timeout_s", 60.0)
        _set(driver, "sim_node", "min_listeners", 3)
        driver.destroy_publisher(pub)
        assert _lifecycle(driver, "agent_node", Transition.TRANSITION_ACTIVATE)
    trace = driver.run_episode(index=2, timeout=EPISODE_S, check=lambda: _alive(system.bringup))  # the agent is back
    assert trace.result.outcome in ("stopped", "budget")
    _alive(system.bringup)


def test_a_transition_the_state_lacks_is_refused_and_the_node_lives(system) -> None:
    driver = system.driver
    for node in ("agent_node", "qmodel_node"):  # both active: activate again is not a transition of "active"
        assert not _lifecycle(driver, node, Transition.TRANSITION_ACTIVATE)
        assert _logged(system, node, "refused lifecycle transition 3")
    driver.spin_for(0.5)
    _alive(system.bringup)
    assert driver.run_episode(index=0, timeout=EPISODE_S, check=lambda: _alive(system.bringup)).result.outcome in ("stopped", "budget")


def test_parameters_are_validated(system) -> None:
    driver = system.driver
    bad = _set(driver, "agent_node", "q_deadline_ms", -5.0)
    assert not bad.successful and "q_deadline_ms" in bad.reason
    nan = _set(driver, "agent_node", "q_deadline_ms", math.nan)
    assert not nan.successful and "q_deadline_ms" in nan.reason
    assert not _set(driver, "agent_node", "checkpoint", "/elsewhere.pt").successful  # read-only
    assert not _set(driver, "sim_node", "max_steps", 0).successful
    assert not _set(driver, "sim_node", "min_listeners", -1).successful
    assert not _set(driver, "sim_node", "frame_id", 3).successful  # wrong type
    ok = _set(driver, "agent_node", "q_deadline_ms", 750.0)
    assert ok.successful, ok.reason
    result = _call(driver, GetParameters, "/agent_node/get_parameters", GetParameters.Request(names=["q_deadline_ms"]))
    assert result.values[0].double_value == 750.0


def test_diagnostics_report_every_node(system) -> None:
    from diagnostic_msgs.msg import DiagnosticArray

    driver = system.driver
    driver.run_episode(index=0, timeout=EPISODE_S, check=lambda: _alive(system.bringup))  # something to report on
    seen: dict[str, dict[str, str]] = {}

    def on_diag(msg: DiagnosticArray) -> None:
        for st in msg.status:
            seen[st.name] = {kv.key: kv.value for kv in st.values}

    sub = driver.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, on_diag, qos.VIEW)
    try:
        assert driver.spin_until(lambda: len(seen) >= 3, 10), seen
    finally:
        driver.destroy_subscription(sub)
    by_node = {name.split(":")[0]: values for name, values in seen.items()}
    assert float(by_node["/agent_node"]["inference_ms_median"]) > 0 and "decision_rate_hz" in by_node["/agent_node"]
    assert float(by_node["/qmodel_node"]["inference_ms_median"]) > 0
    assert by_node["/qmodel_node"]["future_beside"] == "on" and float(by_node["/qmodel_node"]["fe_ms_median"]) > 0
    assert int(by_node["/agent_node"]["future_beside_decisions"]) > 0
    assert int(by_node["/sim_node"]["episodes_run"]) >= 1 and "round_trip_ms_median" in by_node["/sim_node"]


def test_goal_pose_for_nav2(system) -> None:
    from geometry_msgs.msg import PoseStamped

    from navq_core.sim.scenes import synthetic_source

    driver = system.driver
    poses: list[PoseStamped] = []
    sub = driver.create_subscription(PoseStamped, topics.GOAL_POSE, poses.append, qos.VIEW)
    assert driver.spin_until(lambda: sub.get_publisher_count() >= 1, 10)  # matched before the first goal goes out
    assert _set(driver, "agent_node", "publish_goal_pose", True).successful
    assert _set(driver, "agent_node", "goal_frame_id", "odom").successful
    try:
        trace = driver.run_episode(index=0, timeout=EPISODE_S, check=lambda: _alive(system.bringup))
        moves = [s.decision.waypoint_id for s in trace.steps if not s.decision.stop]
        assert driver.spin_until(lambda: len(poses) >= len(moves), 5)
    finally:
        _set(driver, "agent_node", "publish_goal_pose", False)
        driver.destroy_subscription(sub)
    graph = synthetic_source(SPLIT, 0, 1, 1).graph(trace.result.scan)
    assert len(poses) == len(moves)
    for pose, node in zip(poses, moves):
        assert pose.header.frame_id == "odom"
        p = pose.pose.position
        assert (p.x, p.y, p.z) == pytest.approx(tuple(graph.position(node)))
        q = pose.pose.orientation
        assert q.x ** 2 + q.y ** 2 + q.z ** 2 + q.w ** 2 == pytest.approx(1.0)


@pytest.mark.slow
def test_killing_the_qmodel_degrades_and_restarting_restores(system, reference) -> None:
    driver, bringup = system.driver, system.bringup
    # An episode that runs to the budget (15 decisions), the longest of them.
    longest = max(range(len(reference)), key=lambda k: (not reference[k][0].stopped, len(reference[k][0].trajectory)))
    assert _set(driver, "agent_node", "q_deadline_ms", 800.0).successful
    start = driver.start_episode(index=longest, timeout=EPISODE_S)
    trace = driver.trace(start.episode_id)
    assert driver.spin_until(lambda: trace.steps and trace.steps[0].decision is not None, 20)
    assert not trace.steps[0].decision.history_only
    bringup.stop_node("qmodel_node", signal.SIGKILL)  # a crash, not a clean exit
    assert driver.spin_until(lambda: trace.result is not None, EPISODE_S, check=lambda: _alive(bringup))
    flags = [s.decision.history_only for s in trace.steps if s.decision is not None]
    assert trace.result.outcome in ("stopped", "budget") and flags[-1], flags
    assert _logged(system, "agent_node", "deciding history-only")
    if len(flags) > 3:  # one deadline, then degraded: no more waiting
        waits = [s.decision.q_wait_ms for s in trace.steps if s.decision is not None and s.decision.history_only]
        assert sum(w > 500.0 for w in waits) <= 2, waits

    mark = len(bringup.output("qmodel_node"))
    bringup.start_node("qmodel_node")
    bringup.wait_for_line("qmodel_node", r"\bactive\b", STARTUP_S, after=mark)
    assert driver.spin_until(lambda: driver.count_publishers(topics.Q_FEATURES) >= 1, 20)
    assert _set(driver, "agent_node", "q_deadline_ms", 10_000.0).successful  # a fresh process's first step may be slow
    # One episode to settle: a volatile observation sent before sim_node's writer has matched the new
    # qmodel_node's reader never reaches it (seen once in CI under load: the new process joined at
    # step 1, with sim_node's listener count met, likely by the killed process's reader, which stays
    # in the graph until its lease expires). The restored system is the next episode's.
    shortest = min(range(len(reference)), key=lambda k: len(reference[k][0].trajectory))
    driver.run_episode(index=shortest, timeout=EPISODE_S, check=lambda: _alive(bringup))
    trace = driver.run_episode(index=longest, timeout=EPISODE_S, check=lambda: _alive(bringup))
    flags = [s.decision.history_only for s in trace.steps if s.decision is not None]
    assert flags and not any(flags), flags
    assert tuple(trace.result.trajectory) == reference[longest][0].trajectory  # full foresight again
