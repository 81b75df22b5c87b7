"""REVERIE-style episodes on synthetic houses, and the seed splits.

An episode names a room and a target object ("Go to the bathroom upstairs and clean the
white sink"); its goal viewpoints are those that see the target, its expert path the
shortest path from the start to the nearest of them. Starts are chosen so the first
panorama cannot solve the task: the target is not visible and the goal is >= 2 hops and
>= 3 m away.

Splits are ranges of house seeds: ``train`` houses are never used for unseen evaluation.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator

import numpy as np

from navq_core.constants import REVERIE_MAX_STEPS
from navq_core.synth import catalog as cat
from navq_core.synth.house import House, HouseConfig, HouseObject, generate_house
from navq_core.types import Episode

logger = logging.getLogger(__name__)

TRAIN_SEEDS = range(0, 1000)
VAL_SEEN_SEEDS = range(0, 100)  # training houses, evaluated with new episodes (SPLIT_EPISODE_SEEDS)
VAL_UNSEEN_SEEDS = range(100_000, 100_100)  # far from the training seeds, so never mixed up
TEST_UNSEEN_SEEDS = range(100_100, 100_200)
UNSEEN_SEEDS = range(100_000, 100_200)  # all houses held out from training
SPLITS = {"train": TRAIN_SEEDS, "val_seen": VAL_SEEN_SEEDS, "val_unseen": VAL_UNSEEN_SEEDS,
          "test_unseen": TEST_UNSEEN_SEEDS}
SPLIT_EPISODE_SEEDS = {"train": 0, "val_seen": 1, "val_unseen": 2, "test_unseen": 3}  # val_seen != train episodes

MIN_GOAL_HOPS = 4  # REVERIE-like: expert paths of 4+ moves, so exploring beyond the first view pays
MIN_GOAL_DISTANCE_M = 5.0
MAX_GOAL_HOPS = REVERIE_MAX_STEPS - 5  # leave the agent room to explore within its step budget

TEMPLATES = (
    "Go to the {room}{where} and {verb} the {target}.",
    "{Verb} the {target} in the {room}{where}.",
    "Walk into the {room}{where} and {verb} the {target} there.",
    "Please find the {target} in the {room}{where} and {verb} it.",
    "In the {room}{where}, {verb} the {target}.",
)
VERBS = ("clean", "check", "wipe", "inspect", "fix", "look at", "dust")
FLOOR_WORDS = {0: (" downstairs", " on the ground floor"), 1: (" upstairs", " on the first floor")}


def split_seeds(split: str) -> range:
    """House seeds of a split: 'train', 'val_seen', 'val_unseen' or 'test_unseen'."""
    try:
        return SPLITS[split]
    except KeyError:
        raise ValueError(f"unknown split {split!r}; choose from {sorted(SPLITS)}") from None


def _group(house: House, obj: HouseObject) -> tuple[str, int]:
    """What an instruction says about the place of an object: room type (and floor)."""
    room = house.room(obj.room_id)
    return room.room_type, room.floor if house.num_floors > 1 else 0


def _min_attributes(house: House, obj: HouseObject) -> int | None:
    """How many leading attributes single the object out among same-named objects of its
    room group (0: the name alone does), or None if nothing does."""
    peers = [o for o in house.objects if o.name == obj.name and _group(house, o) == _group(house, obj)]
    for k in range(len(obj.attributes) + 1):
        if sum(o.attributes[:k] == obj.attributes[:k] for o in peers) == 1:
            return k
    return None


def _valid_starts(house: House, goals: frozenset[str]) -> tuple[list[str], dict[str, str]]:
    """Starts that satisfy the episode rules, and each start's nearest goal."""
    g = house.graph
    goal_idx = np.array(sorted(g.index[n] for n in goals))
    dist = g.distances[:, goal_idx]  # (N, G)
    nearest = goal_idx[np.argmin(dist, axis=1)]
    starts, nearest_goal = [], {}
    for i, node in enumerate(g.ids):
        goal = g.ids[nearest[i]]
        if node in goals or dist[i].min() < MIN_GOAL_DISTANCE_M:
            continue
        hops = len(g.shortest_path(node, goal)) - 1
        if MIN_GOAL_HOPS <= hops <= MAX_GOAL_HOPS:
            starts.append(node)
            nearest_goal[node] = goal
    return starts, nearest_goal


def _instruction(house: House, obj: HouseObject, target: str, rng: np.random.Generator) -> str:
    room_type, floor = _group(house, obj)
    where = str(rng.choice(FLOOR_WORDS[floor])) if house.num_floors > 1 else ""
    verb = str(rng.choice(VERBS))
    return str(rng.choice(TEMPLATES)).format(room=room_type, where=where, verb=verb, Verb=verb.capitalize(),
                                             target=target)


def make_episodes(house: House, n: int, seed: int = 0) -> list[Episode]:
    """``n`` episodes on a house (deterministic in (house.seed, seed)).

    Raises:
        ValueError: if the house has no object that makes a valid episode.
    """
    rng = np.random.default_rng([house.seed, seed])
    candidates = []  # (object, goals, starts, nearest goal)
    for obj in house.objects:
        if obj.name in cat.NON_TARGET_OBJECTS:
            continue
        goals = house.goal_viewpoints(obj.obj_id)
        starts, nearest = _valid_starts(house, goals) if goals else ([], {})
        if starts and _min_attributes(house, obj) is not None:
            candidates.append((obj, goals, starts, nearest))
    if not candidates:
        raise ValueError(f"{house.name}: no object makes a valid episode")
    episodes = []
    for k in range(n):
        obj, goals, starts, nearest = candidates[int(rng.integers(len(candidates)))]
        start = starts[int(rng.integers(len(starts)))]
        n_attrs = int(rng.integers(_min_attributes(house, obj), len(obj.attributes) + 1))  # sometimes more than needed
        target = " ".join((*obj.attributes[:n_attrs], obj.name))
        episodes.append(Episode(
            instr_id=f"synth{house.seed}_{k}_0", scan=house.name, start=start,
            heading=float(rng.uniform(0.0, 2 * np.pi)), instruction=_instruction(house, obj, target, rng),
            path=tuple(house.graph.shortest_path(start, nearest[start])), goal_viewpoints=goals,
            target_obj_id=obj.obj_id, room=house.room(obj.room_id).room_type))
    logger.debug("%s: %d episodes from %d candidate targets", house.name, n, len(candidates))
    return episodes


def iter_split(split: str, episodes_per_house: int = 5, max_houses: int | None = None,
               config: HouseConfig | None = None) -> Iterator[tuple[House, list[Episode]]]:
    """Houses of a split with their episodes, in seed order."""
    seeds = split_seeds(split)
    for seed in seeds[:max_houses]:
        house = generate_house(seed, config)
        yield house, make_episodes(house, episodes_per_house, SPLIT_EPISODE_SEEDS[split])
