"""EpisodeRecorder: two recorded episodes read back from the .rrd (labels, per-episode timelines,
log levels), `rerun rrd verify`, and clear errors on bad input (calls out of order, unknown
nodes, non-finite weights)."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
from rerun.chunk import Chunk, RrdReader

from navq_core.graph import NavGraph
from navq_core.viz import CandidateScore, EpisodeInfo, EpisodeRecorder, EpisodeSummary, FusionWeights, Paths, StepInfo

INSTRUCTIONS = ("Go to the kitchen and wipe the sink", "Find the lamp in the bedroom")
EPISODE_STEPS = (3, 2)  # decisions per recorded episode


# ----------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def strict_rerun() -> Iterator[None]:
    """Rerun's strict mode: a malformed archetype raises instead of being dropped with a warning."""
    before = rr.strict_mode()
    rr.set_strict_mode(True)
    yield
    rr.set_strict_mode(before)


def line_graph() -> NavGraph:
    """v0 - v1 - v2 - v3 - v4 along x (2 m apart) and a side node v5 above v2."""
    ids = ["v0", "v1", "v2", "v3", "v4", "v5"]
    pos = np.array([[0, 0, 0], [2, 0, 0], [4, 0, 0], [6, 0, 0], [8, 0, 0], [4, 2, 0]], dtype=float)
    edges = [("v0", "v1"), ("v1", "v2"), ("v2", "v3"), ("v3", "v4"), ("v2", "v5")]
    return NavGraph(ids, pos, edges, name="toy")


def cand(node: str, fused: float, fe: float | None = 0.5) -> CandidateScore:
    return CandidateScore(node, fused=fused, ge=fused / 2, le=fused / 3, fe=fe)


def record_two_episodes(path: Path) -> None:
    graph = line_graph()
    with EpisodeRecorder(path) as rec:
        # Episode 0: NavQ walks v0 -> v1 -> v2 and stops at v2 grounding object 17.
        rec.begin_episode(EpisodeInfo(0, "7_17_0", "toy", INSTRUCTIONS[0], "v0", {"v2"}, graph, "17"))
        w, t0 = FusionWeights(0.3, 0.3, 0.4), 10**18
        rec.log_step(StepInfo(0, "v0", ["v0"], {"v0"}, {"v1"}, [cand("v1", 2.31)], "v1", fusion_weights=w, ros_time_ns=t0))
        walk = ["v0", "v1"]
        rec.log_step(StepInfo(1, "v1", walk, set(walk), {"v2"}, [cand("v2", 1.5)], "v2", fusion_weights=w, ros_time_ns=t0 + 5))
        cands = [cand("v3", 0.1), cand("v5", 0.2), CandidateScore("v4", fused=-math.inf, ge=0.0, le=-math.inf, fe=0.5)]  # masked
        walk = ["v0", "v1", "v2"]
        rec.log_step(StepInfo(2, "v2", walk, set(walk), {"v3", "v5", "v4"}, cands, None, grounded_obj_id=17, fusion_weights=w))
        rec.end_episode(EpisodeSummary(success=True, spl=1.0, rgs=True, trajectory_length=4.0, stopped=True))
        # Episode 1: the history-only agent (no FE) from v4, two decisions; a NaN GE score at the second.
        rec.begin_episode(EpisodeInfo(1, "8_3_0", "toy", INSTRUCTIONS[1], "v4", {"v5"}, graph, None))
        rec.log_step(StepInfo(0, "v4", ["v4"], {"v4"}, {"v3"}, [cand("v3", 0.9, None)], "v3", history_only=True))
        walk, cands = ["v4", "v3", "v2"], [cand("v1", 0.4, None), CandidateScore("v5", fused=0.6, ge=math.nan, le=0.2)]
        rec.log_step(StepInfo(3, "v2", walk, set(walk), {"v1", "v5"}, cands, "v5", history_only=True))  # a far move
        rec.end_episode(EpisodeSummary(success=False, spl=0.0, rgs=False, trajectory_length=4.0, stopped=False))


@pytest.fixture(scope="module")
def rrd(tmp_path_factory: pytest.TempPathFactory, strict_rerun: None) -> Path:
    path = tmp_path_factory.mktemp("rrd") / "out" / "episodes.rrd"  # the folder is created
    record_two_episodes(path)
    return path


def read_chunks(path: Path) -> dict[str, list[Chunk]]:
    """The recording's chunks by entity path (without the leading '/')."""
    by_entity: dict[str, list[Chunk]] = defaultdict(list)
    for chunk in RrdReader(path).stream().to_chunks():
        by_entity[chunk.entity_path.lstrip("/")].append(chunk)
    return by_entity


@pytest.fixture(scope="module")
def chunks(rrd: Path) -> dict[str, list[Chunk]]:
    return read_chunks(rrd)


def temporal_column(chunks: list[Chunk], column: str) -> list:
    """One component's values over the temporal rows of an entity (None rows dropped), in step order."""
    rows = []
    for c in chunks:
        rb = c.to_record_batch()
        if c.is_static or column not in rb.schema.names:
            continue
        rows += [(s, v) for s, v in zip(rb.column("step").to_pylist(), rb.column(column).to_pylist()) if v is not None]
    return [v for _, v in sorted(rows, key=lambda sv: sv[0])]


def texts(chunks: dict[str, list[Chunk]], path: str) -> list[str]:
    return [t[0] for t in temporal_column(chunks[path], "TextLog:text")]


# ----------------------------------------------------------------------------- contents
def test_expected_entities_and_timelines(chunks: dict[str, list[Chunk]]) -> None:
    expected = {
        Paths.NODES, Paths.EDGES, Paths.GOALS, Paths.START, Paths.TRAJECTORY, Paths.CURRENT, Paths.CANDIDATES,
        Paths.CHOSEN, Paths.DECISION, Paths.BAR_FUSED, Paths.BAR_GE, Paths.BAR_LE, Paths.BAR_FE,
        f"{Paths.FUSION_WEIGHTS}/ge", f"{Paths.FUSION_WEIGHTS}/le", f"{Paths.FUSION_WEIGHTS}/fe", Paths.HISTORY_ONLY,
        f"{Paths.EPISODE_METRICS}/success", f"{Paths.EPISODE_METRICS}/spl", Paths.INSTRUCTION, Paths.DECISIONS,
        Paths.CANDIDATE_IDS, Paths.SUMMARY,
    }  # fmt: skip
    assert expected <= set(chunks), sorted(expected - set(chunks))
    timelines = {t for cs in chunks.values() for c in cs for t in c.timeline_names}
    assert {"episode", "step", "ros_time"} <= timelines
    assert all("ros_time" not in c.timeline_names for c in chunks[Paths.SUMMARY])  # only steps carry ROS stamps
    assert not [p for p in chunks if "q_similarity" in p]  # nothing provides it: no panel, no entity


def test_one_timeline_per_episode(chunks: dict[str, list[Chunk]]) -> None:
    """Each episode's rows carry its own timeline (0 at the start, one tick per step) and no other."""
    by_episode: dict[str, list[int]] = defaultdict(list)
    for c in chunks[Paths.TRAJECTORY] + chunks[Paths.SUMMARY]:
        (own,) = [t for t in c.timeline_names if t.startswith("episode_")]
        by_episode[own] += c.to_record_batch().column(own).to_pylist()
    assert {k: sorted(v) for k, v in by_episode.items()} == {"episode_000": [1, 2, 3, 4], "episode_001": [1, 2, 3]}
    (instruction,) = [c for c in chunks[Paths.INSTRUCTION] if "episode_001" in c.timeline_names]
    assert instruction.to_record_batch().column("episode_001").to_pylist() == [0]
    assert all("episode_000" not in c.timeline_names for c in chunks[Paths.INSTRUCTION] if "episode_001" in c.timeline_names)


def test_labels_only_on_start_current_candidates_and_goals(chunks: dict[str, list[Chunk]]) -> None:
    def labels(path: str) -> list:
        return temporal_column(chunks[path], "Points3D:labels")

    assert labels(Paths.NODES) == []  # every node, unlabelled (the viewer would draw all their ids)
    assert labels(Paths.START) == [["start"]] * 2 and labels(Paths.GOALS) == [["goal (object 17)"], ["goal"]]
    assert labels(Paths.CURRENT)[:3] == [["v0"], ["v1"], ["v2"]]
    assert labels(Paths.CANDIDATES)[2] == ["#0 v3 0.10", "#1 v5 0.20", "#2 v4 -inf"]
    assert labels(Paths.CHOSEN) == []  # the chosen node is a candidate, labelled there
    for path in (Paths.START, Paths.GOALS, Paths.CURRENT, Paths.CANDIDATES):
        assert set(map(tuple, temporal_column(chunks[path], "Points3D:show_labels"))) == {(True,)}, path


def test_one_trajectory_per_step_growing(chunks: dict[str, list[Chunk]]) -> None:
    strips = temporal_column(chunks[Paths.TRAJECTORY], "LineStrips3D:strips")
    assert len(strips) == sum(EPISODE_STEPS)
    assert [len(s[0]) for s in strips] == [1, 2, 3, 1, 3]  # points walked so far
    assert strips[2][0][-1] == [4.0, 0.0, 0.0]  # ends at v2
    edges = temporal_column(chunks[Paths.EDGES], "LineStrips3D:strips")
    assert len(edges) == 2 and len(edges[0]) == 5  # drawn per episode, undirected edges once


def test_bars_hold_one_value_per_candidate(chunks: dict[str, list[Chunk]]) -> None:
    fused = [np.asarray(v[0]["buffer"]) for v in temporal_column(chunks[Paths.BAR_FUSED], "BarChart:values")]
    assert [len(v) for v in fused] == [1, 1, 3, 1, 2]
    np.testing.assert_allclose(fused[2], [0.1, 0.2, 0.0])  # -inf is drawn as 0
    ge = np.asarray(temporal_column(chunks[Paths.BAR_GE], "BarChart:values")[4][0]["buffer"])
    np.testing.assert_allclose(ge, [0.2, 0.0])  # NaN is drawn as 0
    # The history-only episode has no FE bars: they are cleared, not zero.
    assert len(temporal_column(chunks[Paths.BAR_FE], "BarChart:values")) == 3
    assert texts(chunks, Paths.CANDIDATE_IDS)[2] == "step 2: #0 v3 | #1 v5 | #2 v4"


def test_fusion_weights_history_flag_and_metrics(chunks: dict[str, list[Chunk]]) -> None:
    fe = temporal_column(chunks[f"{Paths.FUSION_WEIGHTS}/fe"], "Scalars:scalars")
    assert fe == [[pytest.approx(0.4)]] * 3  # only the NavQ episode has fusion weights
    assert temporal_column(chunks[Paths.HISTORY_ONLY], "Scalars:scalars") == [[0.0]] * 3 + [[1.0]] * 2
    assert temporal_column(chunks[f"{Paths.EPISODE_METRICS}/success"], "Scalars:scalars") == [[1.0], [0.0]]
    static = [c for c in chunks[f"{Paths.FUSION_WEIGHTS}/fe"] if c.is_static]
    assert static and static[0].to_record_batch().column("SeriesLines:names").to_pylist() == [["w_fe"]]


def test_text_logs(chunks: dict[str, list[Chunk]]) -> None:
    instructions = texts(chunks, Paths.INSTRUCTION)
    assert len(instructions) == 2 and all(i in t for i, t in zip(INSTRUCTIONS, instructions))
    decisions = texts(chunks, Paths.DECISIONS)
    assert decisions[0] == "ep 0 step 0: go to v1 (fused 2.31, FE weight 0.40)"
    assert decisions[2] == "ep 0 step 2: stop at v2, object 17 (2 masked scores drawn as 0)"  # -inf fused and LE
    assert decisions[3] == "ep 1 step 0: go to v3 (fused 0.90) [history only]"
    assert decisions[4] == "ep 1 step 3: go to v5 (fused 0.60) [history only] (1 NaN/+inf/missing scores drawn as 0)"
    levels = temporal_column(chunks[Paths.DECISIONS], "TextLog:level")
    assert [lv[0] for lv in levels] == ["INFO", "INFO", "INFO", "INFO", "WARN"]  # masking is normal, NaN is not
    summaries = texts(chunks, Paths.SUMMARY)
    assert summaries[0].startswith("ep 0 [7_17_0]: success, SPL 1.00") and "step budget spent" in summaries[1]


def test_stop_clears_the_decision_arrow(chunks: dict[str, list[Chunk]]) -> None:
    arrows = temporal_column(chunks[Paths.DECISION], "Arrows3D:vectors")
    assert arrows[0] == [[2.0, 0.0, 0.0]]  # v0 -> v1
    clears = temporal_column(chunks[Paths.DECISION], "Clear:is_recursive")
    assert len(clears) == 1  # the stop; the episode start clears world/agent recursively


def test_blueprint_and_rrd_verify(rrd: Path, tmp_path: Path) -> None:
    reader = RrdReader(rrd)
    assert len(reader.recordings()) == 1
    (blueprint,) = reader.blueprints()
    views = {c.entity_path for c in reader.stream(store=blueprint).to_chunks() if c.entity_path.count("/") == 2}
    assert len([v for v in views if v.startswith("/view/")]) == 9  # 3D, 4 bar charts, 2 time series, 2 text logs
    env = {**os.environ, "HOME": str(tmp_path)}  # the CLI writes its analytics config under HOME
    cmd = [sys.executable, "-m", "rerun", "rrd", "verify", str(rrd)]
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=60)
    assert out.returncode == 0, out.stderr


# ----------------------------------------------------------------------------- bad input
@pytest.fixture
def recorder(tmp_path: Path, strict_rerun: None) -> Iterator[EpisodeRecorder]:
    rec = EpisodeRecorder(tmp_path / "bad.rrd")
    yield rec
    rec.close()


def first_step(**overrides: object) -> StepInfo:
    fields: dict[str, object] = dict(
        step=0, node_id="v0", trajectory=["v0"], visited={"v0"}, frontier={"v1"}, candidates=[cand("v1", 1.0)], chosen="v1"
    )
    return StepInfo(**{**fields, **overrides})  # type: ignore[arg-type]


def episode(index: int = 0, **overrides: object) -> EpisodeInfo:
    fields: dict[str, object] = dict(
        episode_index=index, instr_id="x", scan="toy", instruction="go", start="v0", goal_viewpoints={"v2"}, graph=line_graph()
    )
    return EpisodeInfo(**{**fields, **overrides})  # type: ignore[arg-type]


def test_calls_out_of_order_raise(recorder: EpisodeRecorder) -> None:
    with pytest.raises(RuntimeError, match="call begin_episode first"):
        recorder.log_step(first_step())
    with pytest.raises(RuntimeError, match="no open episode"):
        recorder.end_episode(EpisodeSummary(True, 1.0, True, 0.0, True))
    recorder.begin_episode(episode())
    with pytest.raises(RuntimeError, match="still open"):
        recorder.begin_episode(episode(1))
    recorder.log_step(first_step(step=4))
    with pytest.raises(ValueError, match="does not follow step 4"):
        recorder.log_step(first_step(step=4))
    recorder.end_episode(EpisodeSummary(True, 1.0, True, 0.0, True))
    with pytest.raises(ValueError, match="already recorded"):
        recorder.begin_episode(episode(0))
    recorder.close()
    recorder.close()  # idempotent
    with pytest.raises(RuntimeError, match="closed"):
        recorder.begin_episode(episode(2))


def test_a_missing_score_beside_present_ones_warns(recorder: EpisodeRecorder, caplog: pytest.LogCaptureFixture) -> None:
    recorder.begin_episode(episode())
    with caplog.at_level("WARNING", logger="navq_core.viz.recording"):
        recorder.log_step(first_step(candidates=[cand("v1", 1.0), cand("v2", 0.5, fe=None)], frontier={"v1", "v2"}))
        recorder.log_step(first_step(step=1, candidates=[cand("v1", 1.0), CandidateScore("v2", -math.inf, -math.inf, 0.0, 0.1)]))
    recorder.end_episode(EpisodeSummary(True, 1.0, True, 0.0, True))
    recorder.close()
    assert [r.getMessage() for r in caplog.records] == ["step 0: 1 NaN, +inf or missing candidate scores drawn as 0"]
    levels = temporal_column(read_chunks(recorder.path)[Paths.DECISIONS], "TextLog:level")
    assert [lv[0] for lv in levels] == ["WARN", "INFO"]  # FE missing for one candidate vs masked ones


def test_unknown_nodes_are_rejected(recorder: EpisodeRecorder) -> None:
    with pytest.raises(ValueError, match=r"not in graph 'toy': \['nowhere'\]"):
        recorder.begin_episode(episode(goal_viewpoints={"nowhere"}))
    recorder.begin_episode(episode())
    with pytest.raises(ValueError, match=r"step 0: node ids not in graph 'toy': \['ghost'\]"):
        recorder.log_step(first_step(candidates=[cand("ghost", 1.0)], chosen="ghost"))
    recorder.log_step(first_step())  # the failed call left no trace: step 0 is still free


def test_malformed_inputs_fail_at_construction() -> None:
    with pytest.raises(ValueError, match="must end at the current node 'v1'"):
        first_step(node_id="v1")
    with pytest.raises(ValueError, match="fusion weight fe must be finite"):
        first_step(fusion_weights=(0.5, 0.5, math.nan))
    with pytest.raises(ValueError, match=r"fusion_weights must be \(w_ge, w_le, w_fe\)"):
        first_step(fusion_weights=(0.5, 0.5))
    with pytest.raises(ValueError, match="duplicate candidate ids"):
        first_step(candidates=[cand("v1", 1.0), cand("v1", 2.0)])
    with pytest.raises(TypeError, match="candidate v1 fused must be a number"):
        CandidateScore("v1", fused="high", ge=0.0, le=0.0)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="not the string"):
        first_step(visited="v0")
    with pytest.raises(ValueError, match="spl must be in"):
        EpisodeSummary(True, math.nan, True, 1.0, True)
    with pytest.raises(ValueError, match="episode_index"):
        episode(-1)
    assert first_step(fusion_weights=[0.2, 0.3, 0.5]).fusion_weights == FusionWeights(0.2, 0.3, 0.5)


# ----------------------------------------------------------------------------- options and isolation
def test_two_recorders_and_sim_time_do_not_interfere(tmp_path: Path, strict_rerun: None) -> None:
    a = EpisodeRecorder(tmp_path / "a.rrd", ros_time="duration")
    b = EpisodeRecorder(tmp_path / "b.rrd")
    a.begin_episode(episode(instruction="only in a"))
    b.begin_episode(episode(instruction="only in b"))
    a.log_step(first_step(ros_time_ns=5_000_000))  # simulated time: 5 ms after the start
    a.close(), b.close()
    for name in ("a", "b"):
        (text,) = texts(read_chunks(tmp_path / f"{name}.rrd"), Paths.INSTRUCTION)
        assert text.endswith(f"only in {name}")
    (traj,) = read_chunks(tmp_path / "a.rrd")[Paths.TRAJECTORY]
    assert str(traj.to_record_batch().schema.field("ros_time").type) == "duration[ns]"
    with pytest.raises(ValueError, match="ros_time must be"):
        EpisodeRecorder(tmp_path / "c.rrd", ros_time="sim")  # type: ignore[arg-type]


def test_built_from_dataset_types() -> None:
    from navq_core.eval import score_episode
    from navq_core.types import Episode

    graph = line_graph()
    ep = Episode("7_17_0", "toy", "v0", 0.0, "wipe the sink", ("v0", "v1", "v2"), frozenset({"v2"}), "17")
    info = EpisodeInfo.from_episode(3, ep, graph)
    assert (info.episode_index, info.start, info.goal_viewpoints, info.target_obj_id) == (3, "v0", frozenset({"v2"}), "17")
    summary = EpisodeSummary.from_result(score_episode(ep, graph, ["v0", "v1", "v2"], 17), stopped=True)
    assert summary == EpisodeSummary(success=True, spl=1.0, rgs=True, trajectory_length=4.0, stopped=True)
