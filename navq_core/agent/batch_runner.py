"""Run B episodes side by side through :class:`NavQAgent` (evaluation and training).

Greedy (argmax, evaluation), sampled (DAgger's exploration) or teacher-forced (the pseudo
expert's moves) rollouts; with ``record=True`` every step also keeps the model output and
the expert's targets for the training losses.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
import torch

from navq_core.agent.base import EpisodeRun
from navq_core.agent.expert import PseudoExpert
from navq_core.agent.inputs import InstructionInput, StepInput, featurize
from navq_core.agent.navq_agent import NavQAgent, StepResult
from navq_core.agent.qsource import QSource
from navq_core.agent.topo_map import TopoMap
from navq_core.constants import IGNORE_INDEX, REVERIE_MAX_STEPS, STOP_SLOT
from navq_core.encoders.base import TextEncoder
from navq_core.features import SceneFeatures
from navq_core.models.losses import StepTargets
from navq_core.scene import Scene
from navq_core.sim.env import NavEnv
from navq_core.types import Action, Episode


class RolloutMode(enum.Enum):
    GREEDY = "greedy"
    SAMPLE = "sample"
    TEACHER = "teacher"


@dataclass(frozen=True)
class EpisodeSpec:
    """Everything needed to run one episode: the scene, its features, the instruction tokens."""

    scene: Scene
    features: SceneFeatures
    episode: Episode
    tokens: np.ndarray  # (T, Dt) instruction token embeddings
    goal: np.ndarray | None = None  # (Dt,) instruction sentence embedding (instruction-match features)

    @property
    def instruction(self) -> InstructionInput:
        return InstructionInput(self.tokens, self.goal)


@dataclass(frozen=True)
class StepRecord:
    """Training signal of one batched step (row b of the output = episode ``active[b]``)."""

    result: StepResult
    active: list[int]
    expert_slot: np.ndarray  # (B,) global slot the expert picks
    local_target: np.ndarray  # (B,) index in [stop] + candidates, IGNORE_INDEX when the expert's node is no neighbour
    object_target: np.ndarray  # (B,) index of the target object when the expert stops here, else IGNORE_INDEX
    progress_history: np.ndarray  # (B, G) s1 ratios
    progress_future: np.ndarray  # (B, G) s2 ratios

    def targets(self, device: torch.device) -> StepTargets:
        """The labels as tensors, for :func:`navq_core.models.losses.step_loss`."""
        def t(x: np.ndarray) -> torch.Tensor:
            return torch.as_tensor(x, device=device)

        return StepTargets(t(self.expert_slot), t(self.local_target), t(self.object_target), t(self.progress_history), t(self.progress_future))


def local_target(slot: int, result: StepResult, b: int, step: StepInput) -> int:
    """LE's target for the expert's ``slot``: 0 = stop, 1 + j = candidate j, IGNORE_INDEX = not a neighbour."""
    if slot == STOP_SLOT:
        return 0
    node = result.slots[b][slot]
    for j, cand in enumerate(step.candidates):
        if cand.node_id == node:
            return 1 + j
    return IGNORE_INDEX


def object_target(slot: int, episode: Episode, step: StepInput) -> int:
    """OG's target: the index of the episode's target object among the step's objects when the
    expert stops here, else IGNORE_INDEX."""
    if slot != STOP_SLOT or episode.target_obj_id is None:
        return IGNORE_INDEX
    for j, obj in enumerate(step.objects):
        if obj.obj_id == str(episode.target_obj_id):
            return j
    return IGNORE_INDEX


def run_batch(
    agent: NavQAgent,
    specs: list[EpisodeSpec],
    q_source: QSource | None,
    object_encoder: TextEncoder | None,
    mode: RolloutMode = RolloutMode.GREEDY,
    max_steps: int = REVERIE_MAX_STEPS,
    record: bool = False,
    generator: torch.Generator | None = None,
    history_only: bool = False,
) -> tuple[list[EpisodeRun], list[StepRecord]]:
    """Run the episodes to their end; returns the runs and (with ``record``) the step records.

    ``history_only`` runs a future-branch model without Q-features (its fallback path).
    """
    envs = [NavEnv(s.scene, s.episode, max_steps) for s in specs]
    keys = [s.episode.instr_id for s in specs]
    experts = [PseudoExpert(s.scene.graph, s.episode) for s in specs] if record or mode is RolloutMode.TEACHER else None
    use_q = agent.uses_future and not history_only
    if use_q and q_source is None:
        raise ValueError("the agent's future branch needs a Q-feature source")
    agent.reset([s.instruction for s in specs])
    for key in keys:
        if q_source is not None:
            q_source.reset(key)
    obs = [env.reset() for env in envs]
    stopped = [False] * len(specs)
    records: list[StepRecord] = []
    active = list(range(len(specs)))
    while active:
        steps = [featurize(obs[i], specs[i].features, object_encoder) for i in active]
        agent.observe(steps, active)
        q = [q_source.predict(keys[i], s) for i, s in zip(active, steps)] if use_q else None
        result = agent.act(q, sample=mode is RolloutMode.SAMPLE, generator=generator)
        actions = result.actions
        if experts is not None:
            maps = [agent.states[i].map for i in active]
            slots = np.array([experts[i].target_slot(m, s.node_id) for i, m, s in zip(active, maps, steps)])
            if record:
                records.append(_record(result, active, slots, steps, specs, maps, experts))
            if mode is RolloutMode.TEACHER:
                actions = [Action(None, actions[b].obj_id) if slot == STOP_SLOT else Action(result.slots[b][slot]) for b, slot in enumerate(slots)]
        still = []
        for b, i in enumerate(active):
            stopped[i] = actions[b].is_stop
            obs[i] = envs[i].step(actions[b])
            if obs[i] is None:
                if not stopped[i]:
                    envs[i].end_at_budget(agent.fallback(i))
            else:
                still.append(i)
        active = still
    if q_source is not None:
        for key in keys:  # a Q-model session per episode would otherwise outlive it (DAgger: thousands)
            q_source.release(key)
    runs = [EpisodeRun(e.episode.instr_id, tuple(e.trajectory), e.pred_obj_id, s) for e, s in zip(envs, stopped)]
    return runs, records


def _record(result: StepResult, active: list[int], slots: np.ndarray, steps: list[StepInput], specs: list[EpisodeSpec], maps: list[TopoMap], experts: list[PseudoExpert]) -> StepRecord:
    g = result.output.fused.shape[1]
    p1 = np.zeros((len(active), g), dtype=np.float32)
    p2 = np.zeros((len(active), g), dtype=np.float32)
    for b, i in enumerate(active):
        s1, s2 = experts[i].progress_targets(maps[b], steps[b].node_id)
        p1[b, : len(s1)], p2[b, : len(s2)] = s1, s2
    return StepRecord(
        result,
        list(active),
        slots,
        np.array([local_target(int(slot), result, b, steps[b]) for b, slot in enumerate(slots)]),
        np.array([object_target(int(slot), specs[i].episode, steps[b]) for b, (i, slot) in enumerate(zip(active, slots))]),
        p1,
        p2,
    )
