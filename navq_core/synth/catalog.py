"""What a synthetic house is made of: room types, their typical objects, floor cues.

Pure data. Rooms are recognisable only through their contents (a toilet means a
bathroom); the room type itself never appears in a view text.
"""

from __future__ import annotations

from dataclasses import dataclass

# Room types (the words instructions use).
KITCHEN = "kitchen"
DINING = "dining room"
LIVING = "living room"
BEDROOM = "bedroom"
BATHROOM = "bathroom"
HALLWAY = "hallway"
OFFICE = "office"
LAUNDRY = "laundry room"
GARAGE = "garage"
STAIRCASE = "staircase"
ROOM_TYPES = (KITCHEN, DINING, LIVING, BEDROOM, BATHROOM, HALLWAY, OFFICE, LAUNDRY, GARAGE, STAIRCASE)
# Each room type's Matterport3D region code (rooms/viewpoint_rooms.json's "labels"), so the agent's
# room-type head (navq_core.data.rooms.ROOM_CLASSES) has one set of classes for both data sources.
MP3D_REGION = {KITCHEN: "k", DINING: "d", LIVING: "l", BEDROOM: "b", BATHROOM: "a", HALLWAY: "h", OFFICE: "o",
               LAUNDRY: "j", GARAGE: "g", STAIRCASE: "s"}

COLOURS = ("white", "black", "grey", "red", "blue", "green", "yellow", "brown", "beige")
WOODS = ("wooden", "oak", "pine", "walnut")
FABRICS = ("leather", "linen", "velvet", "cotton")
HARD = ("metal", "steel", "ceramic", "plastic", "glass")
SANITARY = ("ceramic", "porcelain", "enamel")


@dataclass(frozen=True)
class ObjectSpec:
    """A kind of object: its name, vertical extent above the floor, footprint and the
    attribute pools one word is drawn from each."""

    name: str
    z_range: tuple[float, float]  # bottom and top above the floor (m)
    radius: float  # horizontal half-size (m)
    attribute_pools: tuple[tuple[str, ...], ...] = (COLOURS,)


def _spec(name: str, bottom: float, top: float, radius: float, *pools: tuple[str, ...]) -> ObjectSpec:
    return ObjectSpec(name, (bottom, top), radius, pools or (COLOURS,))


@dataclass(frozen=True)
class RoomSpec:
    """Objects a room type always has (``anchors``) and may have (``extras``)."""

    anchors: tuple[ObjectSpec, ...]
    extras: tuple[ObjectSpec, ...]
    floor_cue: str  # what an empty downward view shows
    width: tuple[float, float] = (3.0, 4.0)  # range along the hallway (m); hallway/staircase ignore it


ROOM_SPECS: dict[str, RoomSpec] = {
    KITCHEN: RoomSpec(
        (_spec("sink", 0.8, 0.95, 0.3, COLOURS, HARD), _spec("stove", 0.0, 0.9, 0.35, COLOURS, HARD),
         _spec("fridge", 0.0, 1.8, 0.4, COLOURS, HARD)),
        (_spec("cabinet", 1.4, 2.2, 0.4, COLOURS, WOODS), _spec("microwave", 0.9, 1.2, 0.25, COLOURS, HARD),
         _spec("kettle", 0.9, 1.1, 0.1, COLOURS, HARD), _spec("dishwasher", 0.0, 0.85, 0.3, COLOURS, HARD),
         _spec("breakfast bar", 0.0, 0.9, 0.6, COLOURS, WOODS), _spec("bowl", 0.9, 1.0, 0.12, COLOURS, HARD)),
        "a tiled floor", (3.0, 4.0)),
    DINING: RoomSpec(
        (_spec("dining table", 0.0, 0.75, 0.6, COLOURS, WOODS), _spec("chair", 0.0, 0.9, 0.25, COLOURS, WOODS)),
        (_spec("sideboard", 0.0, 0.9, 0.5, COLOURS, WOODS), _spec("vase", 0.75, 1.1, 0.1, COLOURS, HARD),
         _spec("chandelier", 2.1, 2.5, 0.35, COLOURS, HARD), _spec("plate", 0.75, 0.8, 0.12, COLOURS, HARD),
         _spec("candle", 0.75, 0.95, 0.05, COLOURS)),
        "a wooden floor", (3.0, 4.0)),
    LIVING: RoomSpec(
        (_spec("sofa", 0.0, 0.9, 0.8, COLOURS, FABRICS), _spec("tv", 0.5, 1.3, 0.5, COLOURS)),
        (_spec("coffee table", 0.0, 0.45, 0.5, COLOURS, WOODS), _spec("armchair", 0.0, 0.9, 0.4, COLOURS, FABRICS),
         _spec("bookshelf", 0.0, 2.0, 0.5, COLOURS, WOODS), _spec("rug", 0.0, 0.02, 0.9, COLOURS),
         _spec("fireplace", 0.0, 1.1, 0.6, COLOURS, HARD), _spec("cushion", 0.4, 0.7, 0.2, COLOURS, FABRICS)),
        "a wooden floor", (3.6, 4.8)),
    BEDROOM: RoomSpec(
        (_spec("bed", 0.0, 0.6, 0.9, COLOURS, WOODS), _spec("wardrobe", 0.0, 2.0, 0.5, COLOURS, WOODS)),
        (_spec("pillow", 0.5, 0.7, 0.25, COLOURS, FABRICS), _spec("nightstand", 0.0, 0.55, 0.25, COLOURS, WOODS),
         _spec("dresser", 0.0, 1.0, 0.45, COLOURS, WOODS), _spec("mirror", 1.0, 1.8, 0.3, COLOURS),
         _spec("blanket", 0.4, 0.6, 0.6, COLOURS, FABRICS), _spec("desk lamp", 0.55, 0.9, 0.1, COLOURS, HARD)),
        "a carpeted floor", (3.0, 4.0)),
    BATHROOM: RoomSpec(
        (_spec("toilet", 0.0, 0.8, 0.25, COLOURS, SANITARY), _spec("sink", 0.8, 0.95, 0.25, COLOURS, SANITARY)),
        (_spec("bathtub", 0.0, 0.6, 0.8, COLOURS, SANITARY), _spec("shower", 0.0, 2.1, 0.45, HARD),
         _spec("towel", 0.9, 1.4, 0.25, COLOURS, FABRICS), _spec("mirror", 1.1, 1.8, 0.3, COLOURS),
         _spec("bath mat", 0.0, 0.02, 0.35, COLOURS, FABRICS)),
        "a tiled floor", (2.2, 2.8)),
    HALLWAY: RoomSpec(
        (),
        (_spec("coat rack", 0.0, 1.8, 0.3, COLOURS, WOODS), _spec("shoe rack", 0.0, 0.5, 0.4, COLOURS, WOODS),
         _spec("console table", 0.0, 0.8, 0.4, COLOURS, WOODS), _spec("umbrella stand", 0.0, 0.6, 0.15, COLOURS, HARD)),
        "a wooden floor"),
    OFFICE: RoomSpec(
        (_spec("desk", 0.0, 0.75, 0.6, COLOURS, WOODS), _spec("swivel chair", 0.0, 1.1, 0.3, COLOURS, FABRICS)),
        (_spec("computer", 0.75, 1.2, 0.25, COLOURS), _spec("bookshelf", 0.0, 2.0, 0.5, COLOURS, WOODS),
         _spec("printer", 0.75, 1.0, 0.25, COLOURS), _spec("filing cabinet", 0.0, 1.3, 0.3, COLOURS, HARD)),
        "a carpeted floor", (2.6, 3.2)),
    LAUNDRY: RoomSpec(
        (_spec("washing machine", 0.0, 0.85, 0.3, COLOURS, HARD), _spec("dryer", 0.0, 0.85, 0.3, COLOURS, HARD)),
        (_spec("laundry basket", 0.0, 0.5, 0.25, COLOURS, FABRICS), _spec("ironing board", 0.0, 0.9, 0.5, COLOURS),
         _spec("shelf", 1.2, 1.8, 0.5, COLOURS, WOODS), _spec("detergent bottle", 0.9, 1.2, 0.08, COLOURS)),
        "a tiled floor", (2.2, 2.8)),
    GARAGE: RoomSpec(
        (_spec("car", 0.0, 1.5, 1.2, COLOURS), _spec("workbench", 0.0, 0.9, 0.6, COLOURS, WOODS)),
        (_spec("bicycle", 0.0, 1.0, 0.6, COLOURS), _spec("toolbox", 0.0, 0.4, 0.25, COLOURS, HARD),
         _spec("shelf", 1.0, 2.0, 0.5, COLOURS, HARD), _spec("lawn mower", 0.0, 0.6, 0.4, COLOURS)),
        "a concrete floor", (3.6, 4.6)),
    STAIRCASE: RoomSpec(
        (_spec("stairs", 0.0, 1.5, 0.6, WOODS), _spec("railing", 0.8, 1.1, 0.5, WOODS)),
        (),
        "steps"),
}

# Objects found in any room (REVERIE's most frequent classes are of this kind).
GENERIC_OBJECTS = (
    _spec("window", 0.9, 2.1, 0.5, COLOURS),
    _spec("picture", 1.3, 1.9, 0.3, COLOURS),
    _spec("lamp", 0.0, 1.6, 0.2, COLOURS, HARD),
    _spec("plant", 0.0, 1.0, 0.25, COLOURS),
    _spec("ceiling light", 2.3, 2.5, 0.2, COLOURS, HARD),
    _spec("clock", 1.8, 2.1, 0.15, COLOURS, HARD),
)
DOOR = _spec("door", 0.0, 2.0, 0.45, COLOURS, WOODS)  # one per opening between two rooms
FRONT_DOOR = _spec("front door", 0.0, 2.1, 0.5, COLOURS, WOODS)  # the entrance, in the living room


NON_TARGET_OBJECTS = frozenset({DOOR.name, FRONT_DOOR.name, "stairs", "railing"})  # structure, not a goal
