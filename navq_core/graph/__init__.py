"""Navigation graphs: :class:`NavGraph`, geometry helpers and loaders."""

from navq_core.graph.geometry import angle_features, heading_elevation, view_angles, view_index
from navq_core.graph.loaders import (
    load_connectivity,
    load_connectivity_dir,
    load_geojson,
    load_graph,
    save_geojson,
)
from navq_core.graph.navgraph import DirectedEdges, NavGraph
from navq_core.graph.tmap2 import load_tmap2

__all__ = [
    "DirectedEdges",
    "NavGraph",
    "angle_features",
    "heading_elevation",
    "load_connectivity",
    "load_connectivity_dir",
    "load_geojson",
    "load_graph",
    "load_tmap2",
    "save_geojson",
    "view_angles",
    "view_index",
]
