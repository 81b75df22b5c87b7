"""BridgeEpisode: map_bridge_node's phases as events -> commands, without ROS or a clock."""

from __future__ import annotations

import numpy as np
import pytest

from navq_core.episode import Outcome
from navq_core.robot.arrival import ArrivalMonitor, Leg
from navq_core.robot.bridge import BridgeEpisode, Encode, End, Phase, SendGoal, Sense, ShowPath, Warn
from navq_core.synth import generate_house
from navq_core.types import Action
from navq_core.walk import KnownMapWalk

TIMEOUT_S = 5.0
FAR = np.array([1e3, 1e3, 0.0])


@pytest.fixture(scope="module")
def graph():
    return generate_house(7).graph


def _deciding(graph, max_steps: int = 15, position=None):
    start = graph.ids[0]
    bridge = BridgeEpisode(KnownMapWalk(graph, start, max_steps), ArrivalMonitor(0.3, TIMEOUT_S),
                           graph.position(start) if position is None else position)
    assert bridge.start(0.0) == [Sense(start)]
    assert bridge.panorama_complete(0.5) == [Encode(start, 0, False)]
    assert bridge.encoded(0, 1.0) and bridge.phase is Phase.DECIDING
    return bridge, start


def _drive_to(bridge, graph, node, now):
    return bridge.pose(graph.position(node), now)


def test_a_panorama_is_encoded_when_complete_or_timed_out(graph) -> None:
    start = graph.ids[0]
    bridge = BridgeEpisode(KnownMapWalk(graph, start, 15), ArrivalMonitor(0.3, TIMEOUT_S))
    assert bridge.start(10.0) == [Sense(start)] and bridge.phase is Phase.SENSING
    assert bridge.tick(12.0, panorama_timeout_s=5.0) == []
    assert bridge.tick(15.0, panorama_timeout_s=5.0) == [Encode(start, 0, True)]
    assert bridge.panorama_complete(15.1) == []  # already encoding
    assert not bridge.encoded(3, 16.0)  # another step's panorama: stale
    assert bridge.encoded(0, 16.0) and not bridge.encoded(0, 16.1)


def test_a_move_is_driven_leg_by_leg_then_sensed(graph) -> None:
    bridge, start = _deciding(graph)
    nb = graph.neighbors(start)[0]
    (goal,) = bridge.decide(Action(nb), Action(), 2.0)
    assert isinstance(goal, SendGoal) and (goal.leg.source, goal.leg.target, goal.leg.started) == (start, nb, 2.0)
    assert bridge.phase is Phase.DRIVING and bridge.walk.steps == 1
    assert bridge.pose(FAR, 3.0) == [] and bridge.tick(4.0, 5.0) == []  # still moving
    assert _drive_to(bridge, graph, nb, 5.0) == [ShowPath(), Sense(nb)]
    assert bridge.walk.trajectory == [start, nb] and bridge.phase is Phase.SENSING


def test_a_far_move_sends_every_waypoint(graph) -> None:
    bridge, start = _deciding(graph)
    nb = graph.neighbors(start)[0]
    bridge.decide(Action(nb), Action(), 2.0)
    _drive_to(bridge, graph, nb, 3.0)
    bridge.panorama_complete(3.5)
    bridge.encoded(1, 4.0)
    far = next(n for n in graph.neighbors(start) if n != nb) if len(graph.neighbors(start)) > 1 else start
    path = bridge.walk.plan(far)
    out = bridge.decide(Action(far), Action(), 5.0)
    for k, node in enumerate(path):
        assert [c.leg.target for c in out if isinstance(c, SendGoal)] == [node]
        out = _drive_to(bridge, graph, node, 6.0 + k)
    assert out == [ShowPath(), Sense(far)] and bridge.walk.trajectory == [start, nb, *path]


def test_a_stop_ends_at_once_and_grounds_the_object(graph) -> None:
    bridge, _ = _deciding(graph)
    assert bridge.decide(Action(None, "obj_3"), Action(), 2.0) == [End(Outcome.STOPPED)]
    assert bridge.walk.pred_obj_id == "obj_3" and bridge.phase is Phase.ENDED
    assert bridge.tick(100.0, 5.0) == [] and bridge.fail(Outcome.ABORTED, "late") == []  # nothing after the end


def test_a_timed_out_leg_blocks_its_edge_and_returns(graph) -> None:
    bridge, start = _deciding(graph)
    nb = graph.neighbors(start)[0]
    bridge.decide(Action(nb), Action(), 2.0)
    bridge.pose(FAR, 3.0)  # it went astray
    warn, back = bridge.tick(2.0 + TIMEOUT_S, 5.0)  # and never got there
    assert isinstance(warn, Warn) and f"edge {start} -> {nb} blocked" in warn.text and "the agent replans" in warn.text
    assert "no pose message" not in warn.text  # the pose came, the robot was elsewhere
    assert isinstance(back, SendGoal) and back.leg.source == back.leg.target == start and bridge.phase is Phase.RETURNING
    assert bridge.walk.is_blocked(start, nb) and nb not in [c.node_id for c in bridge.walk.candidates()]
    assert _drive_to(bridge, graph, start, 8.0) == [ShowPath(), Sense(start)]


def test_a_silent_pose_times_out_the_return_too(graph) -> None:
    start = graph.ids[0]
    bridge = BridgeEpisode(KnownMapWalk(graph, start, 15), ArrivalMonitor(0.3, TIMEOUT_S))  # no pose ever
    bridge.start(0.0)
    bridge.panorama_complete(0.0)
    bridge.encoded(0, 0.0)
    nb = graph.neighbors(start)[0]
    bridge.decide(Action(nb), Action(), 1.0)
    warn, back = bridge.tick(1.0 + TIMEOUT_S, 5.0)
    assert isinstance(warn, Warn) and isinstance(back, SendGoal)
    assert f"after {TIMEOUT_S:g} s; no pose message since the leg began" in warn.text  # says why it may not be the edge
    warn, path, sense = bridge.tick(1.0 + 2 * TIMEOUT_S, 5.0)
    assert f"could not return to {start}" in warn.text and "no pose message" in warn.text and (path, sense) == (ShowPath(), Sense(start))
    assert len(bridge.walk.blocked) == 1  # the failed return blocks nothing


def test_the_budget_drives_the_last_move_then_the_fallback(graph) -> None:
    bridge, start = _deciding(graph, max_steps=1)
    nb = graph.neighbors(start)[0]
    bridge.decide(Action(nb), Action(start, "obj_9"), 2.0)
    path, goal = _drive_to(bridge, graph, nb, 3.0)
    assert path == ShowPath() and (goal.leg.source, goal.leg.target) == (nb, start) and bridge.phase is Phase.FINISHING
    assert _drive_to(bridge, graph, start, 4.0) == [ShowPath(), End(Outcome.BUDGET)]
    assert bridge.walk.trajectory == [start, nb, start] and bridge.walk.pred_obj_id == "obj_9"


def test_an_unknown_fallback_stays(graph) -> None:
    bridge, start = _deciding(graph, max_steps=1)
    nb = graph.neighbors(start)[0]
    bridge.decide(Action(nb), Action("nowhere", "obj_9"), 2.0)
    path, warn, end = _drive_to(bridge, graph, nb, 3.0)
    assert "fallback 'nowhere' is not on the agent's map; staying" == warn.text and end == End(Outcome.BUDGET)
    assert bridge.walk.pred_obj_id == "obj_9"


def test_a_failed_fallback_leg_ends_the_episode(graph) -> None:
    bridge, start = _deciding(graph, max_steps=1)
    nb = graph.neighbors(start)[0]
    bridge.decide(Action(nb), Action(start, "obj_9"), 2.0)
    _drive_to(bridge, graph, nb, 3.0)
    warn, end = bridge.tick(3.0 + TIMEOUT_S, 5.0)
    assert f"edge {nb} -> {start} blocked" in warn.text and end == End(Outcome.BUDGET)


def test_nav2_failures_count_for_the_current_leg_only(graph) -> None:
    bridge, start = _deciding(graph)
    nb = graph.neighbors(start)[0]
    (goal,) = bridge.decide(Action(nb), Action(), 2.0)
    assert bridge.leg_failed(Leg(start, nb, goal.leg.goal, 0.0), "old goal", 2.5) == []  # an equal leg, not this one
    warn, back, path, sense = bridge.leg_failed(goal.leg, "Nav2 rejected the goal", 2.5)  # still at the start: back at once
    assert "Nav2 rejected the goal" in warn.text and back.leg.target == start and (path, sense) == (ShowPath(), Sense(start))


def test_the_node_can_end_it_any_time(graph) -> None:
    bridge, _ = _deciding(graph)
    assert bridge.fail(Outcome.TIMEOUT, "no decision") == [End(Outcome.TIMEOUT, "no decision")]
    assert bridge.phase is Phase.ENDED and not bridge.encoded(0, 5.0)
