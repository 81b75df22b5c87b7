"""scripts/room_probe.py: the room-word ceiling probe's pieces (its full run reads the shared scans, ~1 min)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import torch

from navq_core.types import NodeObservation, SceneObject

REPO = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("room_probe", REPO / "scripts" / "room_probe.py")  # scripts/: no package
room_probe = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(room_probe)


def _obs(*objs: tuple[str, float]) -> NodeObservation:
    objects = tuple(SceneObject(str(i), name, (0,), 0.0, 0.0, distance=d) for i, (name, d) in enumerate(objs))
    return NodeObservation("vp", ("nothing",) * 36, objects)


def test_tokens_bin_names_by_distance_and_keep_each_once() -> None:
    obs = _obs(("Bed", 1.0), ("bed", 1.5), ("sofa", 3.0), ("sink", 7.5))
    assert room_probe.tokens(obs, binned=False) == ["bed", "sink", "sofa"]
    assert room_probe.tokens(obs, binned=True) == ["far:sink", "mid:sofa", "near:bed"]


def test_fit_learns_a_separable_rule() -> None:
    x = torch.eye(4).repeat(8, 1)  # token k alone -> class k % 2
    y = torch.arange(4).repeat(8) % 2
    model = room_probe.fit(x, y, classes=3, seed=0)
    assert torch.equal(model(x).argmax(-1), y)


def test_names_room_matches_whole_words_of_the_region_names() -> None:
    assert room_probe.names_room("Go to the bathroom on level 2 and clean the sink", "a")
    assert room_probe.names_room("walk into the Dining Room and take the chair", "d")
    assert not room_probe.names_room("go to the bedroom", "a")
    assert not room_probe.names_room("the hallways", "h")  # whole words only
