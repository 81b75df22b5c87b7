"""Metrics: hand-computed values on a tiny graph, invalid trajectories, SOON radius success,
the submission format and prediction/episode matching."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from navq_core.constants import STOREY_M
from navq_core.errors import NavqInputError
from navq_core.eval.metrics import (
    OTHER_FLOOR,
    SAME_FLOOR,
    Prediction,
    TrajectoryStep,
    by_floor,
    format_metrics,
    goal_floor,
    read_predictions,
    score_episode,
    score_predictions,
    score_results,
    summarize,
    trajectory_error,
    write_episode_results,
    write_predictions,
)
from navq_core.graph.navgraph import NavGraph
from navq_core.types import Episode

#   E   G          A-B 3, B-C 4, A-C 5, B-D 3, C-E 2, C-G 3; F isolated
#   C
#  A B D
POS = {"A": (0, 0, 0), "B": (3, 0, 0), "C": (3, 4, 0), "D": (6, 0, 0), "E": (3, 6, 0), "G": (6, 4, 0), "F": (20, 20, 0)}
GRAPH = NavGraph(list(POS), np.array(list(POS.values()), float),
                 [("A", "B"), ("B", "C"), ("A", "C"), ("B", "D"), ("C", "E"), ("C", "G")], name="tiny")
GRAPHS = {"tiny": GRAPH}


def episode(
    instr_id: str = "1_7_0", start: str = "A", path=("A", "B", "C"), goals=("C",), obj: str | None = "7", radius=None
) -> Episode:
    return Episode(instr_id, "tiny", start, 0.0, "go", tuple(path), frozenset(goals), obj, radius)


REVERIE_EP = episode()


@pytest.mark.parametrize(
    "traj, obj, expected",
    [  # (success, oracle, spl, rgs, rgspl, tl, ne, steps)
        (["A", "C"], 7, (True, True, 1.0, True, 1.0, 5.0, 0.0, 1)),
        (["A", "B", "C"], 3, (True, True, 5 / 7, False, 0.0, 7.0, 0.0, 2)),
        (["A", "B", "C"], "7", (True, True, 5 / 7, True, 5 / 7, 7.0, 0.0, 2)),  # ids compare as strings
        (["A", "B"], 7, (False, False, 0.0, False, 0.0, 3.0, 4.0, 1)),  # RGS needs SR
        (["A", "C", "B"], 7, (False, True, 0.0, False, 0.0, 9.0, 4.0, 2)),
        (["A", "A", "C", "C"], 7, (True, True, 1.0, True, 1.0, 5.0, 0.0, 1)),  # staying in place is fine
        (["A"], None, (False, False, 0.0, False, 0.0, 0.0, 5.0, 0)),
    ],
)
def test_hand_computed(traj, obj, expected) -> None:
    r = score_episode(REVERIE_EP, GRAPH, traj, obj)
    assert r.valid and r.invalid_reason == "" and r.shortest == pytest.approx(5.0)
    got = (r.success, r.oracle_success, r.spl, r.rgs, r.rgspl, r.tl, r.ne, r.steps)
    assert got == pytest.approx(expected)


@pytest.mark.parametrize(
    "traj, reason",
    [
        ([], "empty trajectory"),
        (["B", "C"], "not at the episode start 'A'"),
        (["A", "D"], "step 1: jumps from 'A' to 'D'"),
        (["A", "D", "B", "C"], "jumps from 'A' to 'D'"),  # passing a goal after a jump still fails
        (["A", "C", "zz"], "step 2: viewpoint 'zz' is not in scan 'tiny'"),
        (["A", "F"], "not adjacent"),
    ],
)
def test_invalid_trajectories_fail_everything(traj, reason: str) -> None:
    assert reason in trajectory_error(GRAPH, "A", traj)
    r = score_episode(REVERIE_EP, GRAPH, traj, 7)
    assert not r.valid and reason in r.invalid_reason
    assert (r.success, r.oracle_success, r.spl, r.rgs, r.rgspl, r.tl, r.ne) == (False, False, 0.0, False, 0.0, None, None)


def test_summary_means() -> None:
    results = [
        (REVERIE_EP, ["A", "C"], 7),
        (REVERIE_EP, ["A", "B", "C"], 3),
        (REVERIE_EP, ["A", "B"], 7),
        (REVERIE_EP, ["A", "C", "B"], None),
        (REVERIE_EP, ["A", "D", "C"], 7),  # invalid
    ]
    m = score_results(results, GRAPHS).metrics
    assert (m.n, m.invalid, m.missing) == (5, 1, 0)
    assert m.sr == pytest.approx(40.0) and m.osr == pytest.approx(60.0)
    assert m.spl == pytest.approx(100 * (1 + 5 / 7) / 5)
    assert m.rgs == pytest.approx(20.0) and m.rgspl == pytest.approx(20.0)
    assert m.tl == pytest.approx((5 + 7 + 3 + 9) / 4) and m.ne == pytest.approx((0 + 0 + 4 + 4) / 4)  # valid ones only
    assert set(m.as_dict()) >= {"sr", "osr", "spl", "rgs", "rgspl", "tl", "ne", "n", "invalid", "missing"}
    assert "RGSPL" in format_metrics(m) and "40.00" in format_metrics(m)
    only_invalid = summarize([score_episode(REVERIE_EP, GRAPH, [], 7)])
    assert (only_invalid.tl, only_invalid.ne, only_invalid.invalid) == (None, None, 1)
    assert "-" in format_metrics(only_invalid)
    with pytest.raises(NavqInputError, match="no episodes"):
        summarize([])


def test_soon_radius_success() -> None:
    soon = episode(radius=3.0)
    cases = {
        ("A", "B"): (False, False, 4.0),
        ("A", "C", "E"): (True, True, 2.0),  # 2 m from the goal
        ("A", "C", "G"): (False, True, 3.0),  # exactly 3 m is not within the radius
        ("A", "B", "D"): (False, False, 7.0),
    }
    for traj, (success, oracle, ne) in cases.items():
        r = score_episode(soon, GRAPH, traj)
        assert (r.success, r.oracle_success, r.ne) == (success, oracle, pytest.approx(ne)), traj
    assert score_episode(soon, GRAPH, ("A", "C", "E")).spl == pytest.approx(5 / 7)
    # an annotated bbox viewpoint counts even beyond the radius
    assert score_episode(episode(goals=("C", "D"), radius=3.0), GRAPH, ("A", "B", "D")).success
    assert score_episode(episode(obj=None, radius=3.0), GRAPH, ("A", "C"), 7).rgs is False  # no target id: no RGS


def test_start_on_goal() -> None:
    ep = episode(start="C", path=("C",), goals=("C",))
    stay = score_episode(ep, GRAPH, ["C"], 7)
    assert (stay.success, stay.spl, stay.rgspl, stay.shortest) == (True, 1.0, 1.0, 0.0)  # 0/0: the shortest path taken
    assert score_episode(ep, GRAPH, ["C", "E", "C"], 7).spl == 0.0


def test_unscorable_episodes() -> None:
    with pytest.raises(NavqInputError, match="episode 1_7_0: no goal viewpoints"):
        score_episode(episode(goals=()), GRAPH, ["A"])
    with pytest.raises(NavqInputError, match="unreachable"):
        score_episode(episode(path=("A", "F"), goals=("F",)), GRAPH, ["A"])


@settings(max_examples=60, deadline=None)
@given(st.lists(st.integers(0, 5), max_size=12), st.sampled_from([None, 7, 3]), st.sampled_from([None, 3.0]))
def test_metric_invariants(choices: list[int], obj, radius) -> None:
    ep = episode(radius=radius)
    traj = ["A"]
    for c in choices:  # a random walk along edges, sometimes staying
        options = [traj[-1], *GRAPH.neighbors(traj[-1])]
        traj.append(options[c % len(options)])
    r = score_episode(ep, GRAPH, traj, obj)
    assert r.valid
    assert r.success <= r.oracle_success and r.rgs <= r.success
    assert 0.0 <= r.rgspl <= r.spl <= float(r.success) <= 1.0
    assert r.tl == pytest.approx(sum(GRAPH.euclidean(a, b) for a, b in zip(traj, traj[1:])))
    assert r.spl == pytest.approx(r.success * 5.0 / max(r.tl, 5.0))


# --------------------------------------------------------------------------- files
def test_predictions_round_trip(tmp_path: Path) -> None:
    preds = [
        Prediction.from_viewpoints("1_7_0", ["A", "C"], 7),
        Prediction("1_7_1", (TrajectoryStep("A", 0.5, -0.1), TrajectoryStep("B", 1.0, 0.0)), None),
    ]
    path = tmp_path / "preds.json"
    write_predictions(path, preds)
    first = json.loads(path.read_text())[0]
    assert first == {"instr_id": "1_7_0", "trajectory": [["A", 0.0, 0.0], ["C", 0.0, 0.0]], "predObjId": 7}
    back = read_predictions(path)
    assert back == preds and back[1].viewpoints == ("A", "B")


@pytest.mark.parametrize(
    "content, match",
    [
        ("[{", "not valid JSON"),
        ('{"instr_id": "x"}', "expected a list of predictions"),
        ('[{"trajectory": [], "predObjId": 1}]', "entry 0: missing field 'instr_id'"),
        ('[{"instr_id": "a", "predObjId": 1}]', "entry 0: missing field 'trajectory'"),
        ('[{"instr_id": "a", "trajectory": []}]', "entry 0: missing field 'predObjId'"),
        ('[{"instr_id": 5, "trajectory": [], "predObjId": 1}]', "'instr_id' must be a string"),
        ('[{"instr_id": "a", "trajectory": "A", "predObjId": 1}]', r"entry 0 \(instr_id a\): 'trajectory' must be a list"),
        ('[{"instr_id": "a", "trajectory": [["A", 0, 0]], "predObjId": 1}, '
         '{"instr_id": "b", "trajectory": [["A", 0]], "predObjId": 1}]', r"entry 1 \(instr_id b\): trajectory\[0\] must be"),
        ('[{"instr_id": "a", "trajectory": [[3, 0, 0]], "predObjId": 1}]', r"trajectory\[0\] must be"),
        ('[{"instr_id": "a", "trajectory": [["A", "north", 0]], "predObjId": 1}]', r"trajectory\[0\] must be"),
        ('[{"instr_id": "a", "trajectory": [], "predObjId": "7"}]', "'predObjId' must be an integer"),
        ('[{"instr_id": "a", "trajectory": [], "predObjId": true}]', "'predObjId' must be an integer"),
        ('[{"instr_id": "a", "trajectory": [], "predObjId": 1}, {"instr_id": "a", "trajectory": [], "predObjId": 1}]',
         r"duplicate instr_id values \['a'\]"),
    ],
)
def test_bad_prediction_files(tmp_path: Path, content: str, match: str) -> None:
    path = tmp_path / "preds.json"
    path.write_text(content)
    with pytest.raises(NavqInputError, match=match) as err:
        read_predictions(path)
    assert str(err.value).startswith(str(path))
    with pytest.raises(NavqInputError, match="file not found"):
        read_predictions(tmp_path / "absent.json")


def test_matching_predictions_to_episodes(tmp_path: Path) -> None:
    eps = [episode("1_7_0"), episode("1_7_1"), episode("2_7_0")]
    preds = [Prediction.from_viewpoints("1_7_0", ["A", "C"], 7), Prediction.from_viewpoints("1_7_1", ["A", "B"], 7)]
    source = tmp_path / "p.json"
    with pytest.raises(NavqInputError, match=r"no predictions for 1 of 3 episodes, e.g. \['2_7_0'\]") as err:
        score_predictions(eps, preds, GRAPHS, source=source)
    assert str(source) in str(err.value)
    report = score_predictions(eps, preds, GRAPHS, source=source, allow_missing=True)
    assert (report.metrics.n, report.metrics.missing, report.metrics.sr) == (2, 1, 50.0)
    stray = [*preds, Prediction.from_viewpoints("9_9_9", ["A"])]
    with pytest.raises(NavqInputError, match=r"1 instr_id values are not episodes of this split, e.g. \['9_9_9'\]"):
        score_predictions(eps, stray, GRAPHS, source=source, allow_missing=True)
    # one code path: in-process results give the same report as predictions
    same = score_results([(eps[0], ["A", "C"], 7), (eps[1], ["A", "B"], 7)], GRAPHS.get, missing=1)  # a callable lookup
    assert same == report._replace(missing_floors=()) and report.missing_floors == (0,)  # and the missing episode's goal floor
    out = tmp_path / "per_episode.json"
    write_episode_results(out, report.episodes)
    rows = json.loads(out.read_text())
    assert [r["instr_id"] for r in rows] == ["1_7_0", "1_7_1"] and rows[1]["ne"] == pytest.approx(4.0)


# Two storeys: L0 - L1 on the ground, stairs S half-way up, U0 - U1 one storey up.
FLOORS_POS = {"L0": (0, 0, 0), "L1": (3, 0, 0.2), "S": (3, 2, 1.4), "U0": (3, 4, 3.1), "U1": (6, 4, 2.9)}
FLOORS = NavGraph(list(FLOORS_POS), np.array(list(FLOORS_POS.values()), float),
                  [("L0", "L1"), ("L1", "S"), ("S", "U0"), ("U0", "U1")], name="floors")


def test_goal_floor_is_the_path_ends_storey_relative_to_the_start() -> None:
    ep = lambda start, path: Episode("1_1_0", "floors", start, 0.0, "go", tuple(path), frozenset({path[-1]}), "1", None)  # noqa: E731
    assert goal_floor(ep("L0", ["L0", "L1"]), FLOORS) == 0  # 0.2 m: the same floor
    assert goal_floor(ep("L0", ["L0", "L1", "S"]), FLOORS) == 0  # 1.4 m: under half a storey
    assert goal_floor(ep("L0", ["L0", "L1", "S", "U0", "U1"]), FLOORS) == 1
    assert goal_floor(ep("U1", ["U1", "U0", "S", "L1", "L0"]), FLOORS) == -1
    assert STOREY_M == 3.0


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(sorted(FLOORS_POS)), st.sampled_from(sorted(FLOORS_POS)), st.integers(1, 5)),
                min_size=1, max_size=12))
def test_by_floor_summarises_each_slice_as_summarize_does(specs) -> None:
    """by_floor == summarize over the episodes whose path end is / is not within half a storey of
    the start (brute force from the heights), for random episodes and walks."""
    results, same, other = [], [], []
    for k, (start, end, walk_len) in enumerate(specs):
        path = FLOORS.shortest_path(start, end)
        ep = Episode(f"{k}_1_0", "floors", start, 0.0, "go", tuple(path), frozenset({end}), "1", None)
        walk = path[:walk_len] if walk_len < len(path) else path
        r = score_episode(ep, FLOORS, walk, 1)
        results.append(r)
        (same if abs(FLOORS_POS[end][2] - FLOORS_POS[start][2]) < STOREY_M / 2 else other).append(r)
    want = {name: summarize(rs) for name, rs in ((SAME_FLOOR, same), (OTHER_FLOOR, other)) if rs}
    assert by_floor(results) == want
