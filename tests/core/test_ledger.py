"""EpisodeLedger: ids, start refusals, decision checks and timing, outcomes, the result (no ROS)."""

from __future__ import annotations

import math

import pytest

from navq_core.episode import ROBOT_NOT_SCORED, AgentDecision, EpisodeLedger, Outcome
from navq_core.eval.metrics import score_episode
from navq_core.sim import NavEnv
from navq_core.synth import generate_house, make_episodes
from navq_core.types import Action
from navq_core.walk import KnownMapWalk


@pytest.fixture(scope="module")
def house():
    return generate_house(7)


def _started(house, max_steps: int = 15, session: str = "s1"):
    ep = make_episodes(house, 1)[0]
    env = NavEnv(house.scene, ep, max_steps)
    env.reset()
    ledger = EpisodeLedger(session)
    run = ledger.begin(ep.instr_id, env, now=10.0, ground_truth=ep)
    ledger.sent(10.0)
    return ledger, run, env, ep


def test_outcome_values_are_the_wire_strings() -> None:
    assert [o.value for o in Outcome] == ["stopped", "budget", "rejected", "timeout", "aborted"]
    assert Outcome.STOPPED == "stopped" and f"{Outcome.BUDGET}" == "budget" and Outcome("timeout") is Outcome.TIMEOUT
    assert [o for o in Outcome if o.normal] == [Outcome.STOPPED, Outcome.BUDGET]


def test_ids_are_unique_and_a_running_episode_refuses_starts(house) -> None:
    ledger, run, env, ep = _started(house)
    assert run.episode_id == f"{ep.instr_id}#1.s1" and ledger.runs == 1
    assert "is running (step 0)" in ledger.refusal(5, 1, "observation")
    ledger.end(Outcome.ABORTED, 11.0, "bye")
    assert ledger.refusal(5, 1, "observation") == ""
    assert ledger.refusal(0, 2, "/observation") == "0 of 2 subscribers of '/observation' are up (is agent_node?)"
    assert ledger.begin(ep.instr_id, env, 12.0).episode_id == f"{ep.instr_id}#2.s1"
    assert EpisodeLedger().session != EpisodeLedger().session  # random per process


def test_stale_and_wrong_step_decisions_are_rejected_without_ending(house) -> None:
    ledger, run, env, _ = _started(house)
    v = ledger.check(AgentDecision("other#1", 0, Action(None)), 10.5)
    assert not v.accepted and not v.ends and "stale episode id 'other#1' (the running one is" in v.reason
    v = ledger.check(AgentDecision(run.episode_id, 5, Action(None)), 10.5)
    assert not v.accepted and not v.ends and "decision for step 5, the current step is 0" in v.reason
    assert ledger.rejected == 2 and ledger.running is run and v.round_trip_ms is None
    idle = EpisodeLedger()
    assert "(none is running)" in idle.check(AgentDecision("x", 0, Action(None)), 0.0).reason


def test_malformed_and_unknown_waypoints_end_the_episode(house) -> None:
    ledger, run, env, _ = _started(house)
    v = ledger.check(AgentDecision(run.episode_id, 0, Action(None), malformed="neither stop nor a waypoint"), 10.25)
    assert not v.accepted and v.ends and v.end_reason == "neither stop nor a waypoint" and v.round_trip_ms == pytest.approx(250.0)
    v = ledger.check(AgentDecision(run.episode_id, 0, Action("nowhere")), 10.5)
    assert v.ends and v.end_reason == f"unknown waypoint 'nowhere': not on the agent's map of {run.scan}"
    assert v.reason.startswith(f"episode {run.episode_id} step 0: unknown waypoint")
    end = ledger.end(Outcome.REJECTED, 11.0, v.end_reason)
    assert end.outcome is Outcome.REJECTED and not end.success and end.spl == 0.0 and not end.stopped
    assert ledger.outcomes == {Outcome.REJECTED: 1} and ledger.outcome_values() == {"outcome_rejected": "1"}


def test_accepted_decisions_are_timed_and_scored_like_the_scorer(house) -> None:
    ledger, run, env, ep = _started(house)
    target = env.candidates()[0].node_id
    v = ledger.check(AgentDecision(run.episode_id, 0, Action(target)), 10.1)
    assert v.accepted and run.round_trips == [pytest.approx(100.0)]
    assert not ledger.check(AgentDecision(run.episode_id, 0, Action(target)), 10.2).accepted  # its observation is not out
    env.step(Action(target))
    ledger.sent(11.0)
    assert ledger.overdue(11.5, 1.0) == "" and ledger.overdue(12.0, 0.0) == ""
    assert ledger.overdue(12.0, 1.0) == "no decision for step 1 within 1 s"
    assert ledger.check(AgentDecision(run.episode_id, 1, Action(None, "obj")), 11.3).accepted
    env.step(Action(None, "obj"))
    end = ledger.end(Outcome.STOPPED, 12.5)
    scored = score_episode(ep, house.graph, env.trajectory, "obj")
    assert end.stopped and end.step == 2 and end.trajectory == tuple(env.trajectory) and end.pred_obj_id == "obj"
    assert (end.success, end.oracle_success, end.rgs, end.spl, end.tl) == (scored.success, scored.oracle_success, scored.rgs,
                                                                            scored.spl, scored.tl)
    assert end.round_trip_ms == (pytest.approx(100.0), pytest.approx(300.0)) and end.elapsed_s == pytest.approx(2.5)
    assert ledger.overdue(20.0, 1.0) == ""  # nothing runs


def test_abnormal_endings_fail_and_ground_nothing(house) -> None:
    ep = make_episodes(house, 1)[0]
    env = NavEnv(house.scene, ep, 15)
    env.reset()
    for node in ep.path[1:]:  # the expert's path, then a stop naming the target: a success if it ended normally
        env.step(Action(node))
    env.step(Action(None, ep.target_obj_id))
    ledger = EpisodeLedger()
    ledger.begin(ep.instr_id, env, 0.0, ground_truth=ep)
    end = ledger.end(Outcome.ABORTED, 1.0, "shutting down")
    assert end.oracle_success and not end.success and end.spl == 0.0 and end.pred_obj_id == "" and end.reason == "shutting down"


def test_a_robot_map_measures_the_path_length_only(house) -> None:
    g = house.graph
    walk = KnownMapWalk(g, g.ids[0], 15)
    ledger = EpisodeLedger()
    run = ledger.begin("robot", walk, 0.0)
    nb = g.neighbors(g.ids[0])[0]
    walk.decide(Action(nb))
    walk.arrive(nb)
    end = ledger.end(Outcome.BUDGET, 1.0)
    assert run.scan == g.name and end.scan == g.name and end.reason == ROBOT_NOT_SCORED
    assert end.tl == pytest.approx(g.edge_length(g.ids[0], nb)) and math.isnan(end.spl) and math.isnan(end.ne)


def test_screen_turns_away_what_check_would_by_episode_and_step_alone(house) -> None:
    """The decision subscription's screen (navq_ros.episode_pub) decides on a decision's head before it
    is read: it refuses exactly check's stale-episode and wrong-step cases, counted, and passes the rest."""
    ledger, run, env, _ = _started(house)
    for episode_id, step in (("other#1", 0), (run.episode_id, 5)):
        screened = ledger.screen(episode_id, step)
        checked = ledger.check(AgentDecision(episode_id, step, Action(None)), 10.5)
        assert screened is not None and not screened.accepted and screened.reason == checked.reason
    assert ledger.rejected == 4 and ledger.screen(run.episode_id, 0) is None and ledger.rejected == 4
    assert ledger.check(AgentDecision(run.episode_id, 0, Action(env.candidates()[0].node_id)), 10.5).accepted
    assert "(no observation of it is out)" in ledger.screen(run.episode_id, 0).reason
