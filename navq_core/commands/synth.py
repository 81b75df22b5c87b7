"""``navq synth``: generate, describe and draw one synthetic house.

Examples::

    navq synth --seed 3 --describe
    navq synth --seed 3 --episodes 5 --describe --png /tmp/house3.png
    navq synth --seed 100000 --geojson house.geojson   # a Nav2 route graph for map_bridge_node (README, "Run it on your robot")
"""

from __future__ import annotations

import argparse

from navq_core.errors import NavqInputError


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser("synth", help="generate, describe and draw a synthetic house",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seed", type=int, default=0, help="house seed (>= 0); the same seed gives the same house")
    parser.add_argument("--floors", type=int, choices=(1, 2), default=None,
                        help="force 1 or 2 floors (default: drawn from the seed)")
    parser.add_argument("--episodes", type=int, default=0, metavar="N", help="also generate N REVERIE-style episodes")
    parser.add_argument("--episode-seed", type=int, default=0, help="seed of the episodes (with the house seed)")
    parser.add_argument("--describe", action="store_true", help="print rooms, viewpoints, objects, links and episodes")
    parser.add_argument("--png", default=None, metavar="FILE",
                        help="write the floor plan to this PNG (with the first episode, if any)")
    parser.add_argument("--geojson", default=None, metavar="FILE",
                        help="write the house's waypoint graph as a Nav2 route-graph GeoJSON (map_bridge_node's map; "
                             "metadata.class per waypoint: its room type)")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> dict:
    from navq_core.synth import describe_house, draw_house, generate_house, make_episodes
    from navq_core.synth.house import HouseConfig

    if args.seed < 0:
        raise NavqInputError(f"--seed must be >= 0, got {args.seed}")
    if args.episodes < 0:
        raise NavqInputError(f"--episodes must be >= 0, got {args.episodes}")
    house = generate_house(args.seed, HouseConfig(num_floors=args.floors))
    episodes = make_episodes(house, args.episodes, args.episode_seed) if args.episodes else []
    if args.describe:
        print(describe_house(house, episodes))
    png = str(draw_house(house, args.png, episodes[0] if episodes else None)) if args.png else None
    geojson = None
    if args.geojson:
        from navq_core.robot.house_map import save_house_map

        geojson = str(save_house_map(house, args.geojson))
    return {
        "seed": args.seed, "scan": house.name, "floors": house.num_floors, "rooms": len(house.rooms),
        "nodes": len(house.graph), "edges": house.graph.nx.number_of_edges() // 2, "objects": len(house.objects),
        "episodes": len(episodes), "png": png, "geojson": geojson,
    }
