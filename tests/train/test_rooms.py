"""The room-type task (issue #13 item 2): labels of the training scans only, the head, the loss,
the offline sampler's targets, and a REVERIE training run that uses them."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F
import yaml

from navq_core.constants import IGNORE_INDEX
from navq_core.data.rooms import NO_ROOM_CLASS, ROOM_CLASSES, ROOMS_FILE, RoomLabels, load_room_labels, room_class
from navq_core.encoders import HashTextEncoder
from navq_core.models.losses import room_loss, step_loss
from navq_core.models.navq import NavQConfig, NavQModel
from navq_core.synth import split_seeds
from navq_core.train.agent_data import synthetic_pool
from navq_core.train.agent_train import AgentDataConfig, AgentTrainConfig, room_labels
from navq_core.train.offline import OfflineSampler

REPO = Path(__file__).resolve().parents[2]
DEV_SCANS = tuple(yaml.safe_load((REPO / "config" / "agent_reverie.yaml").read_text())["data"]["dev_scans"])
SMALL = dict(hidden=32, n_head=2, text_layers=1, pano_layers=1, ge_layers=1, le_layers=1, fe_layers=1, future=False)


def test_the_classes_are_the_files_room_codes(reverie_dir: Path) -> None:
    codes = json.loads((reverie_dir / ROOMS_FILE).read_text())["labels"]
    assert set(ROOM_CLASSES) == set(codes) - NO_ROOM_CLASS and len(set(ROOM_CLASSES)) == len(ROOM_CLASSES)
    assert room_class("b") == ROOM_CLASSES.index("b") and room_class("Z") == room_class("-") == room_class(None) == IGNORE_INDEX


def test_training_never_reads_a_dev_scans_room_labels(reverie_dir: Path) -> None:
    """The split: the labels a training run gets hold every labelled scan but the config's dev scans."""
    data = AgentDataConfig(source="reverie", data_dir=str(reverie_dir), dev_scans=DEV_SCANS)
    cfg = AgentTrainConfig(data=data, encoder="hash", pretrain_mode="offline", room_weight=0.5,
                           model=NavQConfig(room_classes=len(ROOM_CLASSES)))
    rooms = room_labels(cfg)
    everything = set(load_room_labels(reverie_dir))
    assert set(DEV_SCANS) <= everything  # the file has them: the split is what keeps them out
    assert rooms.scans == everything - set(DEV_SCANS)
    assert room_labels(AgentTrainConfig(data=data)) is None  # no room task, no labels read


def test_room_task_config_errors(reverie_dir: Path) -> None:
    data = AgentDataConfig(source="reverie", data_dir=str(reverie_dir), dev_scans=DEV_SCANS)
    with pytest.raises(ValueError, match="model.room_classes=0: room_weight > 0 needs 29"):
        AgentTrainConfig(data=data, pretrain_mode="offline", room_weight=0.5)
    with pytest.raises(ValueError, match="pretrain_mode=offline"):
        AgentTrainConfig(data=data, room_weight=0.5, model=NavQConfig(room_classes=len(ROOM_CLASSES)))
    synthetic = AgentTrainConfig(pretrain_mode="offline", room_weight=0.5, model=NavQConfig(room_classes=len(ROOM_CLASSES)),
                                 data=AgentDataConfig(train_seeds=(0, 5), dev_seeds=(3, 8)))
    with pytest.raises(ValueError, match=r"train_seeds \(0, 5\) overlap data.dev_seeds \(3, 8\)"):
        room_labels(synthetic)
    with pytest.raises(ValueError, match="room_classes"):
        NavQConfig(room_classes=-1)


def test_synthetic_room_labels_are_the_training_houses_room_types() -> None:
    """source=synthetic: one label per viewpoint of each training house (its room type's Matterport3D
    code, a class of the same head), and no dev house among them."""
    from navq_core.synth import catalog, generate_house

    cfg = AgentTrainConfig(pretrain_mode="offline", room_weight=0.5, model=NavQConfig(room_classes=len(ROOM_CLASSES)),
                           data=AgentDataConfig(train_seeds=(0, 3), dev_seeds=(100_000, 100_002)))
    rooms = room_labels(cfg)
    houses = [generate_house(seed) for seed in range(3)]
    assert rooms.scans == {h.name for h in houses}
    assert set(catalog.MP3D_REGION) == set(catalog.ROOM_TYPES) and set(catalog.MP3D_REGION.values()) <= set(ROOM_CLASSES)
    for house in houses:
        nodes = sorted(house.graph.ids)
        want = [ROOM_CLASSES.index(catalog.MP3D_REGION[house.room_of(n).room_type]) for n in nodes]
        assert rooms.targets(house.name, ["", *nodes]).tolist() == [IGNORE_INDEX, *want]
    assert (rooms.targets(generate_house(100_000).name, ["x"]) == IGNORE_INDEX).all()


def test_the_sampler_gives_each_map_nodes_room_and_the_loss_is_the_mean_ce() -> None:
    """Room targets of a sampled batch equal the table looked up per slot (brute force), and
    room_loss equals the mean cross-entropy over the labelled nodes."""
    pool = synthetic_pool(split_seeds("val_unseen")[:2], 2, 2, HashTextEncoder(), 32)
    rng = np.random.default_rng(0)
    table = {}
    for spec in pool.specs():  # every other node of each scene gets a class
        nodes = sorted(spec.scene.graph.ids)
        table[spec.episode.scan] = {n: ROOM_CLASSES[int(rng.integers(len(ROOM_CLASSES)))] for n in nodes[::2]}
    rooms = RoomLabels(table)
    torch.manual_seed(0)
    model = NavQModel(NavQConfig(**SMALL, room_classes=len(ROOM_CLASSES))).eval()
    sampler = OfflineSampler(pool, None, np.random.default_rng(1), model, HashTextEncoder(), max_steps=15, rooms=rooms)
    with torch.no_grad():
        ob = sampler.sample(16)
        out = model(ob.batch)
    room = ob.targets.room
    assert room.shape == ob.batch.graph.node_mask.shape and out.room_logits.shape == (*room.shape, len(ROOM_CLASSES))
    labelled = 0
    for i, (w, k) in enumerate(ob.index):
        state, scan = ob.walks[w].states[k], ob.walks[w].spec.episode.scan
        for slot in range(room.shape[1]):
            node = state.slots[slot] if slot < len(state.slots) else None
            want = room_class(table[scan].get(node)) if node else IGNORE_INDEX
            assert int(room[i, slot]) == want, (i, slot)
            labelled += want != IGNORE_INDEX
    assert labelled > 0 and int(room[:, 0].max()) == IGNORE_INDEX  # [stop] is never supervised
    keep = room != IGNORE_INDEX
    brute = F.cross_entropy(out.room_logits[keep], room[keep])
    torch.testing.assert_close(room_loss(out.room_logits, room), brute)
    with_room = step_loss(out, ob.batch, ob.targets, room_weight=0.5)
    torch.testing.assert_close(with_room - step_loss(out, ob.batch, ob.targets), 0.5 * brute)
    no_head = NavQModel(NavQConfig(**SMALL)).eval()
    with torch.no_grad(), pytest.raises(ValueError, match="room head"):
        step_loss(no_head(ob.batch), ob.batch, ob.targets, room_weight=0.5)


def test_a_reverie_training_run_with_the_room_task(tmp_path: Path, reverie_dir: Path) -> None:
    """``navq train agent`` on one train scan with room_weight: it trains, and best.pt's model has the head."""
    from navq_core.checkpoints import load_agent
    from navq_core.cli import main

    overrides = ["data.source=reverie", f"data.data_dir={reverie_dir}", "data.train_scans=['17DRP5sb8fy']",
                 f"data.dev_scans={list(DEV_SCANS)}", "data.max_dev_episodes=2", "encoder=hash", "q_source=none", "qmodel=",
                 "model.future=False", "model.hidden=32", "model.n_head=2", "model.text_layers=1", "model.pano_layers=1",
                 "model.ge_layers=1", "model.le_layers=1", f"model.room_classes={len(ROOM_CLASSES)}", "room_weight=0.5",
                 "pretrain_mode=offline", "offline_batch_size=16", "pretrain_iters=3", "dagger_iters=0", "eval_every=3",
                 "batch_size=2", f"out_dir={tmp_path}"]
    assert main(["train", "agent", "--set", *overrides]) == 0
    agent = load_agent(tmp_path / "best.pt")
    assert agent.model.config.room_classes == len(ROOM_CLASSES) and agent.model.heads.room is not None


def test_the_reverie_configs_train_on_no_dev_scan(reverie_dir: Path, tmp_path: Path) -> None:
    """config/agent_reverie.yaml's split, as built: no training episode (real, generated, or of
    the room task's labels) comes from a dev scan, and the dev pool holds dev scans only."""
    from navq_core.config import load_config
    from navq_core.data.instructions import AugmentConfig, InstructionGenerator
    from navq_core.data.reverie import ReverieDataset
    from navq_core.encoders import make_text_encoder
    from navq_core.train.agent_train import make_pools, pretrain_pool

    ds = ReverieDataset(reverie_dir)
    gen = InstructionGenerator(ds, load_room_labels(reverie_dir), exclude_scans=DEV_SCANS)
    aug = tmp_path / "aug.json"
    aug.write_text(json.dumps([p.entry for p in gen.generate(["17DRP5sb8fy", "1LXtFkjw3qL"], AugmentConfig(seed=0, per_object=1))]))
    cfg = load_config(AgentTrainConfig, REPO / "config" / "agent_reverie.yaml",
                      [f"data.data_dir={reverie_dir}", "encoder=hash", "data.max_dev_episodes=0", f"data.extra_train_files=['{aug}']",
                       "pretrain_mode=offline", "room_weight=0.5", f"model.room_classes={len(ROOM_CLASSES)}"])
    assert set(cfg.data.dev_scans) == set(DEV_SCANS) and len(DEV_SCANS) == 10
    encoder = make_text_encoder(cfg.encoder)
    train, dev = make_pools(cfg, encoder)
    pre = pretrain_pool(cfg, encoder, train)
    all_scans = {e.scan for e in ds.episodes(cfg.data.train_split)}
    assert {e.scan for e in train.episodes} == all_scans - set(DEV_SCANS)
    assert {e.scan for e in pre.episodes} == all_scans - set(DEV_SCANS) and len(pre.episodes) > len(train.episodes)
    assert {e.scan for e in dev.episodes} == set(DEV_SCANS)
    assert not room_labels(cfg).scans & set(DEV_SCANS)


def test_a_synthetic_training_run_with_the_room_task_and_floor_cue(tmp_path: Path) -> None:
    """``navq train agent`` on two synthetic houses with room_weight and the floor cue: best.pt has both."""
    from navq_core.checkpoints import load_agent
    from navq_core.cli import main

    overrides = ["data.train_seeds=(0,2)", "data.dev_seeds=(100000,100001)", "data.max_dev_episodes=2", "encoder=hash",
                 "q_source=none", "qmodel=", "model.future=False", "model.hidden=32", "model.n_head=2", "model.text_layers=1",
                 "model.pano_layers=1", "model.ge_layers=1", "model.le_layers=1", f"model.room_classes={len(ROOM_CLASSES)}",
                 "model.floor_emb=True", "room_weight=0.5", "pretrain_mode=offline", "offline_batch_size=16", "pretrain_iters=3",
                 "dagger_iters=0", "eval_every=3", "batch_size=2", f"out_dir={tmp_path}"]
    assert main(["train", "agent", "--set", *overrides]) == 0
    agent = load_agent(tmp_path / "best.pt")
    assert agent.model.heads.room is not None and agent.model.config.floor_emb
