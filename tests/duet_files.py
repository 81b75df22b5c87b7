"""Generated files in DUET's exact layout, for the image path's tests (nobody here has the real ones).

- views: one dataset per ``"<scan>_<vp>"`` of shape (36, 768 + 1000) float16 (DUET appends
  ImageNet logits after the 768 feature columns), random rows;
- objects: one dataset per viewpoint that has BBox objects, shape (K, 768 + 1000), with the
  attributes ``directions`` (K, 2: heading, elevation of the object's views), ``sizes`` (K, 2:
  its largest box's width and height in pixels) and ``obj_ids`` (K,) int: REVERIE's own objects.

    python -m tests.duet_files OUT_DIR SCAN [SCAN ...]
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from pathlib import Path

import h5py
import numpy as np

from navq_core.constants import NUM_VIEWS
from navq_core.data.reverie import ReverieDataset
from navq_core.observations.bbox import IMAGE_HEIGHT, IMAGE_WIDTH
from navq_core.observations.duet import DUET_VIEW_DIM, feature_key

REPO = Path(__file__).resolve().parents[1]
SHARED_REVERIE = REPO.parent / "shared" / "data" / "reverie"
LOGITS = 1000  # DUET's files append ImageNet logits after the feature columns
TWO_SCANS = ("gZ6f7yhEvPG", "GdvgFV5R1Z5")  # the two smallest shared train scans (8 and 12 viewpoints)


def write_duet_files(out_dir: Path, scans: Sequence[str] = TWO_SCANS, data_dir: Path = SHARED_REVERIE, dim: int = DUET_VIEW_DIM,
                     seed: int = 0) -> tuple[Path, Path]:
    """(views.hdf5, objects.hdf5) for ``scans``: random rows of DUET's shapes, REVERIE's objects."""
    out_dir.mkdir(parents=True, exist_ok=True)
    views_path, objects_path = out_dir / "views.hdf5", out_dir / "objects.hdf5"
    rng = np.random.default_rng(seed)
    ds = ReverieDataset(data_dir)
    with h5py.File(views_path, "w") as views, h5py.File(objects_path, "w") as objects:
        for scan in scans:
            scene = ds.scene(scan)
            for vp in scene.graph.ids:
                views[feature_key(scan, vp)] = rng.normal(size=(NUM_VIEWS, dim + LOGITS)).astype(np.float16)
                objs = scene.observation(vp).objects
                if not objs:
                    continue
                rows = objects.create_dataset(feature_key(scan, vp), data=rng.normal(size=(len(objs), dim + LOGITS)).astype(np.float16))
                rows.attrs["directions"] = np.array([[o.heading, o.elevation] for o in objs], np.float32)
                side = [math.sqrt(max(o.size, 1e-4)) for o in objs]
                rows.attrs["sizes"] = np.array([[s * IMAGE_WIDTH, s * IMAGE_HEIGHT] for s in side], np.float32)
                rows.attrs["obj_ids"] = np.array([int(o.obj_id) for o in objs], np.int64)
    return views_path, objects_path


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    print(*write_duet_files(Path(sys.argv[1]), sys.argv[2:] or TWO_SCANS))
