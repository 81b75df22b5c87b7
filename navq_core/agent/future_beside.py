"""FutureBeside: NavQ's future branch (TE + FE) apart from the agent, beside the Q-model.

A NavQ decision is the history branch (PE, the map, GE, LE: ``NavQAgent.observe``), the
Q-model's prediction, FE over the Q-features and the fusion (``NavQAgent.act``). The first two
need nothing of each other and run in two processes (agent_node, qmodel_node); FE needs the
Q-features and the map, not the history branch. So qmodel_node can run FE too, right after the
Q-model, while the agent's history branch runs: with this class it computes FE's outputs over
the agent's map and sends them with the Q-features, and the agent only fuses
(``NavQAgent.act(q_feats, fe_outs=...)``). FE's time then leaves the decision's critical path
(``navq bench latency``: ``ratio_fe_beside``)::

    beside = FutureBeside(model)                # the agent checkpoint's model (TE and FE are used)
    beside.reset(episode_id, instruction)       # TE, once per episode; a fresh map
    out = beside.step(episode_id, step, q)      # the map grows by the step; FE over its Q-features
    out.slots, out.fe_out                       # node id per global slot, (G, H) FE outputs

Per episode it keeps the map NavQAgent keeps, grown by the same ``update_map`` from the same
observations, without PE's node embeddings (FE reads none): its slots are the agent's when
both saw every step of the episode. The agent checks that (the slot ids) and that the outputs
come from its own model (``future_fingerprint``), and otherwise runs FE itself.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass

import numpy as np
import torch

from navq_core.agent.inputs import InstructionInput, StepInput
from navq_core.agent.navq_agent import EpisodeState, add_q, future_batch, graph_batch, text_batch, update_map
from navq_core.models.batch import TextBatch
from navq_core.models.navq import NavQModel

FINGERPRINT_HEX = 16  # digits of the SHA-256 kept: enough to tell two checkpoints apart


@dataclass(frozen=True)
class _Episode:
    state: EpisodeState  # the instruction's goal embedding and the map
    text: TextBatch  # (1, T, H) TE outputs and their mask


@dataclass(frozen=True)
class FutureOutputs:
    """FE's outputs for one step of one episode."""

    slots: list[str]  # node id per global slot of the map (slot 0 = "" for stop), as NavQAgent.observed_slots
    fe_out: np.ndarray  # (G, H) float32, row k = slot k


def future_fingerprint(model: NavQModel) -> str:
    """What FE's outputs depend on, hashed: the model config and TE's and FE's weights.

    Two processes that loaded the same checkpoint get the same string; any other weights or
    config give another (FINGERPRINT_HEX hex digits of a SHA-256).
    """
    h = hashlib.sha256(json.dumps(asdict(model.config), sort_keys=True, default=str).encode())
    for prefix, module in (("text_encoder", model.text_encoder), ("fe", model.fe)):
        if module is None:
            continue
        for name, tensor in module.state_dict().items():
            h.update(f"{prefix}.{name}".encode())
            h.update(tensor.detach().to("cpu", torch.float32).contiguous().numpy().tobytes())
    return h.hexdigest()[:FINGERPRINT_HEX]


class FutureBeside:
    """FE over the Q-features of episodes' maps, without their history branch (see the module docstring)."""

    def __init__(self, model: NavQModel, device: torch.device | str = "cpu") -> None:
        if model.fe is None:
            raise ValueError("this model has no future branch (FE): a history-only or 'QM into GE' agent has nothing to run beside the Q-model")
        self.model = model
        self.device = torch.device(device)
        self.fingerprint = future_fingerprint(model)
        self._episodes: dict[str, _Episode] = {}  # in reset order
        self._no_embed = torch.zeros(model.config.hidden, device=self.device)  # FE reads no node embedding

    def __contains__(self, key: str) -> bool:
        return key in self._episodes

    def __len__(self) -> int:
        return len(self._episodes)

    def oldest(self) -> str:
        """The episode reset longest ago (the first to drop when sessions are bounded).

        Raises:
            StopIteration: there is none.
        """
        return next(iter(self._episodes))

    @torch.no_grad()
    def reset(self, key: str, instruction: InstructionInput) -> None:
        """Start (or restart) episode ``key``: TE over its instruction, a fresh map.

        Raises:
            ValueError: the instruction has no tokens.
        """
        if instruction.tokens.ndim != 2 or len(instruction.tokens) == 0:
            raise ValueError(f"the instruction of episode {key!r} has no tokens (shape {instruction.tokens.shape})")
        text = text_batch([instruction.tokens], self.device)
        self.release(key)  # a restarted episode goes to the back of the order
        self._episodes[key] = _Episode(EpisodeState(instruction.goal), TextBatch(self.model.encode_text(text), text.mask))

    def release(self, key: str) -> None:
        """Forget episode ``key`` (nothing happens for an unknown one)."""
        self._episodes.pop(key, None)

    @torch.no_grad()
    def step(self, key: str, step: StepInput, q: np.ndarray) -> FutureOutputs:
        """Add ``step`` and its (C, Dq) candidate Q-features to the episode's map; FE over the map.

        Raises:
            KeyError: ``key`` was never ``reset`` (or was released).
            ValueError: ``q`` does not fit the step's candidates.
        """
        episode = self._episodes[key]
        st, text = episode.state, episode.text
        cfg = self.model.config
        cands = torch.zeros(max(1, len(step.candidates)), cfg.hidden, device=self.device)
        update_map(st.map, step, self._no_embed, cands)
        add_q(st.map, step, np.asarray(q, dtype=np.float32), cfg.q_dim)
        graph, slots = graph_batch([st], [step], cands.shape[0], cfg.hidden, self.device)
        future = future_batch([st], graph.node_mask.shape[1], cfg.q_dim, self.device)
        fe_out = self.model.encode_future(future, graph, text.tokens, text.mask)  # (1, G, H)
        return FutureOutputs(slots[0], fe_out[0].to("cpu", torch.float32).numpy())
