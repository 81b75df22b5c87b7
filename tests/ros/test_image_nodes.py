"""An image agent through sim_node + qmodel_node + agent_node, on generated files in DUET's layout.

sim_node publishes DUET's image rows as the views and objects, and the views' text features as
``q_data`` (the Q-model's space); the three processes walk the trajectories of the in-process
evaluator on the same files. The checkpoint's rows are of a model and width other than sim_node's
defaults: ``navq launch --checkpoint`` (launch_specs) must hand sim_node both, or agent_node refuses.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace

import pytest

pytest.importorskip("navq_msgs", reason="navq_msgs is not built into this environment (run `make setup`)")

from conftest import assert_alive, brought_up  # noqa: E402
from navq_ros.launcher import launch_specs  # noqa: E402
from tests.duet_files import write_duet_files  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
SCAN = "gZ6f7yhEvPG"  # 8 viewpoints, 3 episodes
ROWS, WIDTH = "test-rows", 512  # not sim_node's defaults (vit-b16-imagenet, 768)
EPISODE_S = 90.0


def image_checkpoint(path: Path) -> Path:
    """A random-init image agent (ROWS of WIDTH) with the shipped text Q-model embedded."""
    import torch

    from navq_core.agent.spaces import image_space
    from navq_core.checkpoints import load_qmodel, save_agent
    from navq_core.models.navq import NavQConfig, NavQModel

    torch.manual_seed(0)
    cfg = NavQConfig(view_dim=WIDTH, hidden=32, n_head=2, text_layers=1, pano_layers=1, ge_layers=1, le_layers=1, fe_layers=1, max_text_len=64)
    rows = f"duet:{ROWS}:{WIDTH}"
    return save_agent(path, NavQModel(cfg).eval(), encoder="minilm", observation_space=image_space(rows, "text:minilm-l6-v2"),
                      q_source="model", qmodel=load_qmodel(REPO / "checkpoints/reverie_text/qmodel.pt"), image_observations=rows)


def inprocess(ckpt: Path, reverie_dir: Path, views: Path, objects: Path) -> list:
    """run_batch (greedy, batch 1) on the scan's episodes, features as sim_node makes them."""
    import torch

    from navq_core.agent.batch_runner import RolloutMode, run_batch
    from navq_core.agent.navq_agent import NavQAgent
    from navq_core.agent.qsource import ModelQSource
    from navq_core.checkpoints import load_agent
    from navq_core.data.reverie import ReverieDataset
    from navq_core.encoders import make_text_encoder
    from navq_core.train.agent_data import reverie_pool

    torch.set_num_threads(1)
    bundle = load_agent(ckpt)
    encoder = make_text_encoder(bundle.encoder)
    pool = reverie_pool(ReverieDataset(reverie_dir), "train", [SCAN], encoder, bundle.model.config.max_text_len,
                        image=bundle.image(views, objects))
    agent, q_source = NavQAgent(bundle.model), ModelQSource(bundle.qmodel)
    with torch.no_grad():
        return [run_batch(agent, [spec], q_source, encoder, RolloutMode.GREEDY, 15)[0][0] for spec in pool.specs()]


@pytest.fixture(scope="module")
def system(ros_env, overlay_dir, reverie_dir, tmp_path_factory) -> Iterator[SimpleNamespace]:
    tmp = tmp_path_factory.mktemp("image_nodes")
    views, objects = write_duet_files(tmp, (SCAN,), reverie_dir, dim=WIDTH)
    ckpt = image_checkpoint(tmp / "image.pt")
    sim = {"scene_source": "reverie", "reverie.data_dir": str(reverie_dir), "reverie.split": "train", "reverie.scans": [SCAN],
           "reverie.view_features": str(views), "reverie.object_features": str(objects), "min_listeners": 3, "decision_timeout_s": 60.0}
    specs = launch_specs(None, str(ckpt), ["sim_node", "qmodel_node", "agent_node"], overlay_dir / "image_nodes",
                         {"sim_node": sim, "agent_node": {"q_deadline_ms": 10_000.0}})
    with brought_up(specs, ros_env, "image_test_driver") as (bringup, driver, log):
        yield SimpleNamespace(bringup=bringup, driver=driver, log=log, reference=inprocess(ckpt, reverie_dir, views, objects))


@pytest.mark.slow
def test_an_image_agent_walks_the_inprocess_trajectories_through_three_processes(system) -> None:
    assert len(system.reference) == 3
    for k, run in enumerate(system.reference):
        trace = system.driver.run_episode(index=k, timeout=EPISODE_S, check=lambda: assert_alive(system.bringup))
        r = trace.result
        assert r.instr_id == run.instr_id and tuple(r.trajectory) == run.trajectory, f"episode {k}"
        assert (r.pred_object_id or None) == run.pred_obj_id
        decisions = [s.decision for s in trace.steps]
        # With Q-features at every step: qmodel_node read the views' text features (q_data), not the image rows.
        assert all(d is not None and not d.history_only for d in decisions), "a decision went without Q-features"
    lines = [ln for name in ("sim_node", "qmodel_node", "agent_node") for ln in system.log.of(name)]
    assert not [ln for ln in lines if "reject" in ln.lower() or "wrong dimension" in ln], lines[-10:]
    assert any(f"duet:{ROWS}:{WIDTH}" in ln for ln in system.log.of("sim_node")), system.log.of("sim_node")[:20]
