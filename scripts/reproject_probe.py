"""Probe: how well does a geometric guess of each candidate's panorama rank the candidates?

The Q-model's Q-features are, at gamma 0.3, mostly the candidate node's own descriptor R(A)
(R(A) ranks the candidates against exact Q at 0.96). A sightline viewpoint sees objects with 3D
positions (a robot's depth camera gives the same). This probe re-projects them into each
candidate's 36 views (the objects within ``--radius`` of the candidate, in the views whose frustum
holds their direction from there, nearest first), encodes those view texts as the scene's own
views are encoded, and ranks the candidates with their mean (a guessed R(A)). It compares that
with the observed view toward the candidate, the baseline stage 1 reports, and with their mean.

    PYTHONPATH=. python scripts/reproject_probe.py --radius 8

Metric: stage 1's candidate match (navq_core.train.stage1.score: centred cosine argmax over a
viewpoint's candidates; chance = mean 1 / C), over every viewpoint with at least 2 candidates of
the scans given (default: the 10 dev-unseen scans of config/agent_reverie_sightline.yaml), against
exact Q (shortest-path policy, ``--gamma``) and against R(A); with ``--qmodel``, that Q-model's
prediction at an episode's first step there (no history) is ranked too. Prints one JSON object. A
probe, not a Q-source: nothing in navq reads it.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np
import torch

from navq_core.agent.qsource import move_angles
from navq_core.checkpoints import load_qmodel
from navq_core.constants import HEADING_STEP, NUM_ELEVATIONS, NUM_HEADINGS, NUM_VIEWS
from navq_core.data.reverie import ReverieDataset
from navq_core.encoders import default_cache_dir, make_text_encoder
from navq_core.features import encode_scene
from navq_core.graph.geometry import heading_elevation
from navq_core.observations.bbox import EMPTY_VIEW_TEXT, VIEW_TEXT_SEPARATOR
from navq_core.observations.sightline import DEFAULT_SIGHT_RANGE_M, SightlineScan, views_holding
from navq_core.models.qmodel import QModelSession
from navq_core.qgt import q_features
from navq_core.config import load_config
from navq_core.train.agent_train import AgentTrainConfig
from navq_core.train.stage1 import score

PREDICTORS = ("observed view", "re-projected", "mean of both")


def guessed_views(scan: SightlineScan, seen: tuple, at: np.ndarray, radius: float) -> list[str]:
    """The 36 view texts of a camera at ``at`` that sees the objects of ``seen`` within ``radius``."""
    by_view: list[list[tuple[float, str]]] = [[] for _ in range(NUM_VIEWS)]
    for o in seen:
        placed = scan.objects.get(o.obj_id)
        if placed is None:
            continue
        offset = placed.position - at
        dist = float(np.linalg.norm(offset))
        if 0.0 < dist <= radius:
            for k in views_holding(offset / dist):
                by_view[k].append((dist, placed.name))
    return [VIEW_TEXT_SEPARATOR.join(dict.fromkeys(name for _, name in sorted(e))) if e else EMPTY_VIEW_TEXT for e in by_view]


def padded(rows: list[np.ndarray]) -> tuple[torch.Tensor, torch.Tensor]:
    width = max(len(r) for r in rows)
    out = np.zeros((len(rows), width, rows[0].shape[1]), np.float32)
    mask = np.zeros((len(rows), width), bool)
    for i, r in enumerate(rows):
        out[i, :len(r)], mask[i, :len(r)] = r, True
    return torch.from_numpy(out), torch.from_numpy(mask)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", default="config/agent_reverie_sightline.yaml", help="agent config whose data.dev_scans and observations to use")
    p.add_argument("--data-dir", default=None, help="REVERIE folder (default: the config's data.data_dir)")
    p.add_argument("--scans", nargs="*", default=None, help="scans (default: the config's data.dev_scans)")
    p.add_argument("--radius", type=float, default=DEFAULT_SIGHT_RANGE_M, help="objects this close to a candidate are in its views (m)")
    p.add_argument("--gamma", type=float, default=0.3, help="exact Q's decay (the sightline Q-model's)")
    p.add_argument("--qmodel", default=None, help="also rank with this Q-model's prediction at an episode's first step")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    predictors = (*PREDICTORS, "Q-model") if args.qmodel else PREDICTORS
    qmodel = load_qmodel(args.qmodel) if args.qmodel else None
    cfg = load_config(AgentTrainConfig, args.config)
    dataset = ReverieDataset(args.data_dir or cfg.data.data_dir, observations=cfg.data.observations)
    encoder = make_text_encoder(cfg.encoder, cache_dir=default_cache_dir())
    cache: dict[str, np.ndarray] = {}
    rows: dict[str, list[np.ndarray]] = {k: [] for k in (*predictors, "exact Q", "R(A)")}
    for scan_id in args.scans or cfg.data.dev_scans:
        scene, model = dataset.scene(scan_id), dataset.sightline(scan_id)
        feats, graph = encode_scene(scene, encoder), scene.graph
        exact = q_features(graph, feats.descriptors, args.gamma).as_dict(graph)
        for v in graph.ids:
            cands = graph.neighbors(v)
            if len(cands) < 2 or v not in model.cameras:
                continue
            seen = model.observation(v).objects
            columns = feats.view(v).reshape(NUM_ELEVATIONS, NUM_HEADINGS, -1).mean(axis=0)  # (12, D): pooled as stage 1 pools
            per: dict[str, list[np.ndarray]] = {k: [] for k in rows}
            for c in cands:
                heading, _ = heading_elevation(model.cameras[v], model.cameras[c])
                observed = columns[int(round(heading / HEADING_STEP)) % NUM_HEADINGS]
                texts = guessed_views(model, seen, model.cameras[c], args.radius)
                new = sorted({t for t in texts if t not in cache})
                cache.update(zip(new, encoder.encode(new)) if new else ())
                guess = np.stack([cache[t] for t in texts]).mean(axis=0)
                for key, value in zip((*PREDICTORS, "exact Q", "R(A)"),
                                      (observed, guess, 0.5 * (observed + guess), exact[(v, c)], feats.descriptor(c))):
                    per[key].append(value)
            if qmodel is not None:
                with torch.no_grad():
                    angles = np.stack([move_angles(model.cameras[v], model.cameras[c]) for c in cands])
                    per["Q-model"] = list(QModelSession(qmodel).step(feats.view(v), None, angles).cpu().numpy())
            for key in rows:
                rows[key].append(np.stack(per[key]))
        print(f"{scan_id}: {len(rows['R(A)'])} viewpoints so far", file=sys.stderr, flush=True)
    out = {"scans": len(args.scans or cfg.data.dev_scans), "viewpoints": len(rows["R(A)"]), "radius_m": args.radius,
           "observations": str(cfg.data.observations), "gamma": args.gamma}
    for target in ("exact Q", "R(A)"):
        t, mask = padded(rows[target])
        for key in (*predictors, "R(A)"):
            s = score([(padded(rows[key])[0], t, mask)])
            out[f"{key} vs {target}"] = {"match": round(s.match, 4), "centred_cosine": round(s.centered_cosine, 4),
                                         "cosine": round(s.cosine, 4), "chance": round(s.chance_match, 4)}
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
