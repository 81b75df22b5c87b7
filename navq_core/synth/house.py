"""A seeded procedural house: rooms along a hallway, viewpoints, edges and objects.

Layout (canonical frame, before a random one of the 8 axis symmetries is applied)::

    y ^   [office][bedroom][bathroom][bedroom]             private row
      |   [============ hallway ============][staircase]   (2-floor houses)
    front door [living][dining][kitchen][laundry][garage]  public row
      +------------------------------------------------> x

The regularities a foresight model can learn: the front door opens into the living room, the
kitchen opens onto the dining room, the garage onto the laundry room, bathrooms sit
between bedrooms (some en suite) or off the hallway, bedrooms cluster along one side
(upstairs in 2-floor houses), and objects are typical of their room.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import cached_property

import networkx as nx
import numpy as np

from navq_core.graph.navgraph import NavGraph
from navq_core.scene import Scene
from navq_core.synth import catalog as cat
from navq_core.observations.synthetic import HouseVision
from navq_core.observations.view_text import object_phrase

logger = logging.getLogger(__name__)

UTILITY_PROB = 0.5  # share of houses with a laundry room + garage
OFFICE_PROB = 0.5
ENSUITE_PROB = 0.5  # a bathroom next to a bedroom gets a door into it
SKIP_HALL_DOOR_PROB = 0.5  # an en-suite bathroom / garage may lack its hallway door
OPEN_PLAN = frozenset(frozenset(p) for p in [(cat.LIVING, cat.DINING), (cat.DINING, cat.KITCHEN),
                                            (cat.LIVING, cat.KITCHEN), (cat.KITCHEN, cat.LAUNDRY),
                                            (cat.LAUNDRY, cat.GARAGE)])  # neighbours always joined by a door
DOOR_CLEARANCE_M = 0.3  # a door keeps this far from the room's corners
STAIR_LENGTH_M = 2.6  # staircase footprint along the hallway axis
STAIR_HALF_WIDTH_M = 1.4
STAIR_NODE_INSET_M = 0.7  # foot/head of the stairs, from the hallway wall
OBJECT_CLEARANCE_M = 0.6  # objects are placed at least this far from viewpoints when possible
PLACEMENT_TRIES = 20
DOOR_LINK_MAX_M = 3.2  # besides the nearest pair, a door links second-nearest nodes this close


@dataclass(frozen=True)
class HouseConfig:
    """Every knob of the generator (defaults give REVERIE-like sizes: ~30-80 viewpoints)."""

    num_floors: int | None = None  # 1 or 2; None: drawn from the seed
    two_floor_prob: float = 0.35
    room_depth: tuple[float, float] = (2.8, 4.0)  # away from the hallway (m); widths are per type (catalog)
    hallway_width: float = 1.6
    floor_height: float = 3.0
    camera_height: float = 1.5  # MP3D viewpoints sit at camera height above the floor
    viewpoint_spacing: float = 1.6  # nominal grid spacing (m); fitted to each room: edges 1.2-2.8 m, median 1.9
    wall_margin: float = 0.8  # viewpoints keep this far from walls
    jitter: float = 0.15  # uniform xy noise on grid viewpoints (m)
    diagonal_prob: float = 0.7  # chance each diagonal of a grid cell is an edge
    door_width: float = 0.9
    extra_objects: tuple[int, int] = (2, 4)  # room-typical objects besides the anchors (inclusive)
    generic_objects: tuple[int, int] = (1, 3)  # windows, pictures, lamps, ... per room (inclusive)
    visibility_range: float = 3.0  # REVERIE BBox files list objects within 3 m

    def __post_init__(self) -> None:
        if self.num_floors not in (None, 1, 2):
            raise ValueError(f"num_floors must be 1, 2 or None, got {self.num_floors}")
        if self.viewpoint_spacing <= 0 or self.visibility_range <= 0:
            raise ValueError("viewpoint_spacing and visibility_range must be > 0")


@dataclass(frozen=True)
class Room:
    room_id: str
    room_type: str
    floor: int
    bounds: tuple[float, float, float, float]  # (x_min, y_min, x_max, y_max), metres

    @property
    def center(self) -> np.ndarray:
        x0, y0, x1, y1 = self.bounds
        return np.array([(x0 + x1) / 2, (y0 + y1) / 2])


@dataclass(frozen=True)
class Door:
    """An opening between two rooms on one floor: a segment on their shared wall."""

    room_ids: tuple[str, str]
    start: tuple[float, float]
    end: tuple[float, float]

    @property
    def midpoint(self) -> np.ndarray:
        return (np.asarray(self.start) + np.asarray(self.end)) / 2


@dataclass(frozen=True)
class HouseObject:
    obj_id: str  # an integer as a string, unique within the house (REVERIE objIds are ints)
    name: str
    attributes: tuple[str, ...]
    room_id: str
    position: tuple[float, float, float]  # centre (m)
    z_range: tuple[float, float]  # absolute bottom and top (m)
    radius: float  # horizontal half-size (m)

    @property
    def words(self) -> str:
        """'white ceramic sink'."""
        return " ".join((*self.attributes, self.name))

    @property
    def phrase(self) -> str:
        """'a white ceramic sink' (how view texts name it)."""
        return object_phrase(self.name, self.attributes)


@dataclass(frozen=True)
class House:
    """A generated house: its graph, rooms, doors, objects and the scene to observe it."""

    seed: int
    name: str
    config: HouseConfig
    graph: NavGraph
    rooms: tuple[Room, ...]
    doors: tuple[Door, ...]
    objects: tuple[HouseObject, ...]
    node_room: dict[str, str]  # viewpoint id -> room id
    scene: Scene = field(repr=False)

    @property
    def num_floors(self) -> int:
        return 1 + max(r.floor for r in self.rooms)

    @cached_property
    def _rooms_by_id(self) -> dict[str, Room]:
        return {r.room_id: r for r in self.rooms}

    def room(self, room_id: str) -> Room:
        return self._rooms_by_id[room_id]

    def room_of(self, node_id: str) -> Room:
        return self._rooms_by_id[self.node_room[node_id]]

    def object(self, obj_id: str) -> HouseObject:
        return self.objects[int(obj_id)]  # ids are the objects' positions in ``objects``

    def region_codes(self) -> dict[str, str]:
        """viewpoint id -> the Matterport3D region code of its room type (the room head's labels)."""
        return {node: cat.MP3D_REGION[self.room_of(node).room_type] for node in self.node_room}

    def room_links(self) -> set[frozenset[str]]:
        """Pairs of room ids joined by a graph edge (through a door or the stairs)."""
        links = set()
        for a, b in self.graph.nx.edges:
            if self.node_room[a] != self.node_room[b]:
                links.add(frozenset((self.node_room[a], self.node_room[b])))
        return links

    @cached_property
    def _seen_from(self) -> dict[str, frozenset[str]]:
        seen: dict[str, set[str]] = {o.obj_id: set() for o in self.objects}
        for n in self.graph.ids:
            for o in self.scene.observation(n).objects:
                seen[o.obj_id].add(n)
        return {k: frozenset(v) for k, v in seen.items()}

    def goal_viewpoints(self, obj_id: str) -> frozenset[str]:
        """Viewpoints from which the object is visible (REVERIE's success set)."""
        return self._seen_from[obj_id]


# ----------------------------------------------------------------------------- programme
def _bedroom_wing(rng: np.random.Generator, n_bedrooms: int) -> list[str]:
    """Bedrooms in a row with one bathroom between (or after) them."""
    wing = [cat.BEDROOM] * n_bedrooms
    wing.insert(int(rng.integers(1, n_bedrooms + 1)), cat.BATHROOM)
    return wing


def _programme(rng: np.random.Generator, num_floors: int) -> list[tuple[list[str], list[str]]]:
    """Room types per floor, as (public row, private row), each from the entrance on."""
    public = [cat.LIVING] + ([cat.DINING, cat.KITCHEN] if rng.random() < 0.5 else [cat.KITCHEN, cat.DINING])
    if rng.random() < UTILITY_PROB:
        public += [cat.LAUNDRY, cat.GARAGE]
    office = [cat.OFFICE] if rng.random() < OFFICE_PROB else []
    if num_floors == 1:
        return [(public, office + _bedroom_wing(rng, int(rng.integers(2, 4))))]
    upper_b = [cat.BEDROOM] + ([cat.BATHROOM] if rng.random() < 0.5 else [])
    return [(public, office + [cat.BATHROOM]), (_bedroom_wing(rng, 2), upper_b)]


# ----------------------------------------------------------------------------- rooms and doors
def _hall_door(rng: np.random.Generator, room: Room, wall_y: float, width: float) -> tuple[tuple, tuple]:
    x0, _, x1, _ = room.bounds
    lo, hi = x0 + DOOR_CLEARANCE_M + width / 2, x1 - DOOR_CLEARANCE_M - width / 2
    cx = rng.uniform(lo, hi) if hi > lo else (x0 + x1) / 2
    return (cx - width / 2, wall_y), (cx + width / 2, wall_y)


def _side_door(rng: np.random.Generator, west: Room, east: Room, width: float) -> tuple[tuple, tuple]:
    _, y0, wall_x, y1 = west.bounds
    lo, hi = y0 + DOOR_CLEARANCE_M + width / 2, y1 - DOOR_CLEARANCE_M - width / 2
    cy = rng.uniform(lo, hi) if hi > lo else (y0 + y1) / 2
    return (wall_x, cy - width / 2), (wall_x, cy + width / 2)


def _layout(rng: np.random.Generator, cfg: HouseConfig, num_floors: int) -> tuple[list[Room], list[Door]]:
    """Rooms and doors of every floor in the canonical frame (hallway along +x from x=0)."""
    programme = _programme(rng, num_floors)
    widths = [[np.array([rng.uniform(*cat.ROOM_SPECS[t].width) for t in row]) for row in floor] for floor in programme]
    length = max(float(w.sum()) for floor in widths for w in floor)
    hw = cfg.hallway_width
    rooms: list[Room] = []
    doors: list[Door] = []

    def add(room_type: str, floor: int, bounds: tuple[float, ...]) -> Room:
        rooms.append(Room(f"r{len(rooms)}", room_type, floor, tuple(float(b) for b in bounds)))
        return rooms[-1]

    for floor, (rows, row_widths) in enumerate(zip(programme, widths)):
        hall = add(cat.HALLWAY, floor, (0.0, 0.0, length, hw))
        for side, (types, ws) in enumerate(zip(rows, row_widths)):
            depth = rng.uniform(*cfg.room_depth)
            y0, y1, wall_y = (-depth, 0.0, 0.0) if side == 0 else (hw, hw + depth, hw)
            edges_x = np.concatenate([[0.0], np.cumsum(ws)])
            row = [add(t, floor, (edges_x[i], y0, edges_x[i + 1], y1)) for i, t in enumerate(types)]
            doors += _row_doors(rng, cfg, hall, row, wall_y)
        if num_floors > 1:
            stair = add(cat.STAIRCASE, floor, (length, hw / 2 - STAIR_HALF_WIDTH_M, length + STAIR_LENGTH_M,
                                               hw / 2 + STAIR_HALF_WIDTH_M))
            doors.append(Door((hall.room_id, stair.room_id), (length, hw / 2 - cfg.door_width / 2),
                              (length, hw / 2 + cfg.door_width / 2)))
    return rooms, doors


def _row_doors(rng: np.random.Generator, cfg: HouseConfig, hall: Room, row: list[Room], wall_y: float) -> list[Door]:
    """Doors between row neighbours (open plan, en suite) and from each room to the hallway."""
    doors, inner = [], set()
    for west, east in zip(row, row[1:]):
        pair = frozenset((west.room_type, east.room_type))
        ensuite = pair == {cat.BEDROOM, cat.BATHROOM} and rng.random() < ENSUITE_PROB
        if pair in OPEN_PLAN or ensuite:
            doors.append(Door((west.room_id, east.room_id), *_side_door(rng, west, east, cfg.door_width)))
            inner.update((west.room_id, east.room_id))
    for room in row:
        optional = room.room_type in (cat.BATHROOM, cat.GARAGE) and room.room_id in inner
        if not (optional and rng.random() < SKIP_HALL_DOOR_PROB):
            doors.append(Door((hall.room_id, room.room_id), *_hall_door(rng, room, wall_y, cfg.door_width)))
    return doors


# ----------------------------------------------------------------------------- viewpoints and edges
def _grid(rng: np.random.Generator, cfg: HouseConfig, room: Room) -> np.ndarray:
    """(ny, nx, 2) jittered grid of viewpoint positions, about cfg.viewpoint_spacing apart."""
    x0, y0, x1, y1 = room.bounds
    axes = []
    for lo, hi in ((x0, x1), (y0, y1)):
        span = hi - lo - 2 * cfg.wall_margin
        n = int(np.floor(max(span, 0.0) / cfg.viewpoint_spacing + 0.5)) + 1
        axes.append(np.linspace(lo + cfg.wall_margin, hi - cfg.wall_margin, n) if n > 1 else np.array([(lo + hi) / 2]))
    xs, ys = np.meshgrid(*axes)
    return np.stack([xs, ys], axis=-1) + rng.uniform(-cfg.jitter, cfg.jitter, size=(*xs.shape, 2))


def _grid_edges(rng: np.random.Generator, cfg: HouseConfig, index: np.ndarray) -> list[tuple[int, int]]:
    """4-neighbour edges of a grid of node indices, plus random diagonals."""
    ny, nx_ = index.shape
    edges = [(index[i, j], index[i, j + 1]) for i in range(ny) for j in range(nx_ - 1)]
    edges += [(index[i, j], index[i + 1, j]) for i in range(ny - 1) for j in range(nx_)]
    for i in range(ny - 1):
        for j in range(nx_ - 1):
            for diagonal in ((index[i, j], index[i + 1, j + 1]), (index[i, j + 1], index[i + 1, j])):
                if rng.random() < cfg.diagonal_prob:
                    edges.append(diagonal)
    return [(int(a), int(b)) for a, b in edges]


def _viewpoints(rng: np.random.Generator, cfg: HouseConfig, rooms: list[Room],
                doors: list[Door]) -> tuple[np.ndarray, list[str], list[tuple[int, int]]]:
    """Positions (N, 3), owning room ids and undirected edges (node index pairs)."""
    xy: list[np.ndarray] = []
    z: list[float] = []
    owner: list[str] = []
    edges: list[tuple[int, int]] = []
    stair_nodes: dict[int, int] = {}  # floor -> the node at the foot / head of the stairs

    def add(room: Room, points: np.ndarray, height: float) -> np.ndarray:
        start = len(owner)
        xy.extend(points.reshape(-1, 2))
        z.extend([height] * (points.size // 2))
        owner.extend([room.room_id] * (points.size // 2))
        return np.arange(start, len(owner)).reshape(points.shape[:-1])

    for room in rooms:
        height = room.floor * cfg.floor_height + cfg.camera_height
        if room.room_type == cat.STAIRCASE:
            x0, y0, _, y1 = room.bounds
            stair_nodes[room.floor] = int(add(room, np.array([[x0 + STAIR_NODE_INSET_M, (y0 + y1) / 2]]), height)[0])
        else:
            edges += _grid_edges(rng, cfg, add(room, _grid(rng, cfg, room), height))
    pos = np.column_stack([np.array(xy), np.array(z)])
    owner_arr = np.array(owner)
    for door in doors:
        edges += _door_edges(pos, [np.flatnonzero(owner_arr == rid) for rid in door.room_ids], door.midpoint)
    if stair_nodes:  # a landing half-way up, at the far end of the staircase
        stair = next(r for r in rooms if r.room_type == cat.STAIRCASE and r.floor == 0)
        landing = np.array([[stair.bounds[2] - STAIR_NODE_INSET_M, stair.center[1], cfg.floor_height / 2 + cfg.camera_height]])
        pos = np.vstack([pos, landing])
        owner.append(stair.room_id)
        edges += [(stair_nodes[0], len(pos) - 1), (len(pos) - 1, stair_nodes[1])]
    return pos, owner, edges


def _door_edges(pos: np.ndarray, sides: list[np.ndarray], mid: np.ndarray) -> list[tuple[int, int]]:
    """The nearest node on each side of a door, linked; and the second-nearest of one side
    linked to the nearest of the other when that edge is short."""
    near = [ids[np.argsort(np.linalg.norm(pos[ids, :2] - mid, axis=1), kind="stable")[:2]] for ids in sides]
    pairs = [(near[0][0], near[1][0])] + [(near[0][0], b) for b in near[1][1:]] + [(a, near[1][0]) for a in near[0][1:]]
    return [(int(a), int(b)) for k, (a, b) in enumerate(pairs)
            if k == 0 or np.linalg.norm(pos[a] - pos[b]) <= DOOR_LINK_MAX_M]


# ----------------------------------------------------------------------------- objects
def _place(rng: np.random.Generator, room: Room, radius: float, taken: np.ndarray) -> np.ndarray:
    """A centre inside the room, clear of viewpoints/objects in ``taken`` (K, 2) if possible."""
    x0, y0, x1, y1 = room.bounds
    best, best_clear = None, -np.inf
    for _ in range(PLACEMENT_TRIES):
        p = np.array([rng.uniform(x0 + min(radius, (x1 - x0) / 2), x1 - min(radius, (x1 - x0) / 2)),
                      rng.uniform(y0 + min(radius, (y1 - y0) / 2), y1 - min(radius, (y1 - y0) / 2))])
        clear = np.min(np.linalg.norm(taken - p, axis=1)) if len(taken) else np.inf
        if clear >= OBJECT_CLEARANCE_M:
            return p
        if clear > best_clear:
            best, best_clear = p, clear
    return best


def _pick(rng: np.random.Generator, pool: tuple[cat.ObjectSpec, ...], count: tuple[int, int]) -> list[cat.ObjectSpec]:
    k = min(len(pool), int(rng.integers(count[0], count[1] + 1)))
    return [pool[i] for i in sorted(rng.choice(len(pool), size=k, replace=False))] if k else []


def _objects(rng: np.random.Generator, cfg: HouseConfig, rooms: list[Room], doors: list[Door],
             pos: np.ndarray, owner: list[str]) -> list[HouseObject]:
    """Room-typical and generic objects, a door object per door, and the front door (in the
    living room, so the entrance is a cue for it)."""
    objects: list[HouseObject] = []
    by_id = {r.room_id: r for r in rooms}

    def add(spec: cat.ObjectSpec, room: Room, xy: np.ndarray) -> None:
        base = room.floor * cfg.floor_height
        attrs = tuple(str(rng.choice(pool)) for pool in spec.attribute_pools)
        z0, z1 = base + spec.z_range[0], base + spec.z_range[1]
        objects.append(HouseObject(str(len(objects)), spec.name, attrs, room.room_id,
                                   (float(xy[0]), float(xy[1]), (z0 + z1) / 2), (z0, z1), spec.radius))

    owner_arr = np.array(owner)
    for room in rooms:
        room_spec = cat.ROOM_SPECS[room.room_type]
        specs = [*room_spec.anchors, *_pick(rng, room_spec.extras, cfg.extra_objects),
                 *_pick(rng, cat.GENERIC_OBJECTS, cfg.generic_objects if room.room_type != cat.STAIRCASE else (0, 1))]
        taken = pos[owner_arr == room.room_id, :2]
        for spec in specs:
            xy = _place(rng, room, spec.radius, taken)
            taken = np.vstack([taken, xy])
            add(spec, room, xy)
    for door in doors:  # just inside the first room, so it is seen from both sides
        room = by_id[door.room_ids[0]]
        add(cat.DOOR, room, door.midpoint + 0.02 * np.sign(room.center - door.midpoint) * _wall_normal(door))
    living = next(r for r in rooms if r.room_type == cat.LIVING)  # the entrance: on its outer (x = 0) wall
    add(cat.FRONT_DOOR, living, np.array([living.bounds[0] + 0.02, living.center[1]]))
    return objects


def _wall_normal(door: Door) -> np.ndarray:
    return np.array([1.0, 0.0]) if door.start[0] == door.end[0] else np.array([0.0, 1.0])


# ----------------------------------------------------------------------------- symmetry
def _symmetry(rng: np.random.Generator) -> Callable[[np.ndarray], np.ndarray]:
    """A random one of the 8 axis symmetries of the plane, as a function on (..., 2) arrays."""
    flip = rng.choice([-1.0, 1.0], size=2)
    swap = bool(rng.random() < 0.5)

    def apply(xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=float) * flip
        return xy[..., ::-1] if swap else xy

    return apply


def _transformed(sym: Callable[[np.ndarray], np.ndarray], rooms: list[Room], doors: list[Door], pos: np.ndarray,
                 objects: list[HouseObject]) -> tuple[list[Room], list[Door], np.ndarray, list[HouseObject]]:
    def box(b: tuple[float, ...]) -> tuple[float, ...]:
        c = sym(np.array([[b[0], b[1]], [b[2], b[3]]]))
        return (*map(float, c.min(axis=0)), *map(float, c.max(axis=0)))

    def pt(p) -> tuple[float, float]:
        return tuple(float(v) for v in sym(p[:2]))

    rooms = [replace(r, bounds=box(r.bounds)) for r in rooms]
    doors = [replace(d, start=pt(d.start), end=pt(d.end)) for d in doors]
    pos = np.column_stack([sym(pos[:, :2]), pos[:, 2]])
    objects = [replace(o, position=(*pt(o.position), o.position[2])) for o in objects]
    return rooms, doors, pos, objects


# ----------------------------------------------------------------------------- entry point
def house_name(seed: int) -> str:
    return f"synth_{seed:04d}"


def generate_house(seed: int, config: HouseConfig | None = None) -> House:
    """Generate the house of a seed (same seed and config -> identical house).

    Uses its own ``np.random.default_rng(seed)``; the global RNG is never read or seeded.
    """
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    cfg = config or HouseConfig()
    rng = np.random.default_rng(seed)
    drawn_floors = 2 if rng.random() < cfg.two_floor_prob else 1  # always drawn, so forcing floors changes little else
    num_floors = cfg.num_floors or drawn_floors
    rooms, doors = _layout(rng, cfg, num_floors)
    pos, owner, edges = _viewpoints(rng, cfg, rooms, doors)
    objects = _objects(rng, cfg, rooms, doors, pos, owner)
    rooms, doors, pos, objects = _transformed(_symmetry(rng), rooms, doors, pos, objects)

    name = house_name(seed)
    ids = [f"{name}_v{k:03d}" for k in range(len(pos))]
    floor_of = {r.room_id: r.floor for r in rooms}
    graph = NavGraph(ids, pos, [(ids[a], ids[b]) for a, b in edges], name=name,
                     metadata={n: {"room": rid, "floor": floor_of[rid]} for n, rid in zip(ids, owner)})
    assert nx.is_strongly_connected(graph.nx), f"{name}: generated graph is not connected"
    node_room = dict(zip(ids, owner))
    vision = HouseVision(graph, rooms, doors, objects, node_room, cfg.visibility_range)
    logger.debug("generated %s: %d floors, %d rooms, %d viewpoints", name, num_floors, len(rooms), len(ids))
    return House(seed, name, cfg, graph, tuple(rooms), tuple(doors), tuple(objects), node_room, Scene(graph, vision.observe))
