"""Safe beside others (issue #33), over real DDS between real processes.

- two ``navq demo`` at once on one machine: each its own domain, each the lone run's numbers;
- two sim + Q-model + agent systems in two namespaces of one domain, at once: each walks like the evaluator;
- a foreign episode source and a foreign agent: refused, logged once, no goal pose, the own episode unchanged;
- a flood of 10,000 foreign and malformed messages against agent_node and sim_node: the episode
  walks as alone, nothing dies, memory flat, the rejections counted in /diagnostics and logged
  throttled (the latency ratio is printed; ``navq bench flood`` measures it);
- a real message followed by 20,000 foreign ones while its reader is busy is still taken (qos.STEP_IN).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("rclpy", reason="rclpy is not installed in this environment (run `make setup`)")

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PoseStamped  # noqa: E402
from navq_msgs.msg import Decision, Instruction, Observation  # noqa: E402
from std_msgs.msg import Header  # noqa: E402

from conftest import REPO, STARTUP_S, LineLog, sim_overrides  # noqa: E402
from navq_core.process import Bringup  # noqa: E402
from navq_ros import qos, topics  # noqa: E402
from navq_ros.driver import EpisodeDriver, ros_session  # noqa: E402
from navq_ros.flood import FLOOD_MESSAGES as FLOOD, FLOOD_RATIO_TARGET, REAL, Flooder  # noqa: E402
from navq_ros.launcher import launch_specs  # noqa: E402
from navq_ros.soak import rss_bytes  # noqa: E402

EPISODE_S = 90.0
RSS_GROWTH_MAX = 0.10  # "memory stays flat": at most 10% over the flood


def _alive(*bringups: Bringup) -> None:
    for b in bringups:
        dead = b.failed()
        assert dead is None, f"{dead[0]} exited ({dead[1]}): {b.output(dead[0])[-5:]}"


def _walks_like(trace, run, decisions: bool = True) -> None:
    """The episode ended as the in-process evaluator's run did; ``decisions``: and this driver saw
    every decision, none history-only (under a flood the driver itself may miss some)."""
    r = trace.result
    assert r.outcome != "timeout", f"episode {r.episode_id} timed out ({r.reason})"
    assert r.instr_id == run.instr_id and tuple(r.trajectory) == run.trajectory
    assert r.outcome == ("stopped" if run.stopped else "budget")
    if not decisions:
        return
    steps = [s for s in trace.steps if s.step < r.step]  # (a flood's made-up observations open steps of their own in the trace)
    bad = [(s.step, "missing" if s.decision is None else "history-only") for s in steps if s.decision is None or s.decision.history_only]
    assert not bad, f"episode {r.episode_id}: steps {bad} of {len(trace.steps)}"


def _latencies_ms(trace) -> list[float]:
    """Observation stamp (sim_node) -> decision receipt (here), per step: what the flood would slow."""
    return [(s.decided_ns - s.obs_stamp_ns) / 1e6 for s in trace.steps if s.step < trace.result.step and s.decision is not None
            and s.obs_stamp_ns]


def _median(xs: list[float]) -> float:
    xs = sorted(xs)
    return xs[len(xs) // 2]


# ----------------------------------------------------------------------------- the pieces
def test_a_claimed_domain_is_not_handed_out_again_and_a_busy_one_is_skipped() -> None:
    import socket

    from navq_ros.isolation import claim_free_domain, rtps_ports

    first, lock = claim_free_domain(start=10)
    try:
        second, lock2 = claim_free_domain(start=first - 1)  # the search passes ``first``: it is held
        lock2.close()
        assert second != first
        busy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # a DDS participant of another system on the next free id
        busy.bind(("0.0.0.0", rtps_ports(second)[0]))
        try:
            third, lock3 = claim_free_domain(start=second - 1)
            lock3.close()
            assert third not in (first, second)
        finally:
            busy.close()
    finally:
        lock.close()


def test_isolated_sets_and_restores_the_environment(monkeypatch) -> None:
    from navq_ros.isolation import isolated

    monkeypatch.setenv("ROS_DOMAIN_ID", "7")
    monkeypatch.delenv("ROS_AUTOMATIC_DISCOVERY_RANGE", raising=False)
    with isolated() as iso:
        assert os.environ["ROS_DOMAIN_ID"] == str(iso.domain_id) != "7" and os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert os.environ["ROS_DOMAIN_ID"] == "7" and "ROS_AUTOMATIC_DISCOVERY_RANGE" not in os.environ
    with isolated(42) as iso:
        assert iso.as_dict() == {"ros_domain_id": 42, "discovery": "localhost"}
    with isolated(network=True) as iso:
        assert iso.as_dict() == {"ros_domain_id": 7, "discovery": "network"} and "ROS_AUTOMATIC_DISCOVERY_RANGE" not in os.environ


@pytest.mark.parametrize(("given", "expected"), [("", ""), ("robot1", "/robot1"), ("/lab/robot1/", "/lab/robot1")])
def test_namespaces_are_normalised(given: str, expected: str) -> None:
    from navq_ros.isolation import normalize_namespace

    assert normalize_namespace(given) == expected


@pytest.mark.parametrize("bad", ["robot 1", "1robot", "lab//robot", "ro-bot"])
def test_a_bad_namespace_or_domain_is_one_line(bad: str) -> None:
    from navq_core.errors import NavqInputError
    from navq_ros.isolation import isolated, normalize_namespace

    with pytest.raises(NavqInputError, match="^--namespace: .* is not a ROS namespace"):
        normalize_namespace(bad)
    with pytest.raises(NavqInputError, match=r"^--domain-id: must lie in \[0, 232\], got 300"):
        with isolated(300):
            pass


def test_launch_specs_put_every_node_in_the_namespace_and_hand_the_agent_its_source(tmp_path: Path) -> None:
    import yaml

    from navq_ros.launcher import launch_specs

    specs = launch_specs(None, None, ["map_bridge_node", "agent_node"], tmp_path, namespace="robot1")
    for spec in specs:
        assert "__ns:=/robot1" in spec.argv, spec.argv
    overlay = yaml.safe_load((tmp_path / "navq_overrides.yaml").read_text())
    assert overlay["/**/agent_node"]["ros__parameters"]["episode_sources"] == ["map_bridge_node"]
    assert not any("__ns" in a for s in launch_specs(None, None, ["sim_node"], tmp_path / "root") for a in s.argv)


@pytest.mark.parametrize(("stamped", "expected", "namespace", "ok"), [
    ("/sim_node", "sim_node", "/", True), ("/robot1/sim_node", "sim_node", "/robot1", True),
    ("/sim_node", "sim_node", "/robot1", False), ("/foreign_sim", "sim_node", "/", False), ("", "sim_node", "/", False),
    ("/robot1/map_bridge_node", ("sim_node", "map_bridge_node"), "/robot1", True), ("/anything", "*", "/", True),
    ("/lab/sim_node", "/lab/sim_node", "/robot1", True),
])
def test_sources_match_by_fully_qualified_name(stamped, expected, namespace, ok) -> None:
    from navq_ros.sources import check_source_name, from_source

    assert from_source(stamped, expected, namespace) is ok
    assert check_source_name("sim node") and check_source_name("") and not check_source_name("/robot1/sim_node")


def test_the_rejection_log_logs_the_first_then_a_count_per_period() -> None:
    from navq_ros.diagnostics import RejectionLog

    now, lines = [0.0], []
    log = RejectionLog(lines.append, period_s=5.0, clock=lambda: now[0])
    for k in range(1000):
        log.reject("observation", f"bad {k}")
        now[0] += 0.001
    log.reject("decision", "stale")
    assert lines == ["rejected observation: bad 0", "rejected decision: stale"]
    now[0] = 5.5
    log.flush()
    assert lines[2:] == ["rejected 999 more observation in the last 5 s (last: bad 999)"]
    log.reject("observation", "bad again")  # a new period: in full again
    assert lines[3:] == ["rejected observation: bad again"]
    assert log.values() == {"rejected_messages": "1002", "rejected_decision": "1", "rejected_observation": "1001"}


# ----------------------------------------------------------------------------- two demos at once
def _demo_params(tmp_path: Path) -> Path:
    """The shipped params with a long Q-feature deadline: no step decides history-only on a busy machine."""
    import yaml

    data = yaml.safe_load((REPO / "config" / "navq.yaml").read_text())
    data["/**/agent_node"]["ros__parameters"]["q_deadline_ms"] = 30_000.0
    path = tmp_path / "navq.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _demo(cwd: Path, params: Path, episodes: int) -> subprocess.Popen:
    cwd.mkdir(parents=True, exist_ok=True)
    env = {k: v for k, v in os.environ.items() if k not in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")}  # a user's shell
    return subprocess.Popen([sys.executable, "-m", "navq_ros.cli", "demo", "--episodes", str(episodes), "--no-rrd",
                             "--params", str(params), "--show-node-output"],
                            cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _finish(proc: subprocess.Popen) -> tuple[dict, str]:
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err[-3000:] + out[-3000:]
    return json.loads(out.strip().splitlines()[-1]), out + err


@pytest.mark.slow
def test_two_demos_at_once_each_print_the_lone_runs_metrics_and_reject_nothing(tmp_path: Path, ros_env) -> None:
    params, episodes = _demo_params(tmp_path), 3
    alone, _ = _finish(_demo(tmp_path / "alone", params, episodes))
    a, b = _demo(tmp_path / "a", params, episodes), _demo(tmp_path / "b", params, episodes)
    (together_a, log_a), (together_b, log_b) = _finish(a), _finish(b)
    assert len({alone["ros_domain_id"], together_a["ros_domain_id"], together_b["ros_domain_id"]} - {int(ros_env["ROS_DOMAIN_ID"])}) >= 2
    assert together_a["ros_domain_id"] != together_b["ros_domain_id"]
    for name, run in (("alone", alone), ("together a", together_a), ("together b", together_b)):  # shown with -s
        print(f"{name}: domain {run['ros_domain_id']}, {run['navq']}, outcomes {run['outcomes']}, rejected {run['rejected_messages']}")
    for run, log in ((together_a, log_a), (together_b, log_b)):
        assert run["discovery"] == "localhost"
        assert run["navq"] == alone["navq"] and run["outcomes"] == alone["outcomes"]
        assert run["history_only_steps"] == 0
        assert run["rejected_messages"] and set(run["rejected_messages"].values()) == {0}, run["rejected_messages"]
        node_lines = [ln for ln in log.splitlines() if ln.startswith("[")]  # what the nodes logged (--show-node-output)
        assert node_lines and not [ln for ln in node_lines if "rejected" in ln or "refused" in ln], node_lines[:5]
        assert f"ROS domain {run['ros_domain_id']}, discovery on this machine only" in log


# ----------------------------------------------------------------------------- two namespaces, one domain
@pytest.mark.slow
def test_two_systems_in_two_namespaces_of_one_domain_each_walk_like_the_evaluator(checkpoints, overlay_dir, ros_env) -> None:
    overrides = {"sim_node": sim_overrides(min_listeners=3), "agent_node": {"q_deadline_ms": 30_000.0}}
    nodes = ["sim_node", "qmodel_node", "agent_node"]
    bringups = {ns: Bringup(launch_specs(None, str(checkpoints.navq), nodes, overlay_dir / f"ns_{ns}", overrides, namespace=ns),
                            sink=LineLog(), env=ros_env) for ns in ("alpha", "beta")}
    failures: list[BaseException] = []
    try:
        for b in bringups.values():
            b.start()
        with ros_session() as own:
            drivers = {ns: own(EpisodeDriver(f"driver_{ns}", namespace=f"/{ns}")) for ns in bringups}
            check = lambda: _alive(*bringups.values())  # noqa: E731
            for ns, driver in drivers.items():
                driver.wait_ready(True, STARTUP_S, check)

            def drive(ns: str) -> None:
                try:
                    for k, (run, _) in enumerate(checkpoints.reference):
                        _walks_like(drivers[ns].run_episode(index=k, timeout=EPISODE_S, check=check), run)
                except BaseException as e:  # noqa: BLE001 (reported below)
                    failures.append(e)

            threads = [threading.Thread(target=drive, args=(ns,)) for ns in drivers]
            for t in threads:
                t.start()
            for t in threads:
                t.join(timeout=600)
            assert not failures, failures
            for ns, driver in drivers.items():
                assert set(driver.rejected_counts()) == {f"/{ns}/{n}" for n in nodes}  # each hears its own nodes only
                assert set(driver.rejected.values()) == {0}, driver.rejected
            # a user's command into one of them
            run, _ = checkpoints.reference[0]
            proc = subprocess.run([sys.executable, "-m", "navq_ros.cli", "start-episode", "--namespace", "beta", "--index", "0"],
                                  env={**os.environ, **ros_env}, capture_output=True, text=True, timeout=120)
            assert proc.returncode == 0, proc.stderr[-2000:]
            assert json.loads(proc.stdout.strip().splitlines()[-1])["trajectory"] == list(run.trajectory)
    finally:
        codes = {ns: b.stop() for ns, b in bringups.items()}
    assert all(c == 0 for cs in codes.values() for c in cs.values()), codes


# ----------------------------------------------------------------------------- foreign sources
@pytest.fixture(scope="module")
def robot(checkpoints, overlay_dir, ros_env):
    """sim_node + qmodel_node + agent_node (publish_goal_pose on, as on a robot), a driver that
    also watches goal_pose and /diagnostics."""
    log = LineLog()
    overrides = {"sim_node": sim_overrides(min_listeners=3), "agent_node": {"q_deadline_ms": 30_000.0, "publish_goal_pose": True}}
    bringup = Bringup(launch_specs(None, str(checkpoints.navq), ["sim_node", "qmodel_node", "agent_node"], overlay_dir / "robot",
                                   overrides), sink=log, env=ros_env).start()
    try:
        with ros_session() as own:
            driver = own(EpisodeDriver("isolation_driver"))
            goals: list[PoseStamped] = []
            driver.create_subscription(PoseStamped, topics.GOAL_POSE, goals.append, qos.VIEW)
            diagnostics: dict[str, dict[str, str]] = {}

            def on_diag(msg: DiagnosticArray) -> None:
                for s in msg.status:
                    diagnostics[s.name.split(": ")[0]] = {kv.key: kv.value for kv in s.values}
            driver.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, on_diag, qos.VIEW)
            driver.wait_ready(True, STARTUP_S, lambda: _alive(bringup))
            yield type("Robot", (), {"bringup": bringup, "driver": driver, "log": log, "goals": goals, "diagnostics": diagnostics,
                                     "check": staticmethod(lambda: _alive(bringup))})
    finally:
        codes = bringup.stop()
    assert codes == {name: 0 for name in codes}, codes


def _observation(episode_id: str, step: int = 0, num_views: int = 36) -> Observation:
    return Observation(header=Header(frame_id="map"), episode_id=episode_id, step=step, node_id="v0", num_views=num_views, dim=384)


@pytest.mark.slow
def test_a_foreign_source_is_refused_once_and_the_robots_own_episode_runs_unchanged(robot, checkpoints) -> None:
    from rclpy.node import Node

    driver, reference = robot.driver, checkpoints.reference

    foreign = Node("foreign_sim", context=driver.context)
    try:
        instr_pub = foreign.create_publisher(Instruction, topics.INSTRUCTION, qos.LATCHED)
        obs_pub = foreign.create_publisher(Observation, topics.OBSERVATION, qos.STEP)
        dec_pub = foreign.create_publisher(Decision, topics.DECISION, qos.STEP)
        mark = len(robot.log.of("agent_node"))
        assert driver.spin_until(lambda: instr_pub.get_subscription_count() >= 2, 10)
        for k in range(3):  # three episodes of a foreign "sim_node", each with observations
            instr_pub.publish(Instruction(header=Header(frame_id="map"), episode_id=f"foreign#{k}", instr_id="x", scan="x",
                                          text="go to the kitchen and pick up the cup", feature_space="text:hash-384",
                                          max_steps=15, source=foreign.get_fully_qualified_name()))
            driver.spin_for(0.2)
            for step in range(3):
                obs_pub.publish(_observation(f"foreign#{k}", step))
        driver.spin_for(1.0)
        goals_before = len(robot.goals)
        assert goals_before == 0, "a goal pose for a foreign episode"
        refusals = [ln for ln in robot.log.of("agent_node")[mark:] if "refused episode" in ln]
        assert len(refusals) == 1 and "/foreign_sim" in refusals[0] and "episode_sources ['sim_node']" in refusals[0], refusals

        # The own episode, with a foreign agent's decisions for it thrown in: unchanged.
        run, _ = reference[0]
        start = driver.start_episode(index=0, timeout=EPISODE_S, check=robot.check)
        for step in range(5):
            dec_pub.publish(Decision(episode_id=start.episode_id, step=step, stop=True, source=foreign.get_fully_qualified_name()))
        trace = driver.trace(start.episode_id)
        assert driver.spin_until(lambda: trace.result is not None, EPISODE_S, robot.check)
        driver.spin_until(lambda: sum(s.decision is not None for s in trace.steps) >= trace.result.step, 2.0)
        _walks_like(trace, run)
        moves = sum(1 for s in trace.steps if s.decision is not None and not s.decision.stop)
        driver.spin_for(1.5)  # a diagnostics period
        assert len(robot.goals) == moves, "goal poses are the own episode's moves only"
        assert int(robot.diagnostics["/sim_node"]["rejected_decision"]) == 5
        assert int(robot.diagnostics["/agent_node"]["rejected_instruction"]) >= 3
    finally:
        foreign.destroy_node()


# ----------------------------------------------------------------------------- flood
def test_a_real_message_before_a_flood_survives_a_busy_reader(ros_env) -> None:
    """qos.STEP_IN keeps what a reliable writer sent: one real decision, then 20,000 foreign ones
    while the reader takes nothing (a node busy with a model step). A keep-last reader of depth
    1000 (the inbox before) drops the real one, the oldest, every time."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    context = Context()
    rclpy.init(context=context)
    got: list[str] = []
    burst = None
    try:
        node = Node("busy_reader", context=context)
        topic = "busy_reader_test/decision"  # its own: the other tests' nodes of this domain read and write decision
        sub = node.create_subscription(Decision, topic, lambda m: got.append(m.source), qos.STEP_IN)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        burst = subprocess.Popen([sys.executable, "-m", "navq_ros.flood", "burst", str(2 * FLOOD), topic], env={**os.environ, **ros_env},
                                 stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        assert burst.stdout.readline().strip() == "matched"
        end = time.monotonic() + 30
        while sub.get_publisher_count() < 1 and time.monotonic() < end:  # this reader has matched the writer too
            time.sleep(0.05)
        assert sub.get_publisher_count() >= 1, "the burst's writer never matched this reader"
        burst.stdin.write("go\n")
        burst.stdin.flush()
        assert burst.stdout.readline().strip() == "sent"  # the reader took nothing meanwhile
        end = time.monotonic() + 30
        while REAL not in got and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        assert got and got[0] == REAL, f"the real decision was lost: {len(got)} taken, first {got[:1]}"
        executor.shutdown()
        node.destroy_node()
    finally:
        if burst is not None:
            burst.kill()
            burst.communicate()
        rclpy.try_shutdown(context=context)


@pytest.mark.slow
def test_a_flood_of_foreign_and_malformed_messages_leaves_the_episode_served(robot, checkpoints, ros_env) -> None:
    driver, reference = robot.driver, checkpoints.reference
    k = max(range(len(reference)), key=lambda i: len(reference[i][0].trajectory))  # the longest episode: many decisions
    run, _ = reference[k]
    lone = driver.run_episode(index=k, timeout=EPISODE_S, check=robot.check)
    _walks_like(lone, run)
    driver.spin_for(1.5)
    before = {n: dict(robot.diagnostics[f"/{n}"]) for n in ("agent_node", "sim_node")}
    pids = {n: robot.bringup.children[n].proc.pid for n in ("agent_node", "sim_node")}
    rss0 = {n: rss_bytes(pid) for n, pid in pids.items()}
    # The flood comes from a process of its own: in this one it would slow the driver, not the nodes.
    flooder = Flooder(FLOOD, observation_readers=3, decision_readers=2)  # agent, Q-model, driver; sim_node, driver
    try:
        flooder.ready()
        driver.forget(lone.episode_id)  # the flood's stale messages are of the lone run
        start = driver.start_episode(index=k, timeout=EPISODE_S, check=robot.check)
        flooder.start(start.episode_id, lone.episode_id)
        trace = driver.trace(start.episode_id)
        assert driver.spin_until(lambda: trace.result is not None, EPISODE_S, robot.check)
        driver.spin_until(lambda: sum(s.decision is not None for s in trace.steps) >= trace.result.step, 2.0)
        rates = flooder.rates()
    finally:
        flooder.close()
    # The nodes' own record: sim_node applied a decision per step (round trips), agent_node decided none history-only.
    _walks_like(trace, run, decisions=False)
    assert len(trace.result.round_trip_ms) == trace.result.step
    driver.spin_for(6.0)  # the throttle period passes; the last counts land in /diagnostics
    rss1 = {n: rss_bytes(pid) for n, pid in pids.items()}
    # sim_node's own clock: observation published -> its decision received, per step
    lone_ms, flood_ms = _median(list(lone.result.round_trip_ms)), _median(list(trace.result.round_trip_ms))
    print(f"flood: {FLOOD} observations at {rates['observation_per_s']:.0f}/s, {FLOOD} decisions at {rates['decision_per_s']:.0f}/s; "
          f"median round trip alone {lone_ms:.1f} ms, under the flood {flood_ms:.1f} ms; RSS {rss0} -> {rss1}")
    # The 2x latency target is a speed target: `navq bench flood` measures it (pairs of episodes, alone and
    # flooded); here it is reported, not asserted (on 2 cores the flooder takes one, and CI runs a second worker).
    print(f"flood latency ratio {flood_ms / lone_ms:.2f} (target <= {FLOOD_RATIO_TARGET:g})")
    for n in pids:
        assert rss1[n] <= (1 + RSS_GROWTH_MAX) * rss0[n], (n, rss0[n], rss1[n])
    after = {n: robot.diagnostics[f"/{n}"] for n in ("agent_node", "sim_node")}
    assert after["agent_node"]["history_only_decisions"] == before["agent_node"]["history_only_decisions"]
    rejected = lambda n, key: int(after[n].get(key, 0)) - int(before[n].get(key, 0))  # noqa: E731
    print("rejected:", {n: {key: rejected(n, key) for key in after[n] if key.startswith("rejected")} for n in after})
    assert FLOOD // 2 <= rejected("agent_node", "rejected_observation") <= FLOOD, after["agent_node"]
    assert FLOOD // 2 <= rejected("sim_node", "rejected_decision") <= FLOOD, after["sim_node"]
    for n in ("agent_node", "sim_node"):
        lines = [ln for ln in robot.log.of(n) if "rejected" in ln]
        assert len(lines) <= 12, (n, len(lines), lines[:4])  # throttled: a few lines per kind and period, not 10,000
    _alive(robot.bringup)


@pytest.mark.slow
def test_rejections_are_counted_exactly_in_diagnostics_and_logged_throttled(robot) -> None:
    from rclpy.node import Node

    driver = robot.driver
    driver.spin_for(1.5)
    before = int(robot.diagnostics["/sim_node"].get("rejected_decision", 0))
    mark = len(robot.log.of("sim_node"))
    stranger = Node("stranger", context=driver.context)
    try:
        pub = stranger.create_publisher(Decision, topics.DECISION, qos.STEP)
        assert driver.spin_until(lambda: pub.get_subscription_count() >= 2, 10)
        n = 300
        for i in range(n):  # paced, so that none is lost on the way: the count must be exact
            pub.publish(Decision(episode_id="x", step=i, source=stranger.get_fully_qualified_name()))
            driver.spin_for(0.002)
        driver.spin_for(6.5)  # past the throttle period and one diagnostics period
    finally:
        stranger.destroy_node()
    assert int(robot.diagnostics["/sim_node"]["rejected_decision"]) - before == n
    lines = [ln for ln in robot.log.of("sim_node")[mark:] if "rejected" in ln]
    assert len(lines) == 2, lines  # the first in full, then one line for the rest of the period
    assert "from /stranger, not from decision_source 'agent_node'" in lines[0]
    assert f"rejected {n - 1} more decision in the last 5 s" in lines[1]
