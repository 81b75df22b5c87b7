"""Generated REVERIE-style instructions (navq_core/data/instructions.py, ``navq augment``)
on the real shared data: a few train scans, never the dev-unseen ones."""

from __future__ import annotations

import json
from pathlib import Path

import networkx as nx
import pytest
import yaml

from navq_core.cli import main
from navq_core.data.instructions import GENERATED_PATH_ID_OFFSET, AugmentConfig, InstructionGenerator, room_phrases, scan_levels, verb_it
from navq_core.data.rooms import load_room_labels
from navq_core.data.reverie import BBOX_DIR, CONNECTIVITY_DIR, SPLITS_DIR, ReverieDataset
from navq_core.errors import NavqInputError
from navq_core.train.agent_train import AgentDataConfig, AgentTrainConfig, make_pools, pretrain_pool
from navq_core.checkpoints import config_from_dict

REPO = Path(__file__).resolve().parents[2]
AGENT_CONFIG = REPO / "config" / "agent_reverie.yaml"
SCANS = ["17DRP5sb8fy", "1LXtFkjw3qL"]  # a one-floor and a three-floor train scan, neither a dev scan
DEV_SCANS = yaml.safe_load(AGENT_CONFIG.read_text())["data"]["dev_scans"]
CFG = AugmentConfig(seed=0, per_object=2)


@pytest.fixture(scope="module")
def ds(reverie_dir: Path) -> ReverieDataset:
    return ReverieDataset(reverie_dir)


@pytest.fixture(scope="module")
def gen(ds: ReverieDataset) -> InstructionGenerator:
    return InstructionGenerator(ds, load_room_labels(ds.root), exclude_scans=DEV_SCANS)


@pytest.fixture(scope="module")
def entries(gen: InstructionGenerator) -> list[dict]:
    return [p.entry for p in gen.generate(SCANS, CFG)]


def test_seeded_and_deterministic(gen: InstructionGenerator, entries: list[dict]) -> None:
    assert [p.entry for p in gen.generate(SCANS, CFG)] == entries
    other = [p.entry for p in gen.generate(SCANS, AugmentConfig(seed=1, per_object=2))]
    assert [e["instructions"] for e in other] != [e["instructions"] for e in entries]
    # a scan's entries do not depend on the other scans asked for (only the numbering does)
    alone = [p.entry for p in gen.generate(SCANS[1:], CFG)]
    strip = lambda es: [{k: v for k, v in e.items() if k not in ("id", "path_id")} for e in es]  # noqa: E731
    assert strip(alone) == strip([e for e in entries if e["scan"] == SCANS[1]])


def test_reverie_format_and_ids(entries: list[dict]) -> None:
    assert len(entries) > 100 and {e["scan"] for e in entries} == set(SCANS)
    for e in entries:
        assert set(e) == {"id", "path_id", "objId", "scan", "path", "heading", "instructions"}
        assert type(e["objId"]) is int and e["path_id"] >= GENERATED_PATH_ID_OFFSET
        assert e["id"] == f"{e['path_id']}_{e['objId']}"
        assert len(e["instructions"]) == CFG.instructions_per_path and all(isinstance(s, str) and s for s in e["instructions"])
    assert len({e["id"] for e in entries}) == len(entries)


def test_paths_are_shortest_and_end_where_the_object_is_seen(ds: ReverieDataset, entries: list[dict]) -> None:
    for e in entries:
        graph, path = ds.graph(e["scan"]), e["path"]
        goals = ds.goal_viewpoints(e["scan"], e["objId"])
        assert CFG.min_hops <= len(path) - 1 <= CFG.max_hops, e["id"]
        assert all(graph.has_edge(a, b) for a, b in zip(path, path[1:])), e["id"]
        length = sum(graph.edge_length(a, b) for a, b in zip(path, path[1:]))
        best = nx.shortest_path_length(graph.nx, path[0], path[-1], weight="length")
        assert length == pytest.approx(best, abs=1e-6), e["id"]
        assert path[-1] in goals and not goals.intersection(path[:-1]), e["id"]


def test_instructions_name_the_object_and_its_room(ds: ReverieDataset, entries: list[dict]) -> None:
    rooms = load_room_labels(ds.root)
    labelled = 0
    for e in entries:
        name = next(o.name for o in ds.bbox_objects(e["scan"], e["path"][-1]) if o.obj_id == str(e["objId"]))
        phrases = room_phrases(rooms[e["scan"]].get(e["path"][-1]))
        labelled += bool(phrases)
        for text in e["instructions"]:
            assert name in text.lower(), (name, text)
            if phrases:
                assert any(p in text.lower() for p in phrases), (phrases, text)
    assert labelled > len(entries) // 2


def test_floors_from_heights() -> None:
    one = {f"a{i}": 1.5 + 0.01 * i for i in range(10)}
    assert scan_levels(one).count == 1 and scan_levels(one).phrase_level("a0") is None
    two = {**one, **{f"b{i}": 4.5 + 0.01 * i for i in range(10)}, "stair1": 2.5, "stair2": 3.4}
    levels = scan_levels(two)
    assert levels.count == 2 and levels.of["a3"] == 0 and levels.of["b3"] == 1 and levels.of["stair1"] is None
    sunken = {**one, **{f"s{i}": 1.0 + 0.01 * i for i in range(6)}}  # a sunken room is the same floor
    assert scan_levels(sunken).count == 1
    assert (verb_it("dust"), verb_it("turn off"), verb_it("bring me")) == ("dust it", "turn it off", "bring it to me")


def test_excluded_scans_are_refused(gen: InstructionGenerator) -> None:
    with pytest.raises(NavqInputError, match="excluded"):
        gen.generate([SCANS[0], DEV_SCANS[0]], CFG)
    with pytest.raises(NavqInputError, match="excluded"):
        gen.targets(DEV_SCANS[1])


def test_command_never_generates_for_dev_scans(ds: ReverieDataset, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    train_scans = sorted({e.scan for e in ds.episodes("train")})
    others = [s for s in train_scans if s not in SCANS]  # every other scan excluded: only SCANS are left
    out = tmp_path / "aug.json"
    args = ["augment", "--data-dir", str(ds.root), "--exclude-scans-from", str(AGENT_CONFIG), "--out", str(out),
            "--instructions-per-path", "1"]
    assert main([*args, "--exclude-scans", *others]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    written = json.loads(out.read_text())
    assert {e["scan"] for e in written} == set(SCANS) and summary["scans"] == 2 and summary["pairs"] == len(written)
    assert summary["instructions"] == len(written) and summary["excluded_scans"] == len(set(others) | set(DEV_SCANS))
    # val_seen's target objects are held out
    held = {(e.scan, e.target_obj_id) for e in ds.episodes("val_seen")}
    assert not held.intersection((e["scan"], str(e["objId"])) for e in written)
    assert main([*args, "--scans", SCANS[0], DEV_SCANS[0]]) == 2
    assert "excluded" in capsys.readouterr().err


def _layout(ds: ReverieDataset, root: Path, split: str, entries: list[dict]) -> Path:
    """A REVERIE-layout folder: symlinks to the shared connectivity and BBox, one split file."""
    for sub in (CONNECTIVITY_DIR, BBOX_DIR):
        (root / sub).parent.mkdir(parents=True, exist_ok=True)
        (root / sub).symlink_to(ds.root / sub, target_is_directory=True)
    (root / SPLITS_DIR).mkdir(parents=True)
    (root / SPLITS_DIR / f"REVERIE_{split}.json").write_text(json.dumps(entries))
    return root


def test_loads_as_a_reverie_split(ds: ReverieDataset, entries: list[dict], tmp_path: Path) -> None:
    folder = ReverieDataset(_layout(ds, tmp_path, "aug", entries))
    episodes = folder.episodes("aug")
    assert len(episodes) == sum(len(e["instructions"]) for e in entries)
    assert all(ep.path[-1] in ep.goal_viewpoints and ep.target_obj_id is not None for ep in episodes)
    assert episodes[0].instr_id == f"{entries[0]['id']}_0"
    assert len(ds.episodes_from_file(tmp_path / SPLITS_DIR / "REVERIE_aug.json")) == len(episodes)


def _cfg(ds: ReverieDataset, files: tuple[str, ...]) -> AgentTrainConfig:
    data = AgentDataConfig(source="reverie", data_dir=str(ds.root), dev_scans=tuple(DEV_SCANS), train_scans=(SCANS[0],),
                           max_dev_episodes=2, extra_train_files=files)
    return AgentTrainConfig(data=data, encoder="hash")


def test_extra_train_files_join_stage_2s_pool_only(ds: ReverieDataset, entries: list[dict], tmp_path: Path) -> None:
    from navq_core.encoders import make_text_encoder

    aug = tmp_path / "aug.json"
    aug.write_text(json.dumps(entries))
    cfg = _cfg(ds, (str(aug),))
    encoder = make_text_encoder(cfg.encoder)
    train, _ = make_pools(cfg, encoder)
    pre = pretrain_pool(cfg, encoder, train)
    real = ds.episodes("train", scans={SCANS[0]})
    generated = [e for e in ds.episodes_from_file(aug) if e.scan == SCANS[0]]  # train_scans keeps SCANS[0] only
    assert [e.instr_id for e in train.episodes] == [e.instr_id for e in real]  # stage 3 fine-tunes on real episodes
    assert len(pre.episodes) == len(real) + len(generated) and generated  # stage 2: real + generated
    assert {e.instr_id for e in generated} <= {e.instr_id for e in pre.episodes}
    assert len(pre.tokens) == len(pre.episodes) and set(pre.scenes) == {SCANS[0]}
    assert pretrain_pool(_cfg(ds, ()), encoder, train) is train

    # a file with an episode on a dev scan is an error that names the file
    leak = tmp_path / "leak.json"
    dev_item = next(i for i in json.loads(ds.split_path("train").read_text()) if i["scan"] in DEV_SCANS)
    leak.write_text(json.dumps([*entries[:2], dev_item]))
    with pytest.raises(NavqInputError, match="leak.json.*dev scans"):
        pretrain_pool(_cfg(ds, (str(leak),)), encoder, train)


def test_old_data_configs_load_without_the_new_field() -> None:
    saved = {k: v for k, v in vars(AgentDataConfig()).items() if k not in AgentDataConfig.ADDED_LATER}
    assert config_from_dict(AgentDataConfig, saved, "old.pt").extra_train_files == ()
