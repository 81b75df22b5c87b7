"""The observation models: ``sightline`` (what a camera sees) against ``bbox`` (REVERIE's 3 m),
on hand-made scans and on the real Matterport3D scans of ../shared when present."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from navq_core.constants import NUM_VIEWS
from navq_core.data import EMPTY_VIEW_TEXT, ReverieDataset
from navq_core.errors import NavqInputError
from navq_core.observations import BBOX, ObservationModel, parse_observations
from navq_core.observations.labels import Detection, labels_observation
from navq_core.observations.sightline import (
    FAR_GROUP_SEPARATOR, FAR_PHRASE, FOCAL_PX, IMAGE_HEIGHT, IMAGE_WIDTH, NEAR_RANGE_M, VIEW_AXES, box_ray, is_unclipped,
    least_squares_point, views_holding,
)

from tests.core.test_reverie import write_bbox, write_connectivity

SCAN = "scanA"


# --------------------------------------------------------------------------- geometry
def test_box_ray_through_the_image_centre_is_the_view_direction() -> None:
    for k in (0, 5, 13, 30):
        ray = box_ray(k, (IMAGE_WIDTH / 2 - 10, IMAGE_HEIGHT / 2 - 10, 20, 20))
        np.testing.assert_allclose(ray, VIEW_AXES[k][2], atol=1e-12)
    # view 1 (heading 30 deg, level): a box at the right edge looks atan(320 / f) further clockwise
    ray = box_ray(13, (IMAGE_WIDTH - 2, IMAGE_HEIGHT / 2 - 1, 2, 2))
    heading = math.atan2(ray[0], ray[1])
    assert heading == pytest.approx(math.radians(30) + math.atan((IMAGE_WIDTH / 2 - 1) / FOCAL_PX), abs=1e-9)


def test_views_holding_matches_brute_force_projection() -> None:
    rng = np.random.default_rng(0)
    for _ in range(200):
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        want = []
        for k in range(NUM_VIEWS):
            right, up, fwd = VIEW_AXES[k]
            z = d @ fwd
            if z > 0:
                u, v = IMAGE_WIDTH / 2 + FOCAL_PX * (d @ right) / z, IMAGE_HEIGHT / 2 - FOCAL_PX * (d @ up) / z
                if 0 < u < IMAGE_WIDTH and 0 < v < IMAGE_HEIGHT:
                    want.append(k)
        assert views_holding(d) == tuple(want)


def test_least_squares_point_recovers_a_point_seen_from_several_cameras() -> None:
    rng = np.random.default_rng(1)
    for _ in range(50):
        p = rng.uniform(-5, 5, size=3)
        origins = rng.uniform(-5, 5, size=(3, 3))
        dirs = (p - origins) / np.linalg.norm(p - origins, axis=1, keepdims=True)
        np.testing.assert_allclose(least_squares_point(origins, dirs), p, atol=1e-8)
    # parallel rays: no depth
    assert least_squares_point(np.array([[0.0, 0, 0], [1.0, 0, 0]]), np.array([[0.0, 1, 0], [0.0, 1, 0]])) is None
    # a point behind one camera is refused
    assert least_squares_point(np.array([[0.0, 0, 0], [2.0, 0, 0]]), np.array([[0.0, -1, 0], [-0.6, 0.8, 0]])) is None


def test_clipped_boxes() -> None:
    assert is_unclipped((100, 100, 50, 50))
    assert not is_unclipped((0, 100, 50, 50)) and not is_unclipped((100, 100, 540, 50)) and not is_unclipped((100, 400, 50, 80))


# --------------------------------------------------------------------------- the spec
def test_observation_model_specs() -> None:
    assert parse_observations(None).name == BBOX == parse_observations("bbox").name
    assert parse_observations("sightline").name == "sightline:8"
    assert parse_observations("sightline:6.5").sight_range_m == 6.5
    assert parse_observations("sightline:10m").name == "sightline:10"
    assert parse_observations(ObservationModel("sightline", 6)).name == "sightline:6"
    words = parse_observations("sightline:6:distance-words")
    assert words.distance_words and words.sight_range_m == 6 and parse_observations(words.name) == words
    assert parse_observations("sightline::distance-words").name == "sightline:8:distance-words"
    assert parse_observations("sightline:8").name != parse_observations("sightline:8:distance-words").name  # another space
    for bad in ("camera", "bbox:3", "sightline:far", "sightline:0", "sightline:-2", "sightline:nan", "sightline:500",
                "sightline:8:far", "bbox:distance-words", "sightline:8:distance-words:x"):
        with pytest.raises(NavqInputError, match="observations"):
            parse_observations(bad)


# --------------------------------------------------------------------------- a hand-made scan
def _box_at(view: int, heading: float, elevation: float, half: float = 10.0) -> list[float]:
    """The pixel box of half-size ``half`` around a world direction in view ``view``."""
    d = np.array([math.sin(heading) * math.cos(elevation), math.cos(heading) * math.cos(elevation), math.sin(elevation)])
    right, up, fwd = VIEW_AXES[view]
    u = IMAGE_WIDTH / 2 + FOCAL_PX * (d @ right) / (d @ fwd)
    v = IMAGE_HEIGHT / 2 - FOCAL_PX * (d @ up) / (d @ fwd)
    return [u - half, v - half, 2 * half, 2 * half]


def _entry(name: str, cam: np.ndarray, p: np.ndarray, views: list[int]) -> dict:
    off = p - cam
    h = math.atan2(off[0], off[1])
    e = math.atan2(off[2], math.hypot(off[0], off[1]))
    return {"name": name, "visible_pos": views, "bbox2d": [_box_at(k, h, e) for k in views]}


@pytest.fixture()
def hand_scan(tmp_path: Path) -> Path:
    """Three viewpoints on a line, 4 m apart: a and b see each other, c sees nobody.
    A sink 1 m north of a (annotated at a and b: triangulated), a lamp only at b, a bed only at c."""
    nodes = {"a": (0.0, 0.0, 1.5), "b": (4.0, 0.0, 1.5), "c": (20.0, 0.0, 1.5)}
    write_connectivity(tmp_path, SCAN, nodes, {("a", "b"), ("b", "c")})
    path = tmp_path / "connectivity" / f"{SCAN}_connectivity.json"
    data = json.loads(path.read_text())
    for entry in data:  # a <-> b in sight; c sees nobody
        entry["visible"] = [entry["image_id"] in "ab" and other in "ab" and other != entry["image_id"] for other in nodes]
    path.write_text(json.dumps(data))
    cam = {k: np.array(v) for k, v in nodes.items()}
    sink = np.array([0.0, 1.0, 1.0])
    lamp = np.array([6.0, 0.5, 2.0])
    write_bbox(tmp_path, SCAN, "a", {"1": _entry("sink", cam["a"], sink, [12])})
    write_bbox(tmp_path, SCAN, "b", {"1": _entry("sink", cam["b"], sink, [21, 22]), "2": _entry("table#lamp", cam["b"], lamp, [15])})
    write_bbox(tmp_path, SCAN, "c", {"3": {"name": "bed", "visible_pos": [4], "bbox2d": [[0, 0, 640, 480]]}})
    return tmp_path


def test_sightline_on_a_hand_made_scan(hand_scan: Path) -> None:
    ds = ReverieDataset(hand_scan, "sightline:8")
    model = ds.sightline(SCAN)
    sink = model.objects["1"]
    assert sink.triangulated and np.allclose(sink.position, [0.0, 1.0, 1.0], atol=0.05)
    assert not model.objects["2"].triangulated  # one annotating viewpoint: the fallback along its ray
    at_a = ds.observation(SCAN, "a")
    assert [o.obj_id for o in at_a.objects] == ["1", "2"]  # its own sink, then the lamp annotated at b
    lamp = at_a.objects[1]
    assert lamp.name == "table lamp" and lamp.view_indices == views_holding(
        (model.objects["2"].position - np.array([0, 0, 1.5])) / np.linalg.norm(model.objects["2"].position - np.array([0, 0, 1.5])))
    for k in lamp.view_indices:
        assert "table lamp" in at_a.view_texts[k]
    assert at_a.view_texts[12].split(", ")[0] == "sink"
    assert at_a.objects[0].distance == pytest.approx(math.dist((0, 1, 1), (0, 0, 1.5)), abs=0.05)
    assert lamp.distance == pytest.approx(float(np.linalg.norm(model.objects["2"].position - np.array([0, 0, 1.5]))))
    # c sees nobody: exactly its own objects, as bbox shows them (bbox knows no distances)
    at_c, bbox_c = ds.observation(SCAN, "c"), ReverieDataset(hand_scan).observation(SCAN, "c")
    assert at_c.view_texts == bbox_c.view_texts and at_c.description == bbox_c.description
    assert [dataclasses.replace(o, distance=0.0) for o in at_c.objects] == list(bbox_c.objects)
    # out of range: at 1 m a sees only its own sink
    short = ReverieDataset(hand_scan, "sightline:1")
    assert [o.obj_id for o in short.observation(SCAN, "a").objects] == ["1"]
    assert short.observation(SCAN, "a").view_texts == ReverieDataset(hand_scan).observation(SCAN, "a").view_texts


def test_distance_words_on_a_hand_made_scan(hand_scan: Path) -> None:
    """The lamp is ~5.6 m from a (far: after "across the room") and 1.6 m from b (near), the sink 1.1 m
    from a and 4.2 m from b; the objects and every view's set of names stay those of plain sightline."""
    plain, words = ReverieDataset(hand_scan, "sightline:8"), ReverieDataset(hand_scan, "sightline:8:distance-words")
    at_a, at_b = words.observation(SCAN, "a"), words.observation(SCAN, "b")
    lamp_views = next(o for o in at_a.objects if o.obj_id == "2").view_indices
    assert next(o for o in at_a.objects if o.obj_id == "2").distance > NEAR_RANGE_M
    for k in lamp_views:
        assert at_a.view_texts[k].endswith(f"{FAR_PHRASE}: table lamp"), at_a.view_texts[k]
    assert at_a.view_texts[12].startswith("sink")  # near names first, without a word
    assert at_b.view_texts[15] == "table lamp"  # b's own lamp, near
    assert at_b.view_texts[21] == at_b.view_texts[22] == f"{FAR_PHRASE}: sink"  # b's own sink, far
    for vp in "abc":
        p, w = plain.observation(SCAN, vp), words.observation(SCAN, vp)
        assert p.objects == w.objects
        for tp, tw in zip(p.view_texts, w.view_texts):
            flat = tw.replace(f"{FAR_PHRASE}: ", "").replace(FAR_GROUP_SEPARATOR, ", ")
            assert set(flat.split(", ")) == set(tp.split(", ")), (vp, tp, tw)
    with pytest.raises(NavqInputError, match="sightline option"):
        ObservationModel(BBOX, distance_words=True)


def test_sightline_names_the_file_at_fault(hand_scan: Path) -> None:
    path = hand_scan / "connectivity" / f"{SCAN}_connectivity.json"
    data = json.loads(path.read_text())
    del data[1]["visible"]
    path.write_text(json.dumps(data))
    with pytest.raises(NavqInputError, match=r"scanA_connectivity.json: entry 1: missing field 'visible'"):
        ReverieDataset(hand_scan, "sightline").observation(SCAN, "a")
    data[1]["visible"] = [True]
    path.write_text(json.dumps(data))
    with pytest.raises(NavqInputError, match=r"scanA_connectivity.json: entry 1 \(b\): 'visible' must have one flag per entry"):
        ReverieDataset(hand_scan, "sightline").observation(SCAN, "a")
    path.write_text("{ not json")
    with pytest.raises(NavqInputError, match=r"scanA_connectivity.json: not valid JSON"):
        ReverieDataset(hand_scan, "sightline").observation(SCAN, "a")


def test_sightline_names_a_garbled_bbox_file(hand_scan: Path) -> None:
    bad = hand_scan / "tasks/REVERIE/data/BBox" / f"{SCAN}_b.json"
    bad.write_text(json.dumps({"b": {"2": {"name": "lamp", "visible_pos": [3], "bbox2d": [[1, 2, 3]]}}}))
    with pytest.raises(NavqInputError, match=r"scanA_b.json: viewpoint b, object 2: each 'bbox2d' box must be 4 numbers"):
        ReverieDataset(hand_scan, "sightline").observation(SCAN, "a")


# --------------------------------------------------------------------------- the real scans
REAL_SCANS = ("17DRP5sb8fy", "8WUmhLawc2A", "VzqfbhrpDEA")  # three train scans of ../shared
REPROJECTION_SHARE_MIN = 0.9  # measured 0.955 over the 64 shared scans (docs/ablation_reverie_sightline)


def test_triangulated_positions_reproject_into_their_boxes(reverie_dir: Path) -> None:
    ds = ReverieDataset(reverie_dir, "sightline")
    inside = total = 0
    for scan in REAL_SCANS:
        model = ds.sightline(scan)
        for obj in model.objects.values():
            if not obj.triangulated:
                continue
            for vp in obj.annotated_at:
                for b in ds.bbox_objects(scan, vp):
                    if b.obj_id != obj.obj_id:
                        continue
                    for k, (x, y, w, h) in zip(b.view_indices, b.boxes):
                        if not is_unclipped((x, y, w, h)):
                            continue
                        right, up, fwd = VIEW_AXES[k]
                        d = obj.position - model.cameras[vp]
                        total += 1
                        if d @ fwd > 0:
                            u = IMAGE_WIDTH / 2 + FOCAL_PX * (d @ right) / (d @ fwd)
                            v = IMAGE_HEIGHT / 2 - FOCAL_PX * (d @ up) / (d @ fwd)
                            inside += x <= u <= x + w and y <= v <= y + h
    assert total > 200
    assert inside / total >= REPROJECTION_SHARE_MIN


def test_bbox_is_inside_sightline_view_by_view(reverie_dir: Path) -> None:
    bbox, sight, far = ReverieDataset(reverie_dir), ReverieDataset(reverie_dir, "sightline:6"), ReverieDataset(reverie_dir, "sightline:10")
    more = 0
    for scan in REAL_SCANS:
        for vp in bbox.graph(scan).ids:
            a, b, c = bbox.observation(scan, vp), sight.observation(scan, vp), far.observation(scan, vp)
            assert {o.obj_id for o in a.objects} <= {o.obj_id for o in b.objects} <= {o.obj_id for o in c.objects}
            assert [o.obj_id for o in b.objects[: len(a.objects)]] == [o.obj_id for o in a.objects]  # own objects first
            for k in range(NUM_VIEWS):
                names = lambda t: set() if t == EMPTY_VIEW_TEXT else set(t.split(", "))  # noqa: E731
                assert names(a.view_texts[k]) <= names(b.view_texts[k]) <= names(c.view_texts[k]), (scan, vp, k)
            more += len(b.objects) > len(a.objects)
    assert more > 0


def test_sightline_is_deterministic(reverie_dir: Path) -> None:
    one, two = ReverieDataset(reverie_dir, "sightline"), ReverieDataset(reverie_dir, "sightline")
    scan = REAL_SCANS[0]
    for vp in reversed(one.graph(scan).ids):  # another order of first use
        assert one.observation(scan, vp) == two.observation(scan, vp)


def test_goals_stay_reverie_s(reverie_dir: Path) -> None:
    bbox, sight = ReverieDataset(reverie_dir), ReverieDataset(reverie_dir, "sightline")
    eps_a, eps_b = bbox.episodes("val_seen")[:200], sight.episodes("val_seen")[:200]
    assert [(e.goal_viewpoints, e.target_obj_id) for e in eps_a] == [(e.goal_viewpoints, e.target_obj_id) for e in eps_b]


# --------------------------------------------------------------------------- the robot path
def _ideal_detections(obs) -> dict[int, list[Detection]]:
    """What a detector reporting exactly a sightline viewpoint's objects publishes, view by view."""
    views: dict[int, list[Detection]] = {}
    for o in obs.objects:
        for k in o.view_indices:
            views.setdefault(k, []).append(Detection(o.obj_id, o.name, (), 1.0, o.heading, o.elevation, o.distance, o.size))
    return views


@pytest.mark.parametrize("spec", ["sightline:8", "sightline:8:distance-words"])
def test_the_labels_bridge_writes_a_sightline_agent_s_texts(reverie_dir: Path, spec: str) -> None:
    """An ideal detector's labels through labels_observation (map_bridge_node's path) give exactly the
    simulator's sightline view texts at every viewpoint of a real scan, with and without the distance words."""
    model = parse_observations(spec)
    ds = ReverieDataset(reverie_dir, model)
    scan = REAL_SCANS[0]
    for vp in ds.graph(scan).ids:
        ref = ds.observation(scan, vp)
        got = labels_observation(vp, _ideal_detections(ref), observations=model)
        assert got.view_texts == ref.view_texts, (scan, vp)
        assert {o.obj_id for o in got.objects} == {o.obj_id for o in ref.objects}


def test_labels_without_depth_come_last_and_never_get_the_distance_word() -> None:
    words = parse_observations("sightline:8:distance-words")
    dets = {0: [Detection("1", "sofa", ("red",), 0.9, distance=5.0), Detection("2", "lamp", score=0.8, distance=0.0),
                Detection("3", "sink", score=0.7, distance=1.0)]}
    obs = labels_observation("n", dets, observations=words)
    assert obs.view_texts[0] == f"sink, lamp{FAR_GROUP_SEPARATOR}{FAR_PHRASE}: sofa"  # bare labels: no attributes
    assert obs.view_texts[1] == EMPTY_VIEW_TEXT  # not the synthetic houses' floor cue
    assert labels_observation("n", dets, observations=parse_observations("sightline:8")).view_texts[0] == "sink, sofa, lamp"
    assert labels_observation("n", dets).view_texts[0] == "a sink, a red sofa, a lamp"  # no model: the synthetic houses' texts
