"""FutureBeside: FE run apart from the agent (as qmodel_node runs it) decides exactly as FE run in it."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from navq_core.agent.batch_runner import RolloutMode, run_batch
from navq_core.agent.inputs import featurize
from navq_core.agent.future_beside import FutureBeside, future_fingerprint
from navq_core.agent.navq_agent import NavQAgent, StepResult
from navq_core.agent.qsource import ModelQSource
from navq_core.encoders import HashTextEncoder
from navq_core.models.navq import NavQConfig, NavQModel
from navq_core.models.qmodel import QModel, QModelConfig
from navq_core.sim import NavEnv
from navq_core.synth import split_seeds
from navq_core.train.agent_data import synthetic_pool

SMALL = dict(hidden=32, n_head=2, text_layers=1, pano_layers=1, ge_layers=1, le_layers=1, fe_layers=2, floor_emb=True)
DIM = 384  # the hash encoder's default dimension


@pytest.fixture(scope="module")
def pool():
    return synthetic_pool(split_seeds("val_unseen")[:3], 1, 2, HashTextEncoder(), 32)


def _model(seed: int = 0, **overrides) -> NavQModel:
    torch.manual_seed(seed)
    return NavQModel(NavQConfig(**{**SMALL, **overrides})).eval()


class BesideAgent(NavQAgent):
    """A NavQAgent whose FE runs in a FutureBeside (a copy of its model, as another process has),
    the outputs handed to ``act`` as agent_node hands qmodel_node's over."""

    def __init__(self, model) -> None:
        super().__init__(model)
        self.beside = FutureBeside(_model())
        self.fused_here: list[bool] = []

    def reset(self, instructions) -> None:
        super().reset(instructions)
        for b, ins in enumerate(instructions):
            self.beside.reset(str(b), ins)

    def observe(self, steps, rows=None) -> None:
        super().observe(steps, rows)
        self._steps = list(zip(range(len(steps)) if rows is None else rows, steps))

    def act(self, q_feats=None, sample=False, generator=None, fe_outs=None) -> StepResult:
        outs = [self.beside.step(str(row), s, q) for (row, s), q in zip(self._steps, q_feats, strict=True)]
        assert [o.slots for o in outs] == self.observed_slots  # the same map, slot for slot
        result = super().act(q_feats, sample, generator, fe_outs=[o.fe_out for o in outs])
        self.fused_here.append(result.batch.future is None and not result.history_only)
        return result


def _run(agent: NavQAgent, pool, mode: RolloutMode):
    """Trajectories and per-step outputs of ``agent`` on the pool's episodes."""
    torch.manual_seed(1)
    qsource = ModelQSource(QModel(QModelConfig(in_dim=DIM, q_dim=DIM, d_model=32, n_layer=1, n_head=2)).eval())
    walks, outputs = [], []
    with torch.no_grad():
        for spec in pool.specs():
            runs, records = run_batch(agent, [spec], qsource, HashTextEncoder(), mode, record=True)
            walks += [r.trajectory for r in runs]
            outputs += [r.result.output for r in records]
    return walks, outputs


def test_fe_beside_decides_exactly_as_fe_in_the_agent(pool) -> None:
    # Teacher-forced (a random-init agent would stop at once): many steps, growing maps.
    walks, outputs = _run(NavQAgent(_model()), pool, RolloutMode.TEACHER)
    beside = BesideAgent(_model())
    beside_walks, beside_outputs = _run(beside, pool, RolloutMode.TEACHER)
    assert walks == beside_walks and len(outputs) == len(beside_outputs) > 2 * len(walks)
    assert all(beside.fused_here)  # every step fused the outputs it was given; FE never ran in the agent
    for a, b in zip(outputs, beside_outputs):
        for name in ("fused", "future_logits", "fusion_weights", "obj_logits", "room_logits"):
            x, y = getattr(a, name), getattr(b, name)
            assert (x is None) == (y is None), name
            if x is not None:
                torch.testing.assert_close(x, y, rtol=0, atol=0, msg=name)


def test_the_fingerprint_names_te_and_fe_weights_and_config() -> None:
    a, b = _model(), _model()
    assert future_fingerprint(a) == future_fingerprint(b)
    assert future_fingerprint(a) != future_fingerprint(_model(seed=1))
    with torch.no_grad():
        b.fe.layers[0].ln_mlp.weight[0] += 1e-3  # one FE weight
    assert future_fingerprint(a) != future_fingerprint(b)
    c = _model()
    with torch.no_grad():
        c.ge.layers[0].ln_mlp.weight[0] += 1.0  # GE's weights do not change FE's outputs
    assert future_fingerprint(a) == future_fingerprint(c)
    assert future_fingerprint(a) != future_fingerprint(_model(fe_layers=1))


def test_bad_inputs_raise(pool) -> None:
    with pytest.raises(ValueError, match="no future branch"):
        FutureBeside(_model(future=False))
    spec = pool.specs()[0]
    step = featurize(NavEnv(spec.scene, spec.episode).reset(), spec.features, HashTextEncoder())
    q = np.zeros((len(step.candidates), DIM), np.float32)
    beside = FutureBeside(_model())
    with pytest.raises(KeyError):
        beside.step("never-reset", step, q)
    beside.reset("e", spec.instruction)
    with pytest.raises(ValueError, match="Q-features"):
        beside.step("e", step, q[:, :10])
    beside.release("e")
    assert "e" not in beside and len(beside) == 0
    agent = NavQAgent(_model())
    with torch.no_grad():
        agent.reset([spec.instruction])
        agent.observe([step])
        g = len(agent.observed_slots[0])
        with pytest.raises(ValueError, match="FE outputs"):
            agent.act([q], fe_outs=[np.zeros((g + 1, SMALL["hidden"]), np.float32)])  # a map of another size
