"""Where the future branch's Q-features come from (one interface, three sources).

- :class:`ModelQSource`: the trained Q-model, incrementally over the episode's decision
  nodes (the NavQ agent; in ROS this runs in qmodel_node).
- :class:`GroundTruthQSource`: exact Q-features of the full graph (the upper-bound row).
- :class:`ObservedQSource`: the candidate's own view feature, i.e. no foresight (the
  "FE without QM" ablation).

The fourth kind a config or checkpoint may name, ``none``, is no source at all: the
agent gets ``future=None`` (history-only). The Q-model sees the sequence of decision nodes (each newly visited), with the move
between consecutive ones as the action token.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Protocol

import numpy as np

from navq_core.agent.inputs import StepInput
from navq_core.constants import DEFAULT_GAMMA, MOVE_ANGLE_DIM, Q_SOURCE_KINDS
from navq_core.features import SceneFeatures
from navq_core.graph.geometry import angle_features, heading_elevation
from navq_core.graph.navgraph import NavGraph
from navq_core.types import Episode


def move_angles(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """(4,) sin/cos heading and sin/cos elevation of the move src -> dst (absolute)."""
    return angle_features(*heading_elevation(src, dst))


def candidate_angles(step: StepInput) -> np.ndarray:
    """(C, 4) absolute move angles to each candidate."""
    if not step.candidates:
        return np.zeros((0, MOVE_ANGLE_DIM), dtype=np.float32)
    return np.stack([move_angles(step.position, c.position) for c in step.candidates])


class QSource(Protocol):
    def reset(self, key: str) -> None:
        """Start an episode."""

    def predict(self, key: str, step: StepInput) -> np.ndarray:
        """(C, Dq) Q-features of the step's candidates (after recording the step)."""

    def release(self, key: str) -> None:
        """End an episode: drop what was kept for it (a no-op for an unknown key)."""


class GroundTruthQSource:
    """Exact Q-features of the full scene graphs: {(scan, src, dst): q}."""

    def __init__(self, table: dict[tuple[str, str, str], np.ndarray], scan_of: dict[str, str]) -> None:
        self.table = table
        self.scan_of = scan_of  # instr_id -> scan

    @classmethod
    def from_scenes(cls, graphs: Mapping[str, NavGraph], features: Mapping[str, SceneFeatures], episodes: Iterable[Episode], gamma: float) -> GroundTruthQSource:
        """Exact Q-features of every edge of the scenes, with R(N) = the mean view feature."""
        from navq_core.qgt import q_features

        table: dict[tuple[str, str, str], np.ndarray] = {}
        for scan, graph in graphs.items():
            for (a, b), q in q_features(graph, features[scan].descriptors, gamma).as_dict(graph).items():
                table[scan, a, b] = q
        return cls(table, {e.instr_id: e.scan for e in episodes})

    def reset(self, key: str) -> None:
        pass

    def release(self, key: str) -> None:
        pass

    def predict(self, key: str, step: StepInput) -> np.ndarray:
        scan = self.scan_of[key]
        return np.stack([self.table[scan, step.node_id, c.node_id] for c in step.candidates]) if step.candidates else np.zeros((0, 0), np.float32)


class ObservedQSource:
    """No foresight: a frontier node is described by the view that looks at it."""

    def reset(self, key: str) -> None:
        pass

    def release(self, key: str) -> None:
        pass

    def predict(self, key: str, step: StepInput) -> np.ndarray:
        views = step.qspace_views
        return np.stack([views[c.view_index] for c in step.candidates]) if step.candidates else np.zeros((0, views.shape[1]), np.float32)


class ModelQSource:
    """The Q-model, one incremental session per episode."""

    def __init__(self, model) -> None:
        from navq_core.models.qmodel import QModelSession

        self.model = model
        self._session_cls = QModelSession
        self.sessions: dict[str, object] = {}
        self.last_pos: dict[str, np.ndarray] = {}

    def reset(self, key: str) -> None:
        self.sessions[key] = self._session_cls(self.model)
        self.last_pos.pop(key, None)

    def release(self, key: str) -> None:
        """Free the episode's session (its K/V cache: ~1 MB per episode at the REVERIE size)."""
        self.sessions.pop(key, None)
        self.last_pos.pop(key, None)

    def predict(self, key: str, step: StepInput) -> np.ndarray:
        import torch  # loaded with the model already (this module stays importable without torch)

        session = self.sessions[key]
        prev = self.last_pos.get(key)
        move = None if prev is None else move_angles(prev, step.position)
        # The frozen Q-model runs in fp32 also inside a bf16 training loop: the Q-features
        # then equal evaluation's (no autocast) and the offline sampler's (predict_every_step).
        with torch.autocast(session.device.type, enabled=False):
            q = session.step(step.qspace_views, move, candidate_angles(step))  # add_node + predict in one pass
        self.last_pos[key] = step.position
        return q.cpu().numpy()


def make_q_source(
    kind: str,
    *,
    qmodel=None,
    graphs: Mapping[str, NavGraph] | None = None,
    features: Mapping[str, SceneFeatures] | None = None,
    episodes: Iterable[Episode] = (),
    gamma: float = DEFAULT_GAMMA,
) -> QSource | None:
    """The source a config or checkpoint names: ``model`` (needs ``qmodel``), ``gt`` (needs the
    scenes' graphs, features and episodes), ``observed``, or ``none`` (None)."""
    if kind not in Q_SOURCE_KINDS:
        raise ValueError(f"q_source must be one of {Q_SOURCE_KINDS}, got {kind!r}")
    if kind == "none":
        return None
    if kind == "observed":
        return ObservedQSource()
    if kind == "gt":
        if graphs is None or features is None:
            raise ValueError("q_source 'gt' needs the scenes' graphs and features")
        return GroundTruthQSource.from_scenes(graphs, features, episodes, gamma)
    if qmodel is None:
        raise ValueError("q_source 'model' needs a Q-model")
    return ModelQSource(qmodel)
