"""Probe: what room word could a captioner put in a node description from the objects it sees?

Issue #31 item 3 allows a room word in node descriptions, from a room classifier trained on the
training scans' Matterport3D labels and run on the observed objects only. Before building one
into an observation model, this probe measures the ceiling of such a word: a multinomial
logistic regression (torch, full batch) from a viewpoint's observed object names to its region
class (navq_core.data.rooms.ROOM_CLASSES), trained on every labelled viewpoint of the scans but
the config's dev-unseen ones and scored on those dev scans (their labels are the answer key
only; nothing at test time reads them). Features, for each observation model given:

- ``bbox``: the names of the viewpoint's own BBox objects (~3 m);
- ``sightline:R``: every object the viewpoint sees, each name binned by its distance
  (<= NEAR_BIN_M, <= MID_BIN_M, farther), so a near bed and a far one differ.

It also counts, over the dev episodes, how often the instruction names the goal viewpoint's room
(navq_core.data.instructions.ROOM_NAMES) and how often the classifier's word for the goal
viewpoint is that room: the cases where a room word could help the agent stop.

    PYTHONPATH=. python scripts/room_probe.py            # ~1 min on one core

Prints one JSON object. A probe: nothing in navq reads it.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from collections import Counter

import numpy as np
import torch
import torch.nn.functional as F

from navq_core.config import load_config
from navq_core.data.instructions import ROOM_NAMES
from navq_core.data.reverie import ReverieDataset
from navq_core.data.rooms import ROOM_CLASSES, load_room_labels, room_class
from navq_core.train.agent_train import AgentTrainConfig

NEAR_BIN_M = 2.0  # ~ the 95th percentile of BBox objects' distance to their viewpoint (the frontier's stop range)
MID_BIN_M = 4.0  # one room further
CONFIDENT_P = 0.5  # a word a captioner would say only when the classifier is at least this sure
WEIGHT_DECAY = 1e-3  # L2 on the weights: the vocabulary (~1-4k tokens) is large against ~7k viewpoints
STEPS = 300  # full-batch Adam steps; the loss is flat well before


def tokens(obs, binned: bool) -> list[str]:
    """A viewpoint's feature tokens from its observed objects."""
    out = []
    for o in obs.objects:
        name = o.name.strip().lower()
        if not binned:
            out.append(name)
        else:
            b = "near" if o.distance <= NEAR_BIN_M else ("mid" if o.distance <= MID_BIN_M else "far")
            out.append(f"{b}:{name}")
    return sorted(set(out))


def fit(x: torch.Tensor, y: torch.Tensor, classes: int, seed: int) -> torch.nn.Linear:
    torch.manual_seed(seed)
    model = torch.nn.Linear(x.shape[1], classes)
    opt = torch.optim.Adam(model.parameters(), lr=0.05)  # L2 is in the loss (WEIGHT_DECAY)
    for _ in range(STEPS):
        opt.zero_grad()
        loss = F.cross_entropy(model(x), y) + WEIGHT_DECAY * model.weight.square().sum()
        loss.backward()
        opt.step()
    return model


def binomial_se(p: float, n: int) -> float:
    return math.sqrt(p * (1 - p) / n) if n else float("nan")


def probe(ds: ReverieDataset, labels: dict, dev: set[str], binned: bool, seed: int) -> tuple[dict, dict]:
    rows: dict[bool, list[tuple[str, str, list[str], int]]] = {True: [], False: []}
    for scan in sorted(labels):
        if not ds.connectivity_path(scan).is_file():  # a labelled scan this folder has no graph of: nothing to observe
            continue
        for vp, code in sorted(labels[scan].items()):
            c = room_class(code)
            if c < 0:
                continue
            rows[scan in dev].append((scan, vp, tokens(ds.observation(scan, vp), binned), c))
    vocab = {t: i for i, t in enumerate(sorted({t for r in rows[False] for t in r[2]}))}

    def matrix(rs):
        x = torch.zeros(len(rs), len(vocab))
        for i, r in enumerate(rs):
            for t in r[2]:
                if t in vocab:
                    x[i, vocab[t]] = 1.0
        return x, torch.tensor([r[3] for r in rs])

    xtr, ytr = matrix(rows[False])
    xte, yte = matrix(rows[True])
    model = fit(xtr, ytr, len(ROOM_CLASSES), seed)
    with torch.no_grad():
        p_tr, p_te = model(xtr).softmax(-1), model(xte).softmax(-1)
    conf, pred = p_te.max(-1)
    sure = conf >= CONFIDENT_P
    majority = Counter(ytr.tolist()).most_common(1)[0][0]
    n = len(yte)
    acc = float((pred == yte).float().mean())
    sure_acc = float((pred[sure] == yte[sure]).float().mean()) if sure.any() else float("nan")
    report = {
        "train_viewpoints": len(ytr), "dev_viewpoints": n, "vocabulary": len(vocab),
        "train_accuracy": round(float((p_tr.argmax(-1) == ytr).float().mean()), 3),
        "dev_accuracy": round(acc, 3), "dev_accuracy_se": round(binomial_se(acc, n), 3),
        "dev_majority_accuracy": round(float((yte == majority).float().mean()), 3),
        f"dev_share_p_ge_{CONFIDENT_P:g}": round(float(sure.float().mean()), 3),
        f"dev_accuracy_p_ge_{CONFIDENT_P:g}": round(sure_acc, 3),
        "viewpoints_without_objects": round(sum(not r[2] for r in rows[True]) / n, 3),
    }
    predicted = {(r[0], r[1]): ROOM_CLASSES[int(k)] for r, k in zip(rows[True], pred)}
    return report, predicted


def names_room(instruction: str, code: str) -> bool:
    text = instruction.lower()
    return any(re.search(rf"\b{re.escape(name)}\b", text) for name in ROOM_NAMES.get(code, ()))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", default="config/agent_reverie_sightline.yaml", help="agent config whose data.dev_scans to hold out")
    p.add_argument("--data-dir", default=None, help="REVERIE folder with rooms/viewpoint_rooms.json (default: the config's data.data_dir)")
    p.add_argument("--observations", nargs="+", default=["bbox", "sightline:8"], help="observation models to probe")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    cfg = load_config(AgentTrainConfig, args.config)
    data_dir = args.data_dir or cfg.data.data_dir
    dev = set(cfg.data.dev_scans)
    labels = load_room_labels(data_dir)
    out: dict = {"dev_scans": len(dev), "classes": len(ROOM_CLASSES)}
    for spec in args.observations:
        ds = ReverieDataset(data_dir, spec)
        report, predicted = probe(ds, labels, dev, binned=spec != "bbox", seed=args.seed)
        episodes = ds.episodes("train", scans=dev)
        named = hit = 0
        for ep in episodes:
            goal_codes = {labels.get(ep.scan, {}).get(g) for g in ep.goal_viewpoints}
            codes = {c for c in goal_codes if c and names_room(ep.instruction, c)}
            if codes:
                named += 1
                hit += any(predicted.get((ep.scan, g)) in codes for g in ep.goal_viewpoints)
        report["dev_episodes"] = len(episodes)
        report["dev_episodes_naming_goal_room"] = named
        report["of_those_goal_word_right"] = round(hit / named, 3) if named else None
        out[spec] = report
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
