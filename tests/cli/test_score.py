"""``navq score``: agreement with an independent, official-style scorer on the real data,
and bad input reported as one line with exit code 2."""

from __future__ import annotations

import argparse
import json
import os
import random
import re
from collections import defaultdict
from pathlib import Path
from types import ModuleType

import networkx as nx
import pytest

import navq_core.cli
from navq_core.errors import NavqInputError

ROOT = Path(__file__).resolve().parents[2]
REVERIE = ROOT.parent / "shared/data/reverie"
needs_reverie = pytest.mark.skipif(not REVERIE.exists(), reason=f"real REVERIE data not found at {REVERIE}")
SPLIT = "val_seen"
METRIC_KEYS = ("sr", "osr", "spl", "rgs", "rgspl", "tl", "ne", "n", "invalid")
UNKNOWN_VP = "f" * 32  # a well-formed viewpoint id that no scan has


def score_module() -> ModuleType:
    """navq_core.commands.score (the module under test)."""
    from navq_core.commands import score

    return score


@pytest.fixture()
def navq(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture):
    """Run ``navq_core.cli.main`` -> (exit code, stdout, stderr)."""
    try:
        navq_core.cli.build_parser()
    except ImportError:  # not every command module exists yet: a parser with `score` only
        def build_parser() -> argparse.ArgumentParser:
            parser = argparse.ArgumentParser(prog="navq")
            parser.add_argument("-v", "--verbose", action="store_true")
            score_module().register(parser.add_subparsers(dest="command", required=True))
            return parser

        monkeypatch.setattr(navq_core.cli, "build_parser", build_parser)

    def run(*argv: str) -> tuple[int, str, str]:
        code = navq_core.cli.main(["score", *argv])
        out, err = capsys.readouterr()
        return code, out, err

    return run


def summary(stdout: str) -> dict:
    return json.loads(stdout.strip().splitlines()[-1])


# --------------------------------------------------------------------------- independent scorer
class OfficialStyleScorer:
    """A straightforward re-implementation of the official REVERIE evaluation.

    Graphs straight from the connectivity JSON (networkx, like the official
    ``load_nav_graphs``), goal viewpoints from every BBox file (like ``loadObjProposals``),
    instr_ids built as ``path_id_objId_k``, then a plain loop over episodes. Invalid
    trajectories (the rule navq adds) score zero and are left out of TL and NE.
    """

    def __init__(self, root: Path, split: str) -> None:
        with open(root / f"tasks/REVERIE/data_v2/REVERIE_{split}.json") as f:
            items = json.load(f)
        self.gt = {}
        for item in items:
            for k in range(len(item["instructions"])):
                self.gt["%d_%d_%d" % (item["path_id"], item["objId"], k)] = item
        scans = {item["scan"] for item in items}
        self.graphs = {scan: self._load_graph(root / f"connectivity/{scan}_connectivity.json") for scan in scans}
        self.obj2vps: dict[str, set[str]] = defaultdict(set)
        bbox_dir = root / "tasks/REVERIE/data/BBox"
        for name in os.listdir(bbox_dir):
            if name.split("_")[0] not in scans:
                continue
            with open(bbox_dir / name) as f:
                for vp, objs in json.load(f).items():
                    for obj_id, info in objs.items():
                        if info["visible_pos"]:
                            self.obj2vps[name.split("_")[0] + "_" + obj_id].add(vp)
        self._from: dict[tuple[str, str], dict[str, float]] = {}

    @staticmethod
    def _load_graph(path: Path) -> nx.Graph:
        with open(path) as f:
            data = json.load(f)
        g = nx.Graph()
        for i, item in enumerate(data):
            if not item["included"]:
                continue
            g.add_node(item["image_id"], z=item["pose"][11])
            for j, conn in enumerate(item["unobstructed"]):
                if conn and data[j]["included"]:
                    p, q = item["pose"], data[j]["pose"]
                    d = ((p[3] - q[3]) ** 2 + (p[7] - q[7]) ** 2 + (p[11] - q[11]) ** 2) ** 0.5
                    g.add_edge(item["image_id"], data[j]["image_id"], weight=d)
        return g

    def distance(self, scan: str, a: str, b: str) -> float:
        if (scan, b) not in self._from:
            self._from[(scan, b)] = nx.single_source_dijkstra_path_length(self.graphs[scan], b)
        return self._from[(scan, b)][a]

    def score(self, preds: list[dict]) -> tuple[dict, dict[str, bool]]:
        assert {p["instr_id"] for p in preds} <= set(self.gt)
        sums = defaultdict(float)
        valid_flags = {}
        tls, nes = [], []
        for pred in preds:
            item = self.gt[pred["instr_id"]]
            scan, g = item["scan"], self.graphs[item["scan"]]
            path = [step[0] for step in pred["trajectory"]]
            valid = (
                len(path) > 0 and all(v in g for v in path) and path[0] == item["path"][0]
                and all(a == b or g.has_edge(a, b) for a, b in zip(path[:-1], path[1:]))
            )
            valid_flags[pred["instr_id"]] = valid
            if not valid:
                continue
            goals = self.obj2vps["%s_%s" % (scan, item["objId"])]
            assert goals
            goal = item["path"][-1]
            success = path[-1] in goals
            length = sum(g[a][b]["weight"] for a, b in zip(path[:-1], path[1:]) if a != b)
            sp = self.distance(scan, item["path"][0], goal)
            rgs = success and str(pred["predObjId"]) == str(item["objId"])
            sums["sr"] += success
            sums["osr"] += any(v in goals for v in path)
            sums["spl"] += success * sp / max(length, sp)
            sums["rgs"] += rgs
            sums["rgspl"] += rgs * sp / max(length, sp)
            tls.append(length)
            nes.append(self.distance(scan, path[-1], goal))
        n = len(preds)
        out = {k: 100.0 * sums[k] / n for k in ("sr", "osr", "spl", "rgs", "rgspl")}
        out.update(tl=sum(tls) / len(tls) if tls else None, ne=sum(nes) / len(nes) if nes else None, n=n, invalid=n - len(tls))
        return out, valid_flags


# --------------------------------------------------------------------------- prediction files
def _walk(g: nx.Graph, start: str, steps: int, rng: random.Random) -> list[str]:
    path = [start]
    for _ in range(steps):
        nbrs = sorted(g.neighbors(path[-1]))
        path.append(path[-1] if rng.random() < 0.15 or not nbrs else rng.choice(nbrs))
    return path


def _invalid(g: nx.Graph, path: list[str], rng: random.Random) -> list[str]:
    kind = rng.randrange(4)
    if kind == 0:
        return []
    if kind == 1:
        return path[1:]  # does not start at the start
    if kind == 2:
        return [path[0], UNKNOWN_VP]
    far = [v for v in sorted(g.nodes) if v != path[0] and not g.has_edge(path[0], v)]
    return [path[0], rng.choice(far), *path[1:]]  # jumps


def make_predictions(scorer: OfficialStyleScorer, kind: str, seed: int = 0) -> list[dict]:
    rng = random.Random(seed)
    preds = []
    for instr_id, item in sorted(scorer.gt.items()):
        g, path, obj = scorer.graphs[item["scan"]], list(item["path"]), item["objId"]
        this = rng.choice(["expert", "random", "truncated", "wrong_obj", "detour", "invalid"]) if kind == "mixed" else kind
        pred_obj = obj
        if this == "random":
            traj = _walk(g, path[0], rng.randrange(9), rng)
            pred_obj = rng.choice([obj, obj + 1, None])
        elif this == "truncated":
            traj = path[: rng.randint(1, len(path))]
        elif this == "wrong_obj":
            traj, pred_obj = path, rng.choice([obj + 1, 0, None])
        elif this == "detour":  # the expert path, then wander (tests OSR and TL)
            traj = path + _walk(g, path[-1], rng.randrange(1, 4), rng)[1:]
            pred_obj = rng.choice([obj, obj + 1])
        elif this == "invalid":
            traj = _invalid(g, path, rng) if rng.random() < 0.5 else path
        else:
            traj = path
        preds.append({
            "instr_id": instr_id,
            "trajectory": [[v, rng.uniform(0, 6.28), 0.0] for v in traj],
            "predObjId": pred_obj,
        })
    return preds


@pytest.fixture(scope="module")
def official() -> OfficialStyleScorer:
    return OfficialStyleScorer(REVERIE, SPLIT)


@needs_reverie
@pytest.mark.parametrize("kind", ["expert", "random", "truncated", "wrong_obj", "invalid", "mixed"])
def test_matches_independent_scorer(official: OfficialStyleScorer, navq, tmp_path: Path, kind: str) -> None:
    preds = make_predictions(official, kind)
    path = tmp_path / f"{kind}.json"
    path.write_text(json.dumps(preds))
    per_episode = tmp_path / "per_episode.json"
    code, out, err = navq("--data-dir", str(REVERIE), "--split", SPLIT, "--preds", str(path), "--per-episode", str(per_episode))
    assert code == 0, err
    got = summary(out)
    want, valid = official.score(preds)
    for key in METRIC_KEYS:
        assert got[key] == pytest.approx(want[key], rel=1e-9, abs=1e-9), key
    assert got["n"] == 1384 and got["missing"] == 0
    rows = json.loads(per_episode.read_text())
    assert {r["instr_id"]: r["valid"] for r in rows} == valid
    assert "SR" in out and "RGSPL" in out  # the human table
    if kind == "expert":
        assert got["sr"] == pytest.approx(100 * 1377 / 1384) and got["osr"] == 100.0 and got["invalid"] == 0
    if kind == "invalid":
        assert 0 < got["invalid"] < got["n"]


@needs_reverie
def test_by_floor_matches_the_independent_scorer_on_each_slice(official: OfficialStyleScorer, navq, tmp_path: Path) -> None:
    """--by-floor: each slice's metrics are the independent scorer's over the episodes whose path end is
    within half a storey (1.5 m) of the start, or not (heights from the connectivity poses)."""
    preds = make_predictions(official, "mixed")
    path = tmp_path / "mixed.json"
    path.write_text(json.dumps(preds))
    code, out, err = navq("--data-dir", str(REVERIE), "--split", SPLIT, "--preds", str(path), "--by-floor")
    assert code == 0, err
    got = summary(out)["by_floor"]

    def storeys_apart(pred: dict) -> bool:
        item = official.gt[pred["instr_id"]]
        g = official.graphs[item["scan"]]
        return abs(g.nodes[item["path"][-1]]["z"] - g.nodes[item["path"][0]]["z"]) >= 1.5

    slices = {"same floor": [p for p in preds if not storeys_apart(p)], "other floor": [p for p in preds if storeys_apart(p)]}
    assert all(slices.values()) and set(got) == set(slices)
    for name, subset in slices.items():
        want, _ = official.score(subset)
        for key in METRIC_KEYS:
            assert got[name][key] == pytest.approx(want[key], rel=1e-9, abs=1e-9), (name, key)
    assert "other floor:" in out


# --------------------------------------------------------------------------- bad input
@pytest.fixture()
def tiny(tmp_path: Path) -> Path:
    """A REVERIE-layout folder with one scan v0 - v1 - v2, object 4 visible at v2."""
    ids, xs = ["v0", "v1", "v2"], [0.0, 1.0, 2.0]
    conn = [
        {"image_id": a, "pose": [1, 0, 0, x, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1], "included": True,
         "unobstructed": [abs(i - j) == 1 for j in range(3)], "visible": [True] * 3, "height": 1.5}
        for i, (a, x) in enumerate(zip(ids, xs))
    ]
    for sub in ("connectivity", "tasks/REVERIE/data_v2", "tasks/REVERIE/data/BBox"):
        (tmp_path / sub).mkdir(parents=True)
    (tmp_path / "connectivity/s1_connectivity.json").write_text(json.dumps(conn))
    (tmp_path / "tasks/REVERIE/data/BBox/s1_v2.json").write_text(
        json.dumps({"v2": {"4": {"name": "sink", "visible_pos": [13], "bbox2d": [[0, 0, 5, 5]]}}}))
    item = {"id": "9_4", "path_id": 9, "objId": 4, "scan": "s1", "path": ids, "heading": 0.0, "instructions": ["a", "b"]}
    (tmp_path / "tasks/REVERIE/data_v2/REVERIE_val.json").write_text(json.dumps([item]))
    test_item = {k: v for k, v in item.items() if k != "objId"} | {"id": "9", "path": ["v0"]}
    (tmp_path / "tasks/REVERIE/data_v2/REVERIE_test.json").write_text(json.dumps([test_item]))
    return tmp_path


def _preds(tmp_path: Path, content) -> Path:
    path = tmp_path / "preds.json"
    path.write_text(content if isinstance(content, str) else json.dumps(content))
    return path


GOOD = [
    {"instr_id": "9_4_0", "trajectory": [["v0", 0, 0], ["v1", 0, 0], ["v2", 0, 0]], "predObjId": 4},
    {"instr_id": "9_4_1", "trajectory": [["v0", 0, 0], ["v1", 0, 0]], "predObjId": 4},
]


def test_tiny_scores(tiny: Path, navq) -> None:
    code, out, _ = navq("--data-dir", str(tiny), "--split", "val", "--preds", str(_preds(tiny, GOOD)))
    assert code == 0
    got = summary(out)
    assert {k: got[k] for k in METRIC_KEYS} == {
        "sr": 50.0, "osr": 50.0, "spl": 50.0, "rgs": 50.0, "rgspl": 50.0, "tl": 1.5, "ne": 0.5, "n": 2, "invalid": 0,
    }
    code, out, _ = navq("--data-dir", str(tiny), "--split", "val", "--preds", str(_preds(tiny, GOOD[:1])), "--allow-missing")
    assert code == 0 and summary(out)["missing"] == 1 and summary(out)["n"] == 1


@pytest.mark.parametrize(
    "content, split, match",
    [
        ([*GOOD, {"instr_id": "5_5_5", "trajectory": [], "predObjId": 1}], "val",
         r"not episodes of this split, e\.g\. \['5_5_5'\]"),
        ("[{\"instr_id\": ", "val", "not valid JSON"),
        ([{"instr_id": "9_4_0", "trajectory": []}], "val", "entry 0: missing field 'predObjId'"),
        ([{"instr_id": "9_4_0", "predObjId": 4}], "val", "entry 0: missing field 'trajectory'"),
        ([{"instr_id": "9_4_0", "trajectory": [["v0"]], "predObjId": 4}], "val", r"trajectory\[0\] must be"),
        (GOOD[:1], "val", r"no predictions for 1 of 2 episodes, e\.g\. \['9_4_1'\]"),
    ],
)
def test_bad_predictions_exit_2(tiny: Path, navq, content, split: str, match: str) -> None:
    preds = _preds(tiny, content)
    code, out, err = navq("--data-dir", str(tiny), "--split", split, "--preds", str(preds))
    assert code == 2 and out == ""
    line = err.strip().splitlines()[-1]
    assert line.startswith("navq score: error: ") and str(preds) in line
    assert re.search(match, line), line
    assert "Traceback" not in err


@pytest.mark.parametrize(
    "split, data, match",
    [
        ("test", None, "has no ground truth"),
        ("val_unseen", None, r"no split 'val_unseen' \(available: test, val\)"),
        ("val", "absent", "REVERIE data folder not found"),
    ],
)
def test_bad_split_or_folder_exit_2(tiny: Path, navq, split: str, data, match: str) -> None:
    preds = _preds(tiny, [{"instr_id": "9_0", "trajectory": [["v0", 0, 0]], "predObjId": 1}])
    data_dir = tiny if data is None else tiny / data
    code, out, err = navq("--data-dir", str(data_dir), "--split", split, "--preds", str(preds))
    assert code == 2 and out == ""
    line = err.strip().splitlines()[-1]
    assert line.startswith("navq score: error: ") and re.search(match, line), line


def test_run_raises_input_error(tiny: Path) -> None:
    score = score_module()
    args = argparse.Namespace(data_dir=tiny, split="val", preds=tiny / "absent.json", per_episode=None, allow_missing=False, by_floor=False)
    with pytest.raises(NavqInputError, match="absent.json: file not found"):
        score.run(args)
    args.preds = _preds(tiny, GOOD)
    result = score.run(args)
    assert result["command"] == "score" and result["n"] == 2 and result["sr"] == 50.0


@needs_reverie
def test_by_floor_counts_the_missing_episodes_of_each_floor(official: OfficialStyleScorer, navq, tmp_path: Path) -> None:
    """--allow-missing --by-floor: each slice counts the episodes of its floor that have no prediction,
    and the slices' missing add up to the top table's."""
    preds = make_predictions(official, "mixed")
    path = tmp_path / "part.json"
    path.write_text(json.dumps(preds[: len(preds) // 2]))
    code, out, err = navq("--data-dir", str(REVERIE), "--split", SPLIT, "--preds", str(path), "--by-floor", "--allow-missing")
    assert code == 0, err
    got = summary(out)
    assert got["missing"] > 0 and sum(m["missing"] for m in got["by_floor"].values()) == got["missing"]
    assert all(m["missing"] > 0 for m in got["by_floor"].values())
