"""Inspect a synthetic house: a text description and a floor-plan PNG (matplotlib, Agg)."""

from __future__ import annotations

import logging
from collections import Counter
from pathlib import Path

import numpy as np

from navq_core.synth import catalog as cat
from navq_core.synth.house import House
from navq_core.types import Episode

logger = logging.getLogger(__name__)

ROOM_COLOURS = {
    cat.KITCHEN: "#f4a582", cat.DINING: "#fddbc7", cat.LIVING: "#b8e186", cat.BEDROOM: "#92c5de",
    cat.BATHROOM: "#80cdc1", cat.HALLWAY: "#e0e0e0", cat.OFFICE: "#c2a5cf", cat.LAUNDRY: "#dfc27d",
    cat.GARAGE: "#bababa", cat.STAIRCASE: "#fee08b",
}
PANEL_INCHES = 6.0  # width of one floor's panel
LEGEND_INCHES = 0.9  # room for the legend below the panels
TITLE_INCHES = 0.4  # ... and for the instruction above them
MAX_LISTED_OBJECTS = 8  # per room in the description
LEGEND_COLUMNS_PER_PANEL = 4  # legend entries per row that fit under one panel


def describe_house(house: House, episodes: list[Episode] | None = None) -> str:
    """Rooms, viewpoints per room, objects, edges and (given) episodes, as text."""
    g = house.graph
    n_edges = g.nx.number_of_edges() // 2
    per_room = Counter(house.node_room.values())
    lines = [f"{house.name}: {house.num_floors} floor(s), {len(house.rooms)} rooms, {len(g)} viewpoints, "
             f"{n_edges} edges (mean degree {2 * n_edges / len(g):.1f}), {len(house.objects)} objects"]
    for room in house.rooms:
        x0, y0, x1, y1 = room.bounds
        objs = [o.words for o in house.objects if o.room_id == room.room_id]
        more = f", +{len(objs) - MAX_LISTED_OBJECTS} more" if len(objs) > MAX_LISTED_OBJECTS else ""
        lines.append(f"  {room.room_id:>3} floor {room.floor} {room.room_type:<12} {x1 - x0:4.1f} x {y1 - y0:4.1f} m "
                     f"{per_room[room.room_id]:2d} viewpoints: {', '.join(objs[:MAX_LISTED_OBJECTS])}{more}")
    order = {r.room_id: i for i, r in enumerate(house.rooms)}
    links = sorted((tuple(sorted(pair, key=order.get)) for pair in house.room_links()), key=lambda p: (order[p[0]], order[p[1]]))
    lines.append("  room links: " + ", ".join(f"{house.room(a).room_type}({a})-{house.room(b).room_type}({b})"
                                              for a, b in links))
    for ep in episodes or []:
        length = sum(g.edge_length(a, b) for a, b in zip(ep.path, ep.path[1:]))
        lines.append(f"  episode {ep.instr_id}: {ep.instruction!r} start={ep.start} target={ep.target_obj_id} "
                     f"goals={len(ep.goal_viewpoints)} expert={len(ep.path) - 1} hops / {length:.1f} m")
    return "\n".join(lines)


def draw_house(house: House, path_png: str | Path, episode: Episode | None = None) -> Path:
    """Draw the floor plan (one panel per floor) to a PNG; optionally an episode's start,
    goal viewpoints, target and expert path. Returns the path written."""
    import matplotlib

    matplotlib.use("Agg")  # headless; no display needed
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch, Rectangle

    floors = house.num_floors
    bounds = np.array([r.bounds for r in house.rooms])
    aspect = (bounds[:, 3].max() - bounds[:, 1].min()) / (bounds[:, 2].max() - bounds[:, 0].min())
    height = PANEL_INCHES * float(np.clip(aspect, 0.5, 1.5)) + LEGEND_INCHES
    fig, axes = plt.subplots(1, floors, figsize=(PANEL_INCHES * floors, height), squeeze=False)
    g = house.graph
    node_floor = {n: house.room_of(n).floor for n in g.ids}
    for floor, ax in enumerate(axes[0]):
        for room in (r for r in house.rooms if r.floor == floor):
            x0, y0, x1, y1 = room.bounds
            ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, facecolor=ROOM_COLOURS[room.room_type],
                                   edgecolor="black", linewidth=1.5, zorder=0))
        for door in house.doors:
            if house.room(door.room_ids[0]).floor == floor:
                (xa, ya), (xb, yb) = door.start, door.end
                ax.plot([xa, xb], [ya, yb], color="white", linewidth=4, solid_capstyle="butt", zorder=1)
        for a, b in g.nx.edges:
            if a < b and floor in (node_floor[a], node_floor[b]):
                (xa, ya, _), (xb, yb, _) = g.position(a), g.position(b)
                style = "-" if node_floor[a] == node_floor[b] else ":"
                ax.plot([xa, xb], [ya, yb], style, color="#555555", linewidth=0.8, zorder=2)
        on_floor = [g.index[n] for n in g.ids if node_floor[n] == floor]
        ax.scatter(g.positions[on_floor, 0], g.positions[on_floor, 1], s=14, color="black", zorder=3)
        objs = np.array([o.position[:2] for o in house.objects if house.room(o.room_id).floor == floor])
        ax.scatter(objs[:, 0], objs[:, 1], s=10, marker="s", color="#8c510a", alpha=0.6, zorder=2)
        if episode is not None:
            _draw_episode(ax, house, episode, floor, node_floor)
        ax.set_title(f"{house.name} floor {floor}")
        ax.set_aspect("equal")
        ax.autoscale_view()
    types = [t for t in cat.ROOM_TYPES if any(r.room_type == t for r in house.rooms)]
    fig.legend(handles=[Patch(facecolor=ROOM_COLOURS[t], edgecolor="black", label=t) for t in types],
               loc="lower center", ncol=min(len(types), LEGEND_COLUMNS_PER_PANEL * floors), fontsize=8)
    if episode is not None:
        fig.suptitle(episode.instruction, fontsize=10)
    fig.tight_layout(rect=(0, LEGEND_INCHES / height, 1, 1 - TITLE_INCHES / height))
    path_png = Path(path_png)
    fig.savefig(path_png, dpi=100)
    plt.close(fig)
    logger.info("wrote %s", path_png)
    return path_png


def _draw_episode(ax, house: House, episode: Episode, floor: int, node_floor: dict[str, int]) -> None:
    g = house.graph
    for a, b in zip(episode.path, episode.path[1:]):
        if floor in (node_floor[a], node_floor[b]):
            (xa, ya, _), (xb, yb, _) = g.position(a), g.position(b)
            ax.plot([xa, xb], [ya, yb], color="red", linewidth=2.0, zorder=4)
    goals = np.array([g.position(n) for n in sorted(episode.goal_viewpoints) if node_floor[n] == floor]).reshape(-1, 3)
    ax.scatter(goals[:, 0], goals[:, 1], s=60, facecolors="none", edgecolors="orange", linewidths=2, zorder=5)
    if node_floor[episode.start] == floor:
        x, y, _ = g.position(episode.start)
        ax.scatter([x], [y], s=160, marker="*", color="green", zorder=6)
    if episode.target_obj_id is not None:
        target = house.object(episode.target_obj_id)
        if house.room(target.room_id).floor == floor:
            ax.scatter([target.position[0]], [target.position[1]], s=80, marker="X", color="red", zorder=6)
