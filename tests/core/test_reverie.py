"""Datasets: the REVERIE reader (synthetic folders + the real data when present), SOON
jsonl annotations and DUET's HDF5 features."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import h5py
import numpy as np
import pytest

from navq_core.constants import NUM_VIEWS, SOON_SUCCESS_RADIUS_M
from navq_core.data import EMPTY_VIEW_TEXT, ReverieDataset, load_soon, load_soon_episodes
from navq_core.observations.duet import ObjectFeatureStore, ViewFeatureStore, attach_duet
from navq_core.errors import NavqInputError

REVERIE = Path(__file__).resolve().parents[2].parent / "shared/data/reverie"
needs_reverie = pytest.mark.skipif(not REVERIE.exists(), reason=f"real REVERIE data not found at {REVERIE}")


# --------------------------------------------------------------------------- a tiny folder
def write_connectivity(root: Path, scan: str, nodes: dict[str, tuple[float, float, float]], edges, excluded=()) -> None:
    ids = list(nodes)
    entries = []
    for a in ids:
        x, y, z = nodes[a]
        entries.append({
            "image_id": a,
            "pose": [1, 0, 0, x, 0, 1, 0, y, 0, 0, 1, z, 0, 0, 0, 1],
            "included": a not in excluded,
            "unobstructed": [(a, b) in edges or (b, a) in edges for b in ids],
            "visible": [True] * len(ids),
            "height": 1.5,
        })
    (root / "connectivity").mkdir(parents=True, exist_ok=True)
    (root / "connectivity" / f"{scan}_connectivity.json").write_text(json.dumps(entries))


def write_bbox(root: Path, scan: str, vp: str, objects: dict) -> None:
    folder = root / "tasks/REVERIE/data/BBox"
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{scan}_{vp}.json").write_text(json.dumps({vp: objects}))


def write_split(root: Path, split: str, items: list) -> Path:
    folder = root / "tasks/REVERIE/data_v2"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"REVERIE_{split}.json"
    path.write_text(json.dumps(items))
    return path


def box(views: list[int], size: tuple[int, int] = (10, 10)) -> list:
    return [[0, 0, size[0], size[1]] for _ in views]


@pytest.fixture()
def tiny(tmp_path: Path) -> Path:
    nodes = {"v0": (0, 0, 0), "v1": (2, 0, 0), "v2": (2, 2, 0), "v3": (9, 9, 0), "vx": (1, 1, 0)}
    write_connectivity(tmp_path, "scanA", nodes, {("v0", "v1"), ("v1", "v2"), ("v0", "vx")}, excluded={"vx"})
    write_connectivity(tmp_path, "scanB", {"b0": (0, 0, 0), "b1": (1, 0, 0)}, {("b0", "b1")})
    write_bbox(tmp_path, "scanA", "v2", {
        "7": {"name": "dining#chair", "visible_pos": [0, 11, 12], "bbox2d": [[0, 0, 10, 10], [5, 5, 64, 48], [1, 1, 2, 2]]},
        "8": {"name": "dining#chair", "visible_pos": [0], "bbox2d": box([0])},
        "10": {"name": "table", "visible_pos": [0, 1], "bbox2d": box([0, 1])},
        "9": {"name": "lamp", "visible_pos": [], "bbox2d": []},
    })
    write_bbox(tmp_path, "scanA", "v1", {"7": {"name": "dining#chair", "visible_pos": [5], "bbox2d": box([5])}})
    write_split(tmp_path, "val", [
        {"id": "1_7", "path_id": 1, "objId": 7, "scan": "scanA", "path": ["v0", "v1", "v2"], "heading": 1.5,
         "instructions": ["go to the chair", "find the dining chair"]},
        {"id": "2_9", "path_id": 2, "objId": 9, "scan": "scanA", "path": ["v1", "v0"], "heading": 0.0,
         "instructions": ["lamp"]},
    ])
    write_split(tmp_path, "test", [
        {"id": "3", "path_id": 3, "scan": "scanB", "path": ["b0"], "heading": 0.5, "instructions": ["somewhere"]},
    ])
    return tmp_path


def test_splits_and_episodes(tiny: Path) -> None:
    ds = ReverieDataset(tiny)
    assert ds.splits() == ["test", "val"]
    eps = ds.episodes("val")
    assert [e.instr_id for e in eps] == ["1_7_0", "1_7_1", "2_9_0"]
    e = eps[1]
    assert (e.scan, e.start, e.path, e.heading) == ("scanA", "v0", ("v0", "v1", "v2"), 1.5)
    assert e.instruction == "find the dining chair"
    assert e.target_obj_id == "7" and e.goal_viewpoints == {"v1", "v2"} and e.success_radius is None
    assert eps[2].goal_viewpoints == frozenset()  # object 9 is listed but never visible
    assert ds.has_ground_truth("val")
    (t,) = ds.episodes("test")
    assert (t.instr_id, t.path, t.target_obj_id, t.goal_viewpoints) == ("3_0", ("b0",), None, frozenset())
    assert not ds.has_ground_truth("test")
    assert [e.instr_id for e in ds.episodes("val", scans={"scanB"})] == []


def test_scene_text_observations(tiny: Path) -> None:
    scene = ReverieDataset(tiny).scene("scanA")
    assert "vx" not in scene.graph and scene.graph.has_edge("v0", "v1")
    obs = scene.observation("v2")
    assert len(obs.view_texts) == NUM_VIEWS
    assert obs.view_texts[0] == "dining chair, table"  # '#' -> space, duplicates dropped, file order
    assert obs.view_texts[1] == "table" and obs.view_texts[11] == obs.view_texts[12] == "dining chair"
    assert obs.view_texts[2] == EMPTY_VIEW_TEXT
    assert [o.obj_id for o in obs.objects] == ["7", "8", "10"]  # the never-visible lamp is dropped
    chair = obs.objects[0]
    assert chair.view_indices == (0, 11, 12)
    # circular mean of headings 0, 330, 0 degrees; mean of elevations -30, -30, 0 degrees
    expected = math.atan2(-0.5, 2 + math.cos(math.radians(30))) % (2 * math.pi)
    assert chair.heading == pytest.approx(expected) and math.degrees(chair.heading) == pytest.approx(350.1, abs=0.1)
    assert chair.elevation == pytest.approx(math.radians(-20))
    assert chair.size == pytest.approx(64 * 48 / (640 * 480))
    empty = scene.observation("v0")  # no BBox file
    assert empty.view_texts == (EMPTY_VIEW_TEXT,) * NUM_VIEWS and empty.objects == ()
    assert scene.observation("v2") is obs  # cached
    assert ReverieDataset(tiny).scene("scanA").node_texts("v1")[5] == "dining chair"


def test_only_needed_scans_are_read(tiny: Path) -> None:
    write_bbox(tiny, "scanB", "b1", {})
    (tiny / "tasks/REVERIE/data/BBox/scanB_b1.json").write_text("{ not json")
    ds = ReverieDataset(tiny)
    assert len(ds.episodes("val")) == 3  # scanA only: the broken scanB file is never opened
    with pytest.raises(NavqInputError, match="scanB_b1.json"):
        ds.goal_viewpoints("scanB", 1)


@pytest.mark.parametrize(
    "item, match",
    [
        ({"id": "1_7", "objId": 7, "scan": "nope", "path": ["v0"], "heading": 0, "instructions": ["x"]}, "no connectivity file"),
        ({"id": "1_7", "objId": 7, "scan": "scanA", "path": ["v0", "zz"], "heading": 0, "instructions": ["x"]}, r"\['zz'\]"),
        ({"id": "1_7", "objId": 7, "scan": "scanA", "path": ["v0", "vx"], "heading": 0, "instructions": ["x"]}, "vx"),
        ({"id": "1_7", "objId": 7, "scan": "scanA", "heading": 0, "instructions": ["x"]}, "missing field 'path'"),
        ({"id": "1_7", "objId": 7, "scan": "scanA", "path": [], "heading": 0, "instructions": ["x"]}, "'path' must be"),
        ({"id": "1_7", "objId": 7, "scan": "scanA", "path": ["v0"], "heading": "N", "instructions": ["x"]}, "'heading'"),
        ({"id": "1_7", "objId": [7], "scan": "scanA", "path": ["v0"], "heading": 0, "instructions": ["x"]}, "'objId'"),
        ("not an object", "item 0: expected an object"),
    ],
)
def test_bad_split_items(tiny: Path, item, match: str) -> None:
    path = write_split(tiny, "bad", [item])
    with pytest.raises(NavqInputError, match=match) as err:
        ReverieDataset(tiny).episodes("bad")
    assert str(path) in str(err.value)


def test_bad_files(tiny: Path, tmp_path_factory: pytest.TempPathFactory) -> None:
    with pytest.raises(NavqInputError, match="not found$"):
        ReverieDataset(tiny / "absent")  # an absolute path: no note on the current directory
    with pytest.raises(NavqInputError, match=r"no split 'nope' \(available: test, val\)"):
        ReverieDataset(tiny).episodes("nope")
    path = write_split(tiny, "broken", [])
    path.write_text("[{")
    with pytest.raises(NavqInputError, match="not valid JSON") as err:
        ReverieDataset(tiny).episodes("broken")
    assert str(path) in str(err.value)
    write_bbox(tiny, "scanA", "v0", {"3": {"name": "x", "visible_pos": [40], "bbox2d": box([40])}})
    ds = ReverieDataset(tiny)
    ds.episodes("val")  # the goal index only needs visible_pos lists
    with pytest.raises(NavqInputError, match=r"scanA_v0.json: viewpoint v0, object 3: 'visible_pos'"):
        ds.scene("scanA").observation("v0")
    empty = tmp_path_factory.mktemp("empty")
    assert ReverieDataset(empty).splits() == []


def test_a_relative_data_folder_names_the_directory_it_was_looked_for_in(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)  # as a user who runs a repository config (data_dir: ../shared/data/reverie) from their own folder
    with pytest.raises(NavqInputError, match=rf"^\.\./shared/data/reverie: .*current directory, {re.escape(str(tmp_path))}\)$"):
        ReverieDataset("../shared/data/reverie")


# --------------------------------------------------------------------------- the real data
@pytest.fixture(scope="module")
def reverie() -> ReverieDataset:
    return ReverieDataset(REVERIE)


@needs_reverie
@pytest.mark.parametrize("split, paths, instructions", [("train", 4071, 10290), ("val_seen", 501, 1384)])
def test_real_counts_and_goals(reverie: ReverieDataset, split: str, paths: int, instructions: int) -> None:
    eps = reverie.episodes(split)
    assert len(eps) == instructions
    assert len({e.instr_id for e in eps}) == instructions
    assert len({e.instr_id.rsplit("_", 1)[0] for e in eps}) == paths
    assert all(e.goal_viewpoints for e in eps)
    # Measured: 99.30% of train and 99.49% of val_seen episodes end at a goal viewpoint
    # (the others end next to the object, beyond the BBox's 3 m).
    in_goal = sum(e.path[-1] in e.goal_viewpoints for e in eps) / len(eps)
    assert in_goal > 0.98
    assert reverie.has_ground_truth(split)


@needs_reverie
def test_real_scene(reverie: ReverieDataset) -> None:
    ep = reverie.episodes("val_seen")[0]
    scene = reverie.scene(ep.scan)
    goal = sorted(ep.goal_viewpoints)[0]
    obs = scene.observation(goal)
    target = [o for o in obs.objects if o.obj_id == ep.target_obj_id]
    assert len(target) == 1 and target[0].view_indices and 0 < target[0].size <= 1
    assert 0 <= target[0].heading < 2 * math.pi and abs(target[0].elevation) <= math.radians(30)
    assert target[0].name in " ".join(obs.view_texts[k] for k in target[0].view_indices)
    assert all(len(scene.node_texts(v)) == NUM_VIEWS for v in ep.path)


# --------------------------------------------------------------------------- SOON
def soon_record(path_id, path, bboxes=None, **extra) -> dict:
    rec = {
        "path_id": path_id,
        "scan": "scanA",
        "path": path,
        "instructions": [
            {"full": "find the red chair in the kitchen", "attr": "red", "relation": "near the table",
             "region": "kitchen", "nb_region": "hall"},
            {"full": "the chair", "attr": ["red", "wooden"], "relation": "", "region": "", "nb_region": ""},
        ],
        **extra,
    }
    if bboxes is not None:
        rec["bboxes"] = bboxes
    return rec


def soon_bbox(vp: str, heading: float = 1.0, elevation: float = -0.1) -> dict:
    corner = {"heading": heading, "elevation": elevation}
    return {"image_id": vp, "obj_name": "chair", "target": {"center": corner, "left_top": corner, "right_bottom": corner}}


def test_soon(tiny: Path) -> None:
    path = tiny / "soon.jsonl"
    lines = [
        soon_record(5, ["v0", "v1"], [soon_bbox("v1"), soon_bbox("v2", 2.0)]),
        soon_record("p6", ["v1", "v2"], heading=0.25),
    ]
    path.write_text("\n".join(json.dumps(r) for r in lines) + "\n\n")
    items = load_soon(path, graph_of=ReverieDataset(tiny).graph)
    assert [s.episode.instr_id for s in items] == ["5_0", "5_1", "p6_0", "p6_1"]
    first = items[0]
    assert first.episode.success_radius == SOON_SUCCESS_RADIUS_M == 3.0
    assert first.episode.goal_viewpoints == {"v1", "v2"} and first.episode.target_obj_id is None
    assert first.episode.instruction == "find the red chair in the kitchen" and first.instruction.region == "kitchen"
    assert items[1].instruction.attr == "red, wooden"
    targets = [(t.image_id, t.heading, t.elevation, t.obj_name) for t in first.targets]
    assert targets == [("v1", 1.0, -0.1, "chair"), ("v2", 2.0, -0.1, "chair")]
    assert items[2].episode.goal_viewpoints == {"v2"} and items[2].episode.heading == 0.25  # no bboxes: the path end
    dict_form = tiny / "soon_dict.jsonl"
    dict_form.write_text(json.dumps(soon_record(7, ["v0"], {"v0": {"target": soon_bbox("v0")["target"]}})))
    assert load_soon_episodes(dict_form)[0].goal_viewpoints == {"v0"}


@pytest.mark.parametrize(
    "text, match",
    [
        ('{"path_id": 1}\n', "line 1: missing field 'scan'"),
        ('\n{"path_id": 1, \n', "line 2: not valid JSON"),
        (json.dumps(soon_record(1, ["v0", "nowhere"])), r"viewpoints \['nowhere'\] are not in scan"),
        (json.dumps(soon_record(1, ["v0"], [{"image_id": "v0", "target": {}}])), "target.center"),
        (json.dumps(soon_record(1, ["v0"], [soon_bbox("v0")])) + "\n" + json.dumps(soon_record(1, ["v0"])),
         "duplicate instruction ids"),
    ],
)
def test_soon_errors(tiny: Path, text: str, match: str) -> None:
    path = tiny / "bad.jsonl"
    path.write_text(text)
    with pytest.raises(NavqInputError, match=match) as err:
        load_soon(path, graph_of=ReverieDataset(tiny).graph)
    assert str(path) in str(err.value)


# --------------------------------------------------------------------------- DUET features
def test_view_features(tiny: Path) -> None:
    path = tiny / "views.hdf5"
    rng = np.random.default_rng(0)
    feats = rng.normal(size=(36, 768 + 1000)).astype(np.float16)
    with h5py.File(path, "w") as f:
        f["scanA_v0"] = feats
        f["scanA_v1"] = np.full((36, 768), np.nan, np.float32)
        f["scanA_v2"] = np.zeros((12, 768), np.float32)
    with ViewFeatureStore(path, feat_dim=768) as views:
        got = views.get("scanA", "v0")
        assert got.shape == (36, 768) and got.dtype == np.float32
        np.testing.assert_array_equal(got, feats[:, :768].astype(np.float32))
        assert ViewFeatureStore(path).get("scanA", "v0").shape == (36, 1768)
        with pytest.raises(NavqInputError, match="'scanA_v1': view features contain NaN") as err:
            views.get("scanA", "v1")
        assert str(path) in str(err.value)
        with pytest.raises(NavqInputError, match=r"'scanA_v2': expected shape \(36, D\), got \(12, 768\)"):
            views.get("scanA", "v2")
        with pytest.raises(NavqInputError, match="no features for key 'scanA_zz'"):
            views.get("scanA", "zz")
        with pytest.raises(NavqInputError, match="fewer than feat_dim=2048"):
            ViewFeatureStore(path, feat_dim=2048).get("scanA", "v0")
        no_objects = tiny / "no_objects.hdf5"
        h5py.File(no_objects, "w").close()  # a viewpoint without a key has no objects, as in DUET
        with ObjectFeatureStore(no_objects, feat_dim=768) as objects:
            scene = attach_duet(ReverieDataset(tiny).scene("scanA"), views, objects)
            obs = scene.observation("v0")
        np.testing.assert_array_equal(obs.view_features, got)
        assert obs.view_texts == (EMPTY_VIEW_TEXT,) * NUM_VIEWS and obs.objects == () and obs.object_features.shape == (0, 768)
    not_h5 = tiny / "not.hdf5"
    not_h5.write_text("hello")
    with pytest.raises(NavqInputError, match="not a readable HDF5 file"):
        ViewFeatureStore(not_h5).get("scanA", "v0")
    with pytest.raises(NavqInputError, match="feature file not found"):
        ViewFeatureStore(tiny / "absent.hdf5")


def test_object_features(tiny: Path) -> None:
    path = tiny / "objs.hdf5"
    with h5py.File(path, "w") as f:
        ds = f.create_dataset("scanA_v2", data=np.ones((2, 768 + 1000), np.float32))
        ds.attrs["directions"] = np.array([[0.5, -0.2], [3.0, 0.4]])
        ds.attrs["sizes"] = np.array([[64, 48], [640, 480]])
        ds.attrs["obj_ids"] = np.array([7, 10])
        bad = f.create_dataset("scanA_v1", data=np.ones((2, 768), np.float32))
        bad.attrs["directions"] = np.zeros((3, 2))
        bad.attrs["sizes"] = np.zeros((2, 2))
        bad.attrs["obj_ids"] = np.array([1, 2])
    with ObjectFeatureStore(path, feat_dim=768) as objs:
        got = objs.get("scanA", "v2")
        assert len(got) == 2 and got.features.shape == (2, 768) and got.obj_ids == ("7", "10")
        chair, table = got.scene_objects({"7": "dining chair"})
        assert (chair.name, table.name) == ("dining chair", "")
        assert chair.heading == pytest.approx(0.5) and chair.size == pytest.approx(0.01) and table.size == pytest.approx(1.0)
        assert chair.view_indices == (12 + 1,) and table.view_indices == (24 + 6,)  # nearest view centres
        assert len(objs.get("scanA", "v0")) == 0  # no key: no objects, as in DUET
        with pytest.raises(NavqInputError, match=r"'scanA_v1': attribute 'directions' must have shape \(2, 2\)") as err:
            objs.get("scanA", "v1")
        assert str(path) in str(err.value)
