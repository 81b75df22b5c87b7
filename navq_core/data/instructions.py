"""Templated REVERIE-style instructions on the training scans (DESIGN.md "Augmented instructions").

For a target object of a scan (its BBox name and the goal viewpoints that see it, as
REVERIE defines them), the generator writes instructions such as::

    Go to the bathroom on the second floor and clean the sink next to the mirror
    Upstairs, water the plant by the window
    There is a towel in the laundry room. Fold it

from five ingredients: the object's name, the room of the goal viewpoint (the Matterport3D
region label of ``rooms/viewpoint_rooms.json``; unlabelled or junk regions give room-less
templates), the floor (the scan's viewpoint heights clustered into levels, see
:func:`scan_levels`), one or two nearby objects (other BBox objects visible at the goal
viewpoint) and a verb suited to the object (:data:`VERBS`, with a generic fallback). The
path is a metric shortest path on the navigation graph from a start 4-7 hops away to that
goal viewpoint, like REVERIE's; the heading is random.

The output is a list of entries in exactly ``REVERIE_train.json``'s format, so
:class:`navq_core.data.reverie.ReverieDataset` reads it like a real split::

    {"id": "<path_id>_<objId>", "path_id": int, "objId": int, "scan": str,
     "path": [start, ..., goal], "heading": float, "instructions": [str, ...]}

Generated entries are marked by their ``path_id``: :data:`GENERATED_PATH_ID_OFFSET` and up,
far beyond REVERIE's (at most 7,323 in train). Room labels are training supervision: only
this generator reads them, nothing at test time does.

Generation is pure and seeded: each scan draws from its own generator seeded by
``(seed, crc32(scan))``, so the same seed gives the same entries, and excluding a scan
leaves the other scans' entries unchanged (only their ``path_id`` numbering shifts).
Excluded scans (the dev-unseen ones) are refused, never generated::

    ds = ReverieDataset("../shared/data/reverie")
    gen = InstructionGenerator(ds, load_room_labels(ds.root), exclude_scans={"1pXnuDYAj8r"})
    entries = gen.generate(["17DRP5sb8fy"], AugmentConfig(seed=0))
"""

from __future__ import annotations

import logging
import math
import zlib
from collections import Counter
from dataclasses import dataclass
from typing import Any, Iterable, Sequence

import numpy as np

from navq_core.data.reverie import ReverieDataset
from navq_core.errors import NavqInputError

logger = logging.getLogger(__name__)

GENERATED_PATH_ID_OFFSET = 1_000_000  # generated path_ids start here: REVERIE's go up to ~7k
SAME_LEVEL_GAP_M = 0.4  # sorted viewpoint heights further apart than this start a new run (steps of a stair are ~0.6-1 m apart)
MIN_LEVEL_VIEWPOINTS = 5  # a run with fewer viewpoints is a staircase or landing, not a floor
MIN_STOREY_M = 1.8  # runs closer than this are one floor (split levels, sunken rooms); storeys are ~2.5-3.5 m apart
HEADING_DECIMALS = 2  # REVERIE's headings are rounded to 2 decimals

# Region codes without a usable name: no label, junk, "other room" (room-less templates instead).
UNNAMED_ROOMS = frozenset({"-", "Z", "z"})
# How people call each Matterport3D region category (the first name is the plainest).
ROOM_NAMES: dict[str, tuple[str, ...]] = {
    "a": ("bathroom", "washroom"), "b": ("bedroom",), "c": ("closet",), "d": ("dining room",),
    "e": ("entryway", "foyer", "lobby"), "f": ("family room",), "g": ("garage",),
    "h": ("hallway", "corridor", "hall"), "i": ("library",), "j": ("laundry room", "mudroom"),
    "k": ("kitchen",), "l": ("living room",), "m": ("meeting room", "conference room"), "n": ("lounge",),
    "o": ("office", "study"), "p": ("porch", "terrace", "deck"), "r": ("game room", "rec room"),
    "s": ("stairs", "staircase"), "t": ("toilet", "restroom"), "u": ("utility room", "tool room"),
    "v": ("tv room",), "w": ("gym", "exercise room"), "x": ("garden", "yard"), "y": ("balcony",),
    "B": ("bar",), "C": ("classroom",), "D": ("dining booth",), "S": ("spa", "sauna"),
}
ON_ROOMS = frozenset({"p", "s", "y"})  # "on the porch / stairs / balcony", "in" the others

# Names that are surfaces of the building, not objects one is sent to (never targets or landmarks).
NOT_OBJECTS = frozenset({"wall", "floor", "ceiling", "unknown", "misc", "object", "objects", "void", "remove",
                         "otherprop", "other", "stuff", "junk", "molding", "wainscotting", "trim", "baseboard"})

# Verbs by the object's head noun (its last word); anything else gets GENERIC_VERBS.
_VERB_GROUPS: tuple[tuple[tuple[str, ...], tuple[str, ...]], ...] = (
    (("picture", "painting", "photo", "poster", "frame", "art", "artwork", "portrait", "print"),
     ("straighten", "dust", "take down", "bring me")),
    (("pillow", "cushion"), ("fluff", "bring me", "pick up", "straighten")),
    (("towel", "towels", "blanket", "rug", "mat"), ("fold", "bring me", "replace", "straighten")),
    (("light", "lamp", "chandelier", "sconce", "fan"), ("turn on", "turn off", "switch off", "dust")),
    (("sink", "washbasin", "bathtub", "tub", "toilet", "shower", "bidet", "urinal"), ("clean", "wipe down", "scrub")),
    (("plant", "plants", "flower", "flowers", "tree"), ("water",)),
    (("chair", "stool", "armchair", "seat", "bench", "ottoman", "footstool"), ("move", "push in", "clean")),
    (("table", "desk", "counter", "countertop", "nightstand", "worktop"), ("wipe", "clean", "wipe down")),
    (("window", "door", "curtain", "curtains", "blinds", "shutter"), ("open", "close")),
    (("mirror", "glass"), ("clean", "wipe")),
    (("tv", "television", "monitor", "computer", "screen", "radio", "speaker"), ("turn off", "turn on", "dust")),
    (("cabinet", "drawer", "drawers", "dresser", "wardrobe", "cupboard", "refrigerator", "fridge", "oven",
      "microwave", "dishwasher", "washer", "dryer"), ("open", "close")),
    (("shelf", "shelves", "bookshelf", "bookcase", "mantel", "fireplace"), ("dust", "clean")),
    (("clothes", "shoes", "jacket", "coat", "hat", "shirt", "bag", "purse", "backpack"), ("bring me", "put away", "pick up")),
    (("bottle", "vase", "box", "book", "books", "pot", "basket", "cup", "bowl", "plate", "toiletry", "candle",
      "decoration", "statue", "sculpture", "figurine", "trinket", "clock", "container", "jar", "tray", "toy"),
     ("bring me", "pick up", "take", "move")),
    (("can", "bin", "trashcan", "wastebasket"), ("empty",)),
    (("bed",), ("make",)),
    (("sofa", "couch"), ("vacuum", "clean")),
    (("switch",), ("flip", "press")),
)
VERBS: dict[str, tuple[str, ...]] = {noun: verbs for nouns, verbs in _VERB_GROUPS for noun in nouns}
GENERIC_VERBS = ("find", "go to", "look for", "locate")

GO = ("go to", "walk to", "head to", "proceed to", "make your way to", "move to", "navigate to")
ENTER = ("enter", "go into", "walk into", "step into")
NEAR = ("next to", "near", "by", "beside", "close to")
FLOOR_WORDS = ("floor", "level")
ORDINALS = ("first", "second", "third", "fourth", "fifth", "sixth")

# Templates. Slots: {go} a GO phrase, {enter} an ENTER phrase, {room} "the kitchen",
# {in_room} "in the kitchen" / "on the porch", {floor} " on the second floor" or "",
# {act} "clean the sink", {verb} "clean", {obj} "sink", {near} " next to the mirror" or "",
# {landmark} "mirror", {verb_it} "clean it" / "turn it off". Flags say what a template
# needs: a room, a nearby object, a floor, or a specific verb ("find it" would read badly).
# (id, text, needs_room, needs_landmark, needs_floor, needs_specific_verb)
TEMPLATES: tuple[tuple[str, str, bool, bool, bool, bool], ...] = (
    ("room_go_and", "{go} {room}{floor} and {act}{near}", True, False, False, False),
    ("room_go_then", "{go} {room}{floor}, then {act}{near}", True, False, False, False),
    ("room_go_stop", "{go} {room}{floor}. {act}{near}", True, False, False, False),
    ("room_act_in", "{act}{near} {in_room}{floor}", True, False, False, False),
    ("room_in_act", "{in_room}{floor}, {act}{near}", True, False, False, False),
    ("room_please", "Please {go} {room}{floor} and {act}{near}", True, False, False, False),
    ("room_enter", "{enter} {room}{floor} and {act}{near}", True, False, False, False),
    ("room_find", "Find {room}{floor} and {act}{near}", True, False, False, False),
    ("room_there", "Head over to {room}{floor}. There, {act}{near}", True, False, False, False),
    ("room_it_is", "{act}{near}. It is {in_room}{floor}", True, False, False, False),
    ("room_need", "I need you to {act}{near} {in_room}{floor}", True, False, False, False),
    ("room_could", "Could you {go} {room}{floor} and {act}{near}?", True, False, False, False),
    ("room_please_end", "{go} {room}{floor} and {act}{near}, please", True, False, False, False),
    ("room_there_is", "There is a {obj} {in_room}{floor}{near}. {verb_it}", True, False, False, True),
    ("room_find_obj", "{go} {room}{floor} and find the {obj}{near}. {verb_it}", True, False, False, True),
    ("room_needs", "The {obj} {in_room}{floor}{near} needs attention: {verb_it}", True, False, False, True),
    ("room_with", "{go} {room}{floor} with the {landmark} and {act}", True, True, False, False),
    ("room_where", "{go} {room}{floor} where the {landmark} is and {act}", True, True, False, False),
    ("room_look", "Look {in_room}{floor} for the {obj}{near} and {verb_it}", True, False, False, True),
    ("room_once", "Once you reach {room}{floor}, {act}{near}", True, False, False, False),
    ("obj_go_it", "{go} the {obj}{near}{floor} and {verb_it}", False, False, False, True),
    ("obj_act", "{act}{near}{floor}", False, False, False, False),
    ("obj_find", "Find the {obj}{near}{floor}", False, False, False, False),
    ("obj_go", "{go} the {obj}{floor}{near}", False, False, False, False),
    ("obj_floor_lead", "{floor_lead}, {act}{near}", False, False, True, False),
    ("obj_please", "Please {act}{near}{floor}", False, False, False, False),
    ("obj_locate", "Locate the {obj}{floor}{near} and {verb_it}", False, False, False, True),
    ("obj_there_is", "There is a {obj}{near}{floor}. {verb_it}", False, False, False, True),
    ("obj_landmark", "{go} the {landmark}{floor} and {act} beside it", False, True, False, False),
    ("obj_look", "Look for the {obj}{near}{floor}, then {verb_it}", False, False, False, True),
)
TEMPLATE_IDS = tuple(t[0] for t in TEMPLATES)


@dataclass(frozen=True)
class AugmentConfig:
    """What to generate (``navq augment`` sets these from its options)."""

    per_object: int = 1  # paths per target object (each a different start)
    instructions_per_path: int = 3  # REVERIE has 3 for most paths
    min_hops: int = 4  # REVERIE's paths are mostly 4-7 hops
    max_hops: int = 7
    max_landmarks: int = 2  # nearby objects named at most
    landmark_prob: float = 0.6  # chance that an optional "next to ..." clause is written
    floor_prob: float = 0.7  # chance that an optional floor clause is written (when the floor is known)
    seed: int = 0
    path_id_offset: int = GENERATED_PATH_ID_OFFSET

    def __post_init__(self) -> None:
        if not 1 <= self.min_hops <= self.max_hops:
            raise ValueError(f"need 1 <= min_hops <= max_hops, got {self.min_hops}, {self.max_hops}")
        if self.per_object < 1 or self.instructions_per_path < 1 or self.max_landmarks < 0:
            raise ValueError("per_object and instructions_per_path must be >= 1, max_landmarks >= 0")
        if not (0.0 <= self.landmark_prob <= 1.0 and 0.0 <= self.floor_prob <= 1.0):
            raise ValueError("landmark_prob and floor_prob must be in [0, 1]")


@dataclass(frozen=True)
class Target:
    """An object to send the agent to: REVERIE's goal viewpoints are those whose BBox sees it."""

    scan: str
    obj_id: str
    name: str
    goals: frozenset[str]


@dataclass(frozen=True)
class Levels:
    """The floors of a scan: level index per viewpoint (None on stairs and landings)."""

    of: dict[str, int | None]
    count: int

    def phrase_level(self, vp: str) -> int | None:
        """The viewpoint's level when a floor phrase is well defined (2+ levels), else None."""
        return self.of.get(vp) if self.count >= 2 else None


@dataclass(frozen=True)
class GeneratedPath:
    """One generated instruction-path pair group (a REVERIE item) and the templates it used."""

    entry: dict[str, Any]
    templates: tuple[str, ...]


# ----------------------------------------------------------------------------- ingredients
def room_phrases(code: str | None) -> tuple[str, ...]:
    """The names a region code is called by; () for unlabelled / junk / unknown codes."""
    if code is None or code in UNNAMED_ROOMS:
        return ()
    return ROOM_NAMES.get(code, ())


def scan_levels(heights: dict[str, float]) -> Levels:
    """Cluster viewpoint heights into floors: sorted heights split where consecutive ones are
    more than SAME_LEVEL_GAP_M apart; runs of at least MIN_LEVEL_VIEWPOINTS are floors (the
    others stairs or landings, no level), and floors closer than MIN_STOREY_M merge."""
    order = sorted(heights, key=lambda v: (heights[v], v))
    runs: list[list[str]] = []
    for vp in order:
        if runs and heights[vp] - heights[runs[-1][-1]] <= SAME_LEVEL_GAP_M:
            runs[-1].append(vp)
        else:
            runs.append([vp])
    of: dict[str, int | None] = {vp: None for vp in order}
    level, last_median = -1, -math.inf
    for run in runs:
        if len(run) < MIN_LEVEL_VIEWPOINTS:
            continue
        median = float(np.median([heights[v] for v in run]))
        if median - last_median >= MIN_STOREY_M:
            level += 1
            last_median = median
        for vp in run:
            of[vp] = level
    return Levels(of, level + 1)


def head_noun(name: str) -> str:
    return name.split()[-1] if name.split() else name


def verbs_for(name: str) -> tuple[str, ...]:
    """Verbs suited to an object name (by its last word), else GENERIC_VERBS."""
    return VERBS.get(head_noun(name.lower()), GENERIC_VERBS)


def verb_it(verb: str) -> str:
    """The verb with "it" as its object: "dust it", "turn it off", "bring it to me"."""
    if verb == "bring me":
        return "bring it to me"
    words = verb.split()
    return f"{verb} it" if len(words) == 1 else f"{' '.join(words[:-1])} it {words[-1]}"


def is_object_name(name: str) -> bool:
    return bool(name.strip()) and name.lower() not in NOT_OBJECTS and head_noun(name.lower()) not in NOT_OBJECTS


def _cap(text: str) -> str:
    return text[:1].upper() + text[1:]


# ----------------------------------------------------------------------------- generator
class InstructionGenerator:
    """Targets, paths and instructions of a REVERIE-layout folder's scans.

    Args:
        dataset: the folder (connectivity and BBox files).
        rooms: scan -> viewpoint -> region code (:func:`load_room_labels`).
        exclude_scans: scans never generated for (the dev-unseen ones); asking for one is an error.
        exclude_targets: (scan, objId) pairs never used as targets (e.g. val_seen's objects).
    """

    def __init__(self, dataset: ReverieDataset, rooms: dict[str, dict[str, str]], exclude_scans: Iterable[str] = (),
                 exclude_targets: Iterable[tuple[str, str]] = ()) -> None:
        self.ds = dataset
        self.rooms = rooms
        self.exclude_scans = frozenset(exclude_scans)
        self.exclude_targets = frozenset((s, str(o)) for s, o in exclude_targets)

    def check_scan(self, scan: str) -> None:
        if scan in self.exclude_scans:
            raise NavqInputError(f"scan {scan!r} is excluded (a dev-unseen scan): no instructions are generated for it")

    def targets(self, scan: str) -> list[Target]:
        """The scan's objects with a name and at least one goal viewpoint in the graph, by obj id."""
        self.check_scan(scan)
        graph = self.ds.graph(scan)
        names: dict[str, str] = {}
        for vp in sorted(graph.ids):
            for obj in self.ds.bbox_objects(scan, vp):
                if obj.view_indices:
                    names.setdefault(obj.obj_id, obj.name)
        out = []
        for oid in sorted(names, key=lambda o: (len(o), o)):
            goals = frozenset(v for v in self.ds.goal_viewpoints(scan, oid) if v in graph)
            if goals and is_object_name(names[oid]) and (scan, oid) not in self.exclude_targets and oid.isdigit():
                out.append(Target(scan, oid, names[oid], goals))
        return out

    def levels(self, scan: str) -> Levels:
        graph = self.ds.graph(scan)
        return scan_levels({vp: float(graph.position(vp)[2]) for vp in graph.ids})

    def starts(self, target: Target, goal: str, cfg: AugmentConfig) -> list[tuple[str, list[str]]]:
        """(start, shortest path start..goal) for starts min_hops-max_hops hops from ``goal``
        whose path sees the object first at its end (no other goal viewpoint on the way)."""
        graph = self.ds.graph(target.scan)
        hops = graph.hops[graph.idx(goal)]
        out = []
        for vp in graph.ids:
            if vp in target.goals or not cfg.min_hops <= hops[graph.idx(vp)] <= cfg.max_hops + 2:
                continue
            path = graph.shortest_path(vp, goal)
            if cfg.min_hops <= len(path) - 1 <= cfg.max_hops and not target.goals.intersection(path[:-1]):
                out.append((vp, path))
        return out

    def landmarks(self, target: Target, goal: str) -> list[str]:
        """Names of the other visible objects at the goal viewpoint (distinct, not the target's name)."""
        seen: dict[str, None] = {}
        for obj in self.ds.bbox_objects(target.scan, goal):
            if obj.view_indices and obj.obj_id != target.obj_id and obj.name != target.name and is_object_name(obj.name):
                seen.setdefault(obj.name, None)
        return list(seen)

    def generate_scan(self, scan: str, cfg: AugmentConfig) -> list[GeneratedPath]:
        """Every target's paths of one scan, path_ids unset (0); deterministic in (seed, scan)."""
        self.check_scan(scan)
        rng = np.random.default_rng([cfg.seed, zlib.crc32(scan.encode())])
        levels = self.levels(scan)
        rooms = self.rooms.get(scan, {})
        out = []
        for target in self.targets(scan):
            goals = sorted(target.goals)
            options = [(g, s, p) for g in goals for s, p in self.starts(target, g, cfg)]
            if not options:
                continue
            picks = rng.choice(len(options), size=min(cfg.per_object, len(options)), replace=False)
            for k in sorted(int(i) for i in picks):
                goal, start, path = options[k]
                texts, used = self.instructions(target, goal, start, rooms.get(goal), levels, cfg, rng)
                entry = {"id": "", "path": path, "objId": int(target.obj_id), "instructions": texts,
                         "heading": round(float(rng.uniform(0.0, 2.0 * math.pi)), HEADING_DECIMALS),
                         "scan": scan, "path_id": 0}
                out.append(GeneratedPath(entry, used))
        return out

    def generate(self, scans: Sequence[str], cfg: AugmentConfig) -> list[GeneratedPath]:
        """All scans' paths, numbered from ``cfg.path_id_offset`` in scan order."""
        out = []
        for scan in scans:
            out.extend(self.generate_scan(scan, cfg))
        number(out, cfg.path_id_offset)
        return out

    # ------------------------------------------------------------------ text
    def instructions(self, target: Target, goal: str, start: str, room_code: str | None, levels: Levels,
                     cfg: AugmentConfig, rng: np.random.Generator) -> tuple[list[str], tuple[str, ...]]:
        """``cfg.instructions_per_path`` instructions, each from a different template where possible."""
        rooms = room_phrases(room_code)
        landmarks = self.landmarks(target, goal)
        goal_level, start_level = levels.phrase_level(goal), levels.phrase_level(start)
        specific = head_noun(target.name.lower()) in VERBS
        usable = [t for t in TEMPLATES
                  if t[2] == bool(rooms) and (landmarks or not t[3]) and (goal_level is not None or not t[4])
                  and (specific or not t[5])]
        picks = rng.choice(len(usable), size=cfg.instructions_per_path, replace=len(usable) < cfg.instructions_per_path)
        verbs = verbs_for(target.name)
        verb = verbs[int(rng.integers(len(verbs)))]  # one task per path: its instructions agree on the verb
        texts, used = [], []
        for i in picks:
            tid, text, _, needs_landmark, needs_floor, _ = usable[int(i)]
            slots = self._slots(target, verb, rooms, room_code, landmarks, goal_level, start_level, needs_landmark,
                                needs_floor, cfg, rng)
            sentence = text.format(**slots)
            texts.append(". ".join(_cap(s.strip()) for s in sentence.split(". ")))
            used.append(tid)
        return texts, tuple(used)

    def _slots(self, target: Target, verb: str, rooms: tuple[str, ...], room_code: str | None, landmarks: list[str],
               goal_level: int | None, start_level: int | None, needs_landmark: bool, needs_floor: bool,
               cfg: AugmentConfig, rng: np.random.Generator) -> dict[str, str]:
        def pick(options: Sequence[str]) -> str:
            return options[int(rng.integers(len(options)))]

        room = f"the {pick(rooms)}" if rooms else "the room"
        floor = ""
        floor_lead = ""
        if goal_level is not None and (needs_floor or rng.random() < cfg.floor_prob):
            ups = start_level is not None and start_level != goal_level and rng.random() < 0.5
            if ups:
                word = "upstairs" if goal_level > start_level else "downstairs"
                floor, floor_lead = f" {word}", word
            elif goal_level < len(ORDINALS) and rng.random() < 0.7:
                where = f"on the {ORDINALS[goal_level]} {pick(FLOOR_WORDS)}"
                floor, floor_lead = f" {where}", where
            else:
                where = f"on {pick(FLOOR_WORDS)} {goal_level + 1}"
                floor, floor_lead = f" {where}", where
        near, landmark = "", ""
        if landmarks:
            n = 1 + int(rng.integers(min(cfg.max_landmarks, len(landmarks)))) if cfg.max_landmarks else 0
            chosen = [landmarks[int(i)] for i in rng.choice(len(landmarks), size=max(n, 1), replace=False)]
            landmark = chosen[0]
            if n and not needs_landmark and rng.random() < cfg.landmark_prob:
                near = f" {pick(NEAR)} " + " and ".join(f"the {c}" for c in chosen)
        return {
            "go": pick(GO), "enter": pick(ENTER), "room": room,
            "in_room": f"{'on' if room_code in ON_ROOMS else 'in'} {room}", "floor": floor,
            "floor_lead": floor_lead, "act": f"{verb} the {target.name}", "verb_it": verb_it(verb), "obj": target.name,
            "near": near, "landmark": landmark,
        }


def number(paths: list[GeneratedPath], offset: int) -> None:
    """Give each entry its path_id (offset, offset + 1, ...) and its REVERIE id ``<path_id>_<objId>``."""
    for i, p in enumerate(paths):
        p.entry["path_id"] = offset + i
        p.entry["id"] = f"{offset + i}_{p.entry['objId']}"


def summary(paths: Sequence[GeneratedPath]) -> dict[str, Any]:
    """Counts of a generated set: pairs, instructions, objects, scans, templates used."""
    return {
        "pairs": len(paths),
        "instructions": sum(len(p.entry["instructions"]) for p in paths),
        "objects": len({(p.entry["scan"], p.entry["objId"]) for p in paths}),
        "scans": len({p.entry["scan"] for p in paths}),
        "templates": dict(sorted(Counter(t for p in paths for t in p.templates).items())),
    }


__all__ = ["AugmentConfig", "GeneratedPath", "InstructionGenerator", "Levels", "Target",
           "room_phrases", "scan_levels", "summary", "verbs_for", "TEMPLATE_IDS"]
