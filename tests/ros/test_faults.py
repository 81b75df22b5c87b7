"""Faults over real DDS: a node dies in the middle of an episode, the others carry on.

One bring-up for the module (sim_node, qmodel_node, agent_node; tests run in file order):

- agent_node killed mid-episode (SIGKILL): sim_node ends that episode as a timeout after
  ``decision_timeout_s``, and a restarted agent_node serves the next episodes exactly like
  the in-process evaluator;
- sim_node killed mid-episode: agent_node and qmodel_node keep running and serve a
  restarted sim_node, whose episodes have new ids and walk exactly like the in-process
  evaluator (nothing of the dead episode mixed in);
- last, sim_node gives way to the robot path (fake_robot_node + map_bridge_node): the robot
  dies mid-leg, its pose goes silent, the leg times out after ``arrival_timeout_s`` and the
  episode ends; a restarted robot serves the next one.

"Mid-episode" is made certain by freezing agent_node (SIGSTOP) right after the start: an
episode of the test checkpoint takes well under a second. Every node exits 0 on SIGINT
when the bring-ups stop. The module talks over UDP loopback only (conftest.fault_env: a
SIGKILLed node breaks Fast DDS shared memory for its successor).
"""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Iterator
from types import SimpleNamespace

import pytest

pytest.importorskip("navq_msgs", reason="navq_msgs is not built into this environment (run `make setup`)")

from rcl_interfaces.srv import SetParameters  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from conftest import EPISODES_PER_HOUSE, HOUSES, SPLIT, STARTUP_S, LineLog, sim_overrides  # noqa: E402
from navq_core.process import Bringup  # noqa: E402
from navq_ros import topics  # noqa: E402
from navq_ros.driver import EpisodeTrace, ros_session  # noqa: E402
from navq_ros.launcher import launch_specs  # noqa: E402
from navq_ros.robot_demo import RobotDriver  # noqa: E402

EPISODE_S = 60.0
DECISION_TIMEOUT_S = 2.0  # sim_node's, while the agent is dead
ARRIVAL_TIMEOUT_S = 4.0  # map_bridge_node's: a leg at ROBOT_SPEED takes about 1 s
ROBOT_SPEED = 2.0  # m/s: slow enough that the robot is surely mid-leg when it dies
PANORAMA_TIMEOUT_S = 2.0  # a dead robot's panoramas never come: each step waits this long
FREEZE_TRIES = 3


def _shared_memory_maps(pid: int) -> list[str]:
    with open(f"/proc/{pid}/maps") as f:
        return [ln.split()[-1] for ln in f if "/dev/shm/fastrtps" in ln]


@pytest.fixture(scope="module")
def system(fault_env, checkpoints, overlay_dir) -> Iterator[SimpleNamespace]:
    log = LineLog()
    overrides = {"sim_node": sim_overrides(min_listeners=3),  # agent, Q-model and the driver
                 "agent_node": {"q_deadline_ms": 10_000.0,  # never history-only by accident
                                "episode_sources": ["sim_node", "map_bridge_node"]}}  # the robot test below swaps sim_node for a bridge
    specs = launch_specs(None, str(checkpoints.navq), ["sim_node", "qmodel_node", "agent_node"], overlay_dir / "faults", overrides)
    bringup = Bringup(specs, sink=log, env=fault_env).start()
    # Fast DDS keeps the segments an earlier module's participants mapped in this process
    shm_before = set(_shared_memory_maps(os.getpid()))
    try:
        with ros_session() as own:
            driver = own(RobotDriver("test_faults_driver"))
            driver.wait_ready(True, STARTUP_S, check=lambda: _alive(bringup))
            yield SimpleNamespace(bringup=bringup, driver=driver, log=log, shm_before=shm_before)
    finally:
        codes = bringup.stop()
    assert codes == {name: 0 for name in codes}, f"not every node exited 0 on SIGINT: {codes}"


@pytest.fixture(scope="module")
def reference(checkpoints):
    return checkpoints.reference


def _alive(*bringups: Bringup) -> None:
    for b in bringups:
        dead = b.failed()
        assert dead is None, f"{dead[0]} exited ({dead[1]}): {b.output(dead[0])[-5:]}"


def _set(driver, node: str, name: str, value) -> None:
    client = driver.create_client(SetParameters, f"/{node}/set_parameters")
    try:
        assert driver.spin_until(client.service_is_ready, 10), f"/{node}/set_parameters not available"
        future = client.call_async(SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()]))
        assert driver.spin_until(future.done, 10), f"/{node}/set_parameters did not answer"
        assert future.result().results[0].successful, future.result().results[0].reason
    finally:
        driver.destroy_client(client)


# What a restarted node must be linked on before it serves: (topic, as publisher). A killed
# process's endpoints linger in the graph until its DDS lease runs out (seconds over UDP), so
# "count >= 1" passes on the dead one's alone; each link needs an endpoint the dead one lacked.
AGENT_LINKS = ((topics.OBSERVATION, False), (topics.Q_FEATURES, False), (topics.INSTRUCTION, False), (topics.DECISION, True))
SIM_LINKS = ((topics.OBSERVATION, True), (topics.INSTRUCTION, True), (topics.EPISODE_RESULT, True), (topics.DECISION, False))
LINK_SETTLE_S = 1.0  # the peers match the new endpoints as the driver sees them; a margin for their acks


def _endpoints(driver, node: str, links) -> dict[tuple[str, bool], set[tuple[int, ...]]]:
    def gids(topic: str, publishers: bool) -> set[tuple[int, ...]]:
        infos = driver.get_publishers_info_by_topic(topic) if publishers else driver.get_subscriptions_info_by_topic(topic)
        return {tuple(i.endpoint_gid) for i in infos if i.node_name == node}
    return {link: gids(*link) for link in links}


def _restart(system, name: str, ready_line: str, dead: dict) -> None:
    """Start ``name`` again and wait until it has a new endpoint on every link of ``dead``
    (the endpoints of the process it replaces)."""
    bringup, driver = system.bringup, system.driver
    mark = len(bringup.output(name))
    bringup.start_node(name)
    bringup.wait_for_line(name, ready_line, STARTUP_S, after=mark)

    def unlinked() -> list[tuple[str, bool]]:
        return [link for link, gids in _endpoints(driver, name, dead).items() if not gids - dead[link]]
    assert driver.spin_until(lambda: not unlinked(), 30), f"{name} restarted without new endpoints on {unlinked()}"
    driver.spin_for(LINK_SETTLE_S)
    driver.wait_ready(True, STARTUP_S, check=lambda: _alive(bringup))


def _longest(reference) -> int:
    """The episode that runs longest (to the budget if one does)."""
    return max(range(len(reference)), key=lambda k: (not reference[k][0].stopped, len(reference[k][0].trajectory)))


def _freeze_mid_episode(system, index: int) -> EpisodeTrace:
    """Start episode ``index`` and freeze agent_node (SIGSTOP) before it can end: it is mid-episode for sure."""
    driver, bringup = system.driver, system.bringup
    for _ in range(FREEZE_TRIES):
        start = driver.start_episode(index=index, timeout=EPISODE_S, check=lambda: _alive(bringup))
        bringup.signal_node("agent_node", signal.SIGSTOP)
        trace = driver.trace(start.episode_id)
        driver.spin_for(0.5)  # a result already on its way lands now
        if trace.result is None:
            return trace
        bringup.signal_node("agent_node", signal.SIGCONT)  # it ended before the freeze: again
    pytest.fail(f"episode {index} always ended before agent_node could be frozen")


def _walks_like_the_evaluator(system, reference, old_ids: set[str] = frozenset()) -> list[EpisodeTrace]:
    traces = []
    for k, (run, _) in enumerate(reference):
        trace = system.driver.run_episode(index=k, timeout=EPISODE_S, check=lambda: _alive(system.bringup))
        r = trace.result
        assert r.episode_id not in old_ids
        assert r.instr_id == run.instr_id and tuple(r.trajectory) == run.trajectory, f"episode {k}"
        assert r.outcome == ("stopped" if run.stopped else "budget")
        decisions = [s.decision for s in trace.steps]
        assert len(decisions) == r.step, f"episode {k}: {len(decisions)} decisions for {r.step} steps"
        bad = [(i, None if d is None else f"history-only after {d.q_wait_ms:.0f} ms") for i, d in enumerate(decisions)
               if d is None or d.history_only]
        assert not bad, f"episode {k}: decisions missing or without Q-features at steps {bad}"
        traces.append(trace)
    return traces


@pytest.mark.slow
def test_the_fault_system_talks_without_shared_memory(system) -> None:
    # conftest.fault_env: a node killed here must not leave its successor a broken SHM port
    mapped = {name: _shared_memory_maps(child.proc.pid) for name, child in system.bringup.children.items()}
    mapped["driver"] = sorted(set(_shared_memory_maps(os.getpid())) - system.shm_before)  # none of its own
    assert not any(mapped.values()), mapped


@pytest.mark.slow
def test_a_killed_agent_times_out_its_episode_and_a_restarted_one_serves_the_next(system, reference) -> None:
    driver, bringup = system.driver, system.bringup
    dead = _endpoints(driver, "agent_node", AGENT_LINKS)
    _set(driver, "sim_node", "decision_timeout_s", DECISION_TIMEOUT_S)
    try:
        trace = _freeze_mid_episode(system, _longest(reference))
        assert bringup.stop_node("agent_node", signal.SIGKILL) == -signal.SIGKILL  # a crash, mid-episode
        assert driver.spin_until(lambda: trace.result is not None, 10 * DECISION_TIMEOUT_S, check=lambda: _alive(bringup))
    finally:
        _set(driver, "sim_node", "decision_timeout_s", 60.0)
    r = trace.result
    assert r.outcome == "timeout" and f"within {DECISION_TIMEOUT_S:g} s" in r.reason, (r.outcome, r.reason)
    assert not r.success and r.spl == 0.0 and r.pred_object_id == ""
    # The node's log arrives through a pipe, after the result came over DDS: wait for it.
    assert driver.spin_until(lambda: any(f"episode {r.episode_id} timeout" in ln for ln in system.log.of("sim_node")), 10.0)

    _restart(system, "agent_node", r"\bactive\b", dead)
    _walks_like_the_evaluator(system, reference, {r.episode_id})
    _alive(bringup)


@pytest.mark.slow
def test_a_restarted_sim_is_served_by_the_running_agent_and_qmodel(system, reference) -> None:
    driver, bringup = system.driver, system.bringup
    before = _walks_like_the_evaluator(system, reference)[:1]  # ids and Q-model histories of the first sim_node
    trace = _freeze_mid_episode(system, _longest(reference))
    dead = _endpoints(driver, "sim_node", SIM_LINKS)
    assert bringup.stop_node("sim_node", signal.SIGKILL) == -signal.SIGKILL  # mid-episode
    bringup.signal_node("agent_node", signal.SIGCONT)  # it goes on with the dead episode: nobody listens any more
    driver.spin_for(2.0)
    _alive(bringup)  # agent_node and qmodel_node are still up
    assert trace.result is None

    old_ids = {before[0].episode_id, trace.episode_id}
    _restart(system, "sim_node", r"\bready\b", dead)
    after = _walks_like_the_evaluator(system, reference, old_ids)
    session = trace.episode_id.rpartition(".")[2]
    assert all(t.episode_id.rpartition(".")[2] != session for t in after)  # the new sim_node's own ids
    # The Q-model started each new episode afresh: the same history at every step as before the restart.
    assert [s.q_features.history_nodes for s in after[0].steps] == [s.q_features.history_nodes for s in before[0].steps]
    assert not any("cannot" in ln or "Traceback" in ln for ln in system.log.of("agent_node") + system.log.of("qmodel_node"))


@pytest.mark.slow
def test_a_silent_robot_pose_times_the_leg_out_and_the_episode_ends(system, reference, fault_env, checkpoints, overlay_dir) -> None:
    from navq_core.robot.house_map import save_house_map
    from navq_core.sim.scenes import synthetic_source
    from navq_core.synth import generate_house, split_seeds

    driver, agents = system.driver, system.bringup
    assert agents.stop_node("sim_node") == 0  # the robot path serves start_episode from here on (a clean SIGINT exit)
    k = next(k for k, (run, _) in enumerate(reference) if len(run.trajectory) > 1)  # its first decision is a move
    episode = synthetic_source(SPLIT, 0, HOUSES, EPISODES_PER_HOUSE).episodes[k]
    house = next(h for h in map(generate_house, split_seeds(SPLIT)[:HOUSES]) if h.name == episode.scan)
    map_path = save_house_map(house, overlay_dir / "faults-robot" / f"{house.name}.geojson")
    overrides = {
        "map_bridge_node": {"map": str(map_path), "mode": "labels", "min_listeners": 3, "match_z": True, "max_steps": 4,
                            "arrival_timeout_s": ARRIVAL_TIMEOUT_S, "panorama_timeout_s": PANORAMA_TIMEOUT_S},
        "fake_robot_node": {"map": str(map_path), "house_seed": house.seed, "speed_mps": ROBOT_SPEED},
    }
    specs = launch_specs(None, str(checkpoints.navq), ["fake_robot_node", "map_bridge_node"], overlay_dir / "faults-robot", overrides)
    with Bringup(specs, sink=system.log, env=fault_env) as robot:
        check = lambda: _alive(agents, robot)  # noqa: E731
        driver.wait_ready(True, STARTUP_S, check)
        driver.place(house.graph.position(episode.start), episode.heading)
        goals = driver.goals
        start = driver.start_episode(instr_id=episode.instr_id, text=episode.instruction, timeout=EPISODE_S, check=check)
        trace = driver.trace(start.episode_id)
        assert driver.spin_until(lambda: driver.goals > goals, EPISODE_S, check), "the first move never went out"
        assert robot.stop_node("fake_robot_node", signal.SIGKILL) == -signal.SIGKILL  # mid-leg: its pose goes silent
        t0 = time.monotonic()
        assert trace.result is None
        mark = len(robot.output("map_bridge_node"))
        # Every leg from here times out; the budget (4) bounds the episode: it must end, not hang.
        assert driver.spin_until(lambda: trace.result is not None, 4 * (2 * ARRIVAL_TIMEOUT_S + PANORAMA_TIMEOUT_S) + 20, check)
        r = trace.result
        assert r.outcome in ("stopped", "budget") and r.trajectory[0] == episode.start, (r.outcome, r.reason)
        assert time.monotonic() - t0 >= ARRIVAL_TIMEOUT_S
        def bridge_said(*parts: str) -> bool:  # its log comes through a pipe: wait for the line
            return driver.spin_until(lambda: any(all(p in ln for p in parts) for ln in robot.output("map_bridge_node")[mark:]), 10.0)

        assert bridge_said("blocked (not within 0.3 m of", f"after {ARRIVAL_TIMEOUT_S:g} s"), robot.output("map_bridge_node")[-10:]
        assert bridge_said("no pose message since the leg began"), robot.output("map_bridge_node")[-10:]  # and it says why

        # The robot is back: the next episode drives normally.
        again = len(robot.output("fake_robot_node"))
        robot.start_node("fake_robot_node")
        robot.wait_for_line("fake_robot_node", f"in {house.name}", STARTUP_S, after=again)
        driver.place(house.graph.position(episode.start), episode.heading)
        mark = len(robot.output("map_bridge_node"))
        trace = driver.run_episode(instr_id=episode.instr_id, text=episode.instruction, timeout=EPISODE_S, check=check)
        assert trace.result.outcome in ("stopped", "budget")
        assert list(trace.result.trajectory[:2]) == list(reference[k][0].trajectory[:2])  # the first move, as in simulation
        assert not any("blocked" in ln for ln in robot.output("map_bridge_node")[mark:])
