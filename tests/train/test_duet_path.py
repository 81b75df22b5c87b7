"""The paper's image setting end to end, on generated files in DUET's exact layout (tests/duet_files.py).

An image agent sees DUET's view and object rows; its Q-model, R(N) and instruction-match cues
stay in the text space of the same views' texts. Stages 2 and 3 and ``navq eval`` run on the
files through the CLI, and each way of mixing the spaces up is one line naming the file and key.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from navq_core.agent.inputs import featurize
from navq_core.agent.qsource import ModelQSource
from navq_core.checkpoints import load_agent, load_qmodel
from navq_core.config import load_config
from navq_core.data.reverie import ReverieDataset
from navq_core.encoders import make_text_encoder
from navq_core.errors import NavqInputError
from navq_core.observations.duet import ImageObservations
from navq_core.sim import NavEnv
from navq_core.store import FeatureStore
from navq_core.train.agent_data import reverie_pool
from navq_core.train.agent_train import AgentTrainConfig
from tests.duet_files import LOGITS, TWO_SCANS, write_duet_files

REPO = Path(__file__).resolve().parents[2]
CPU_CONFIG = REPO / "config/agent_reverie_duet_cpu.yaml"
PAPER_CONFIG = REPO / "config/agent_reverie_duet.yaml"
QMODEL = REPO / "checkpoints/reverie_text/qmodel.pt"  # bbox text, MiniLM: the image agents' text Q-model
TRAIN_SCAN, DEV_SCAN = "GdvgFV5R1Z5", "gZ6f7yhEvPG"


def navq(*args: str, cwd: Path = REPO) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "navq_core.cli", *args], cwd=cwd, capture_output=True, text=True, timeout=600)


def last_json(proc: subprocess.CompletedProcess) -> dict:
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def one_error_line(proc: subprocess.CompletedProcess) -> str:
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-3000:])
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("navq ")]
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr[-3000:]
    return lines[0]


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory, reverie_dir: Path) -> tuple[Path, Path]:
    return write_duet_files(tmp_path_factory.mktemp("duet"), TWO_SCANS, reverie_dir)


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory, files: tuple[Path, Path], reverie_dir: Path) -> tuple[Path, dict]:
    """Stages 2 and 3 of the CPU twin on the generated files, through the CLI."""
    out = tmp_path_factory.mktemp("duet_run")
    views, objects = files
    summary = last_json(navq("train", "agent", "--config", str(CPU_CONFIG), "--set", f"data.data_dir={reverie_dir}",
                             f"data.view_features={views}", f"data.object_features={objects}", f"qmodel={QMODEL}", f"out_dir={out}"))
    return out / "best.pt", summary


def test_an_image_scene_has_duets_rows_and_keeps_its_texts(files: tuple[Path, Path], reverie_dir: Path) -> None:
    views_path, objects_path = files
    ds = ReverieDataset(reverie_dir)
    image = ImageObservations(str(views_path), str(objects_path))
    with h5py.File(views_path) as v, h5py.File(objects_path) as o:
        text_scene = ds.scene(TRAIN_SCAN)
        scene = image.scene_loader(ds.scene)(TRAIN_SCAN)
        with_objects = 0
        for vp in scene.graph.ids:
            obs, text = scene.observation(vp), text_scene.observation(vp)
            key = f"{TRAIN_SCAN}_{vp}"
            np.testing.assert_array_equal(obs.view_features, v[key][:, :768].astype(np.float32))  # DUET's first 768 columns
            assert obs.view_texts == text.view_texts and obs.description == text.description
            assert [x.obj_id for x in obs.objects] == [x.obj_id for x in text.objects]  # REVERIE's own objects
            assert [x.name for x in obs.objects] == [x.name for x in text.objects]
            if key in o:
                with_objects += 1
                np.testing.assert_array_equal(obs.object_features, o[key][:, :768].astype(np.float32))
        assert with_objects > 0


def test_an_image_pool_keeps_the_text_q_space(files: tuple[Path, Path], reverie_dir: Path) -> None:
    """The Q-model reads the views' texts whatever the agent's views are: same Q-features, same R(N)."""
    views, objects = files
    encoder = make_text_encoder("minilm")
    store = FeatureStore(encoder)
    ds = ReverieDataset(reverie_dir)
    text = reverie_pool(ds, "train", [TRAIN_SCAN], encoder, 64, 3, store=store)
    image = reverie_pool(ds, "train", [TRAIN_SCAN], encoder, 64, 3, store=store, image=ImageObservations(str(views), str(objects)))
    ft, fi = text.features[TRAIN_SCAN], image.features[TRAIN_SCAN]
    assert fi.image and not ft.image and fi.dim == 768 and ft.dim == encoder.dim
    np.testing.assert_allclose(fi.q_views, ft.views)
    np.testing.assert_allclose(fi.descriptors, ft.descriptors)
    qsource_t, qsource_i = ModelQSource(load_qmodel(QMODEL)), ModelQSource(load_qmodel(QMODEL))
    episode = text.episodes[0]
    obs = NavEnv(text.scenes[episode.scan], episode, 15).reset()
    st = featurize(obs, ft, encoder)
    si = featurize(NavEnv(image.scenes[episode.scan], episode, 15).reset(), fi, encoder)
    assert si.views.shape == (36, 768) and si.q_views is not None and st.q_views is None
    assert [o.obj_id for o in si.objects] == [o.obj_id for o in st.objects] and all(o.feature.shape == (768,) for o in si.objects)
    qsource_t.reset("a"), qsource_i.reset("a")
    np.testing.assert_allclose(qsource_i.predict("a", si), qsource_t.predict("a", st), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(si.descriptor, st.descriptor)


def test_stages_2_and_3_train_an_image_agent_that_records_both_models(trained: tuple[Path, dict]) -> None:
    path, summary = trained
    assert summary["last"]["phase"] == "dagger" and summary["last"]["iter"] == 6  # 4 stage-2 + 2 stage-3 iterations
    bundle = load_agent(path)
    assert bundle.image_observations == "duet:vit-b16-imagenet:768" and bundle.observations == "bbox"
    assert bundle.observation_space == "image:duet:vit-b16-imagenet:768|text:minilm-l6-v2"
    assert bundle.model.config.view_dim == 768 and bundle.model.config.q_dim == 384 and bundle.qmodel is not None


def test_navq_eval_runs_an_image_agent_on_the_files_from_another_directory(trained: tuple[Path, dict], files: tuple[Path, Path],
                                                                           reverie_dir: Path, tmp_path: Path) -> None:
    path, _ = trained
    views, objects = files
    summary = last_json(navq("eval", "--data-dir", str(reverie_dir), "--split", "train", "--scans", *TWO_SCANS, "--max-episodes", "6",
                             "--checkpoint", str(path), "--view-features", str(views), "--object-features", str(objects),
                             "--out", str(tmp_path / "p.json"), cwd=tmp_path))
    assert summary["episodes"] == summary["n"] == 6 and summary["invalid"] == 0
    assert summary["image_observations"] == "duet:vit-b16-imagenet:768"
    assert len(json.loads((tmp_path / "p.json").read_text())) == 6


def test_eval_refuses_each_mix_of_spaces(trained: tuple[Path, dict], files: tuple[Path, Path], reverie_dir: Path, tmp_path: Path) -> None:
    path, _ = trained
    views, objects = files
    base = ["eval", "--data-dir", str(reverie_dir), "--split", "train", "--scans", DEV_SCAN, "--out", str(tmp_path / "p.json")]
    line = one_error_line(navq(*base, "--checkpoint", str(path)))  # an image agent on text observations
    assert str(path) in line and "image agent (duet:vit-b16-imagenet:768)" in line and "--view-features and --object-features" in line
    line = one_error_line(navq(*base, "--checkpoint", str(path), "--view-features", str(views)))
    assert "give --object-features" in line
    text_agent = REPO / "checkpoints/reverie_text/navq.pt"  # a text agent on image observations
    line = one_error_line(navq(*base, "--checkpoint", str(text_agent), "--view-features", str(views), "--object-features", str(objects)))
    assert str(text_agent) in line and "text agent (text:minilm-l6-v2)" in line


def test_a_malformed_object_file_and_a_missing_key_are_one_line_naming_file_and_key(files: tuple[Path, Path], reverie_dir: Path,
                                                                                     tmp_path: Path) -> None:
    views, objects = files
    broken = tmp_path / "objects.hdf5"
    with h5py.File(objects) as src, h5py.File(broken, "w") as dst:
        for key in src:
            src.copy(key, dst)
        victim = next(k for k in dst if k.startswith(TRAIN_SCAN))
        del dst[victim].attrs["sizes"]
    line = one_error_line(navq("train", "agent", "--config", str(CPU_CONFIG), "--set", f"data.data_dir={reverie_dir}", f"data.view_features={views}",
                               f"data.object_features={broken}", f"qmodel={QMODEL}", f"out_dir={tmp_path / 'run'}"))
    assert str(broken) in line and f"key {victim!r}: missing attribute 'sizes'" in line
    short = tmp_path / "views.hdf5"  # one viewpoint without its key (the same pool build, in this process)
    with h5py.File(views) as src, h5py.File(short, "w") as dst:
        for key in src:
            if key != victim:
                src.copy(key, dst)
    with pytest.raises(NavqInputError, match=f"no features for key {victim!r}") as err:
        reverie_pool(ReverieDataset(reverie_dir), "train", [TRAIN_SCAN], make_text_encoder("minilm"), 64, 2,
                     image=ImageObservations(str(short), str(objects)))
    assert str(err.value).startswith(str(short))


def test_a_wrong_width_is_refused_naming_the_file_and_key(files: tuple[Path, Path], reverie_dir: Path) -> None:
    views, objects = files
    encoder = make_text_encoder("minilm")
    wide = ImageObservations(str(views), str(objects), view_feat_dim=768 + LOGITS + 1)
    with pytest.raises(NavqInputError, match=rf"fewer than feat_dim={768 + LOGITS + 1}") as err:
        reverie_pool(ReverieDataset(reverie_dir), "train", [DEV_SCAN], encoder, 64, 2, image=wide)
    assert str(views) in str(err.value) and f"'{DEV_SCAN}_" in str(err.value)


@pytest.mark.parametrize(("overrides", "message"), [
    (["data.view_features=v.hdf5", "data.object_features="], "data.object_features='': image agents need both"),
    (["data.view_features=", "data.object_features=o.hdf5"], "data.view_features='': image agents need both"),
    (["model.view_dim=512"], "model.view_dim=512: must equal data.view_feat_dim (768)"),
    (["model.q_dim=768"], "model.q_dim=768: an image agent's Q-features are text features: model.text_dim (384)"),
    (["data.view_model=clip:vit"], "data.view_model='clip:vit': letters, digits"),
    (["data.view_feat_dim=0"], "data.view_feat_dim=0: must be >= 1"),
    (["model.obj_match_logit=True"], "model.obj_match_logit=True: image objects have no text row to match"),
])
def test_image_config_rules_are_checked_before_any_work(overrides: list[str], message: str) -> None:
    with pytest.raises(NavqInputError, match="^" + __import__("re").escape(f"{CPU_CONFIG} --set: {message}")):
        load_config(AgentTrainConfig, CPU_CONFIG, overrides)


def test_a_dev_split_without_the_dev_scans_is_refused(reverie_dir: Path) -> None:
    from navq_core.train.agent_train import make_pools

    cfg = load_config(AgentTrainConfig, CPU_CONFIG, [f"data.data_dir={reverie_dir}", "data.dev_split=train", "data.dev_scans=['no-such-scan']"])
    with pytest.raises(NavqInputError, match=r"data.dev_split='train': none of data.dev_scans \['no-such-scan'\] is in that split"):
        make_pools(cfg, make_text_encoder("hash"))


def test_the_paper_size_config_matches_duets_sizes() -> None:
    from navq_core.models.navq import NavQModel

    cfg = load_config(AgentTrainConfig, PAPER_CONFIG)
    m = cfg.model
    assert (m.hidden, m.n_head, m.text_layers, m.pano_layers, m.ge_layers, m.le_layers, m.fe_layers) == (768, 12, 9, 2, 4, 4, 4)
    assert (cfg.pretrain_iters, cfg.batch_size, cfg.lr) == (100_000, 16, 5e-5) and cfg.data.dev_split == "val_unseen"
    assert cfg.device == "cuda" and cfg.precision == "bf16" and cfg.data.image() is not None
    params = sum(p.numel() for p in NavQModel(m).parameters())
    assert 150e6 < params < 260e6, params  # the paper: 252.4 M with TE 87.6 M (BERT's embeddings) and QM 30.5 M apart


CUDA = pytest.mark.skipif(not __import__("torch").cuda.is_available(), reason="no CUDA device on this machine")


@CUDA
def test_stages_2_and_3_and_eval_run_on_cuda_in_bf16(files: tuple[Path, Path], reverie_dir: Path, tmp_path: Path) -> None:
    views, objects = files
    summary = last_json(navq("train", "agent", "--config", str(CPU_CONFIG), "--set", f"data.data_dir={reverie_dir}", f"data.view_features={views}",
                             f"data.object_features={objects}", f"qmodel={QMODEL}", f"out_dir={tmp_path / 'run'}", "device=cuda", "precision=bf16"))
    assert summary["last"]["iter"] == 6 and np.isfinite(summary["last"]["loss"])
    ev = last_json(navq("eval", "--data-dir", str(reverie_dir), "--split", "train", "--scans", DEV_SCAN, "--checkpoint", str(tmp_path / "run/best.pt"),
                        "--view-features", str(views), "--object-features", str(objects), "--device", "cuda", "--out", str(tmp_path / "p.json")))
    assert ev["episodes"] == ev["n"] > 0


@pytest.mark.slow
def test_navq_ablate_runs_image_rows(files: tuple[Path, Path], reverie_dir: Path, tmp_path: Path) -> None:
    """Table 4 rows of image agents: the agent config and eval arguments name the files, nothing else changes."""
    import yaml

    views, objects = files
    config = tmp_path / "ablate.yaml"
    config.write_text(yaml.safe_dump({
        "agent_config": str(CPU_CONFIG),
        "agent_overrides": [f"data.data_dir={reverie_dir}", f"data.view_features={views}", f"data.object_features={objects}", f"qmodel={QMODEL}"],
        "qmodel": str(QMODEL),
        "eval_args": ["--data-dir", str(reverie_dir), "--split", "train", "--scans", DEV_SCAN, "--view-features", str(views),
                      "--object-features", str(objects)],
        "rows": [{"name": "baseline", "label": "history-only", "overrides": ["model.future=False", "q_source=none", "qmodel="]},
                 {"name": "full", "label": "NavQ", "overrides": []}],
        "out_dir": str(tmp_path / "out"), "jobs": 1}))
    assert last_json(navq("ablate", "--config", str(config), cwd=tmp_path))["rows"] == 2
    table = json.loads((tmp_path / "out/results.json").read_text())["table4"]
    assert [r["name"] for r in table] == ["baseline", "full"] and all(r["test"]["n"] == 3 for r in table)  # gZ6f7yhEvPG's 3 episodes
    for name in ("baseline", "full"):
        assert load_agent(tmp_path / "out/rows" / name / "best.pt").image_observations == "duet:vit-b16-imagenet:768"
