"""The embedded synthetic world: seeded procedural houses, their observations and
REVERIE-style episodes (the default data source when no dataset is installed).

Example::

    from navq_core.synth import generate_house, make_episodes, draw_house
    house = generate_house(3)
    episodes = make_episodes(house, 5, seed=0)
    draw_house(house, "/tmp/house3.png", episodes[0])
"""

from navq_core.synth.draw import describe_house, draw_house
from navq_core.synth.episodes import (
    SPLITS,
    TEST_UNSEEN_SEEDS,
    TRAIN_SEEDS,
    UNSEEN_SEEDS,
    VAL_SEEN_SEEDS,
    VAL_UNSEEN_SEEDS,
    iter_split,
    make_episodes,
    split_seeds,
)
from navq_core.synth.house import Door, House, HouseConfig, HouseObject, Room, generate_house, house_name

__all__ = [
    "SPLITS",
    "TEST_UNSEEN_SEEDS",
    "TRAIN_SEEDS",
    "UNSEEN_SEEDS",
    "VAL_SEEN_SEEDS",
    "VAL_UNSEEN_SEEDS",
    "Door",
    "House",
    "HouseConfig",
    "HouseObject",
    "Room",
    "describe_house",
    "draw_house",
    "generate_house",
    "house_name",
    "iter_split",
    "make_episodes",
    "split_seeds",
]
