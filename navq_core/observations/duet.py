"""``duet``: DUET's precomputed image features (HDF5), read lazily and validated.

- View features: one dataset per key ``"<scan>_<vp>"`` of shape (36, D) (D = 768 for
  ViT-B/16, 768 + 1000 when ImageNet logits are appended); the first ``feat_dim`` columns
  are used, as DUET does.
- Object features: one dataset per key of shape (K, D) with attributes ``directions``
  (K, 2: heading, elevation in radians), ``sizes`` (K, 2: box width, height in pixels) and
  ``obj_ids`` (K,). A viewpoint without a key has no objects.

An image agent sees these per view and per object; its Q-model keeps the text space of
node descriptions (the paper's "text-based prediction"), so an image scene's observations
carry both: the text observation model's view texts (for the Q-model, R(N) and the
instruction-match cues) and the image rows (for the agent's panorama encoder).
:class:`ImageObservations` names the files' model and width (what checkpoints record);
:func:`attach_duet` makes such a scene.

Example::

    image = ImageObservations("features/views.hdf5", "features/objects.hdf5", view_feat_dim=768)
    load = image.scene_loader(dataset.scene)  # scan -> its Scene with DUET's rows attached
    scene = load(scan)
"""

from __future__ import annotations

import logging
import re
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from types import TracebackType
from typing import Self

import h5py
import numpy as np

from navq_core.constants import NUM_VIEWS
from navq_core.errors import NavqInputError
from navq_core.graph.geometry import view_index
from navq_core.observations.bbox import IMAGE_HEIGHT, IMAGE_WIDTH
from navq_core.paths import relative_hint
from navq_core.scene import Scene
from navq_core.types import NodeObservation, SceneObject

logger = logging.getLogger(__name__)

ANGLE_DIMS = 2  # directions are (heading, elevation)
SIZE_DIMS = 2  # sizes are (width, height) in pixels
DUET = "duet"  # the kind's name in checkpoints: "duet:<view_model>:<view_feat_dim>"
DUET_VIEW_DIM = 768  # DUET keeps the first 768 columns (ViT-B/16's width) of rows that may carry 1000 logits more
CLIP_VIEW_MODEL_PREFIX = "clip-"  # rows of an open_clip model's image embedding: "clip-" + its open_clip name (clip-ViT-B-16)
DUET_VIEW_MODEL = "vit-b16-imagenet"  # DUET's published REVERIE rows (pth_vit_base_patch16_224_imagenet.hdf5): not a CLIP
_IMAGE_RECORD = re.compile(rf"^{DUET}:([A-Za-z0-9._-]+):([1-9][0-9]*)$")  # what a checkpoint records: duet:<view_model>:<width>
_MODEL_NAME = re.compile(r"^[A-Za-z0-9._-]+$")  # no ':' or '|': the name sits inside an observation-space tag


def clip_view_model(open_clip_model: str) -> str:
    """The view-model name of rows an open_clip model's image embedding makes (what map_bridge_node's
    clip mode announces): ``ViT-B-16`` -> ``clip-ViT-B-16``."""
    return CLIP_VIEW_MODEL_PREFIX + open_clip_model


def open_clip_model(view_model: str) -> str | None:
    """The open_clip model of ``clip-<model>`` rows (None for other image models)."""
    return view_model.removeprefix(CLIP_VIEW_MODEL_PREFIX) if view_model.startswith(CLIP_VIEW_MODEL_PREFIX) else None


def parse_image_record(record: str, source: str | Path) -> tuple[str, int]:
    """(view model, width) of a checkpoint's ``duet:<view_model>:<width>``; NavqInputError naming ``source``."""
    match = _IMAGE_RECORD.match(record)
    if match is None:
        raise NavqInputError(f"image_observations {record!r}: expected {DUET}:<view_model>:<width>", source)
    return match.group(1), int(match.group(2))


def valid_model_name(name: str) -> bool:
    """Whether an image model's name can sit in an observation-space tag."""
    return bool(_MODEL_NAME.match(name))


@dataclass(frozen=True)
class ImageObservations:
    """DUET-layout image features of a REVERIE folder's scans: where they are, and what made them.

    Args:
        view_features: the view-feature HDF5 file (``data.view_features``).
        object_features: the object-feature HDF5 file (``data.object_features``).
        view_feat_dim: columns kept per row (``data.view_feat_dim``); the agent's ``model.view_dim``.
        view_model: the image model that made the rows (``data.view_model``): checkpoints record it
            and a robot's CLIP must be the same model (:func:`clip_view_model` names open_clip's).
    """

    view_features: str
    object_features: str
    view_feat_dim: int = DUET_VIEW_DIM
    view_model: str = DUET_VIEW_MODEL

    def __post_init__(self) -> None:
        if self.view_feat_dim < 1:
            raise NavqInputError(f"view_feat_dim must be >= 1, got {self.view_feat_dim}", "data.view_feat_dim")
        if not valid_model_name(self.view_model):
            raise NavqInputError(f"view_model {self.view_model!r}: letters, digits, '.', '_' and '-' only", "data.view_model")

    @property
    def name(self) -> str:
        """What a checkpoint records, e.g. ``duet:vit-b16-imagenet:768`` (paths stay the user's)."""
        return f"{DUET}:{self.view_model}:{self.view_feat_dim}"

    def scene_loader(self, load: Callable[[str], Scene]) -> Callable[[str], Scene]:
        """scan -> ``load(scan)`` with these rows attached (:func:`attach_duet`): both files opened
        once, held by the loader, read lazily."""
        views = ViewFeatureStore(self.view_features, self.view_feat_dim)
        objects = ObjectFeatureStore(self.object_features, self.view_feat_dim)
        return lambda scan: attach_duet(load(scan), views, objects)


def feature_key(scan: str, viewpoint: str) -> str:
    """The HDF5 key DUET uses for a viewpoint."""
    return f"{scan}_{viewpoint}"


class _H5Store:
    """A lazily opened, read-only HDF5 file of feature rows (opened on first access, closed by
    close()); ``feat_dim`` keeps the first columns of each row (None: all of them)."""

    def __init__(self, path: str | Path, feat_dim: int | None = None) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise NavqInputError(f"feature file not found{relative_hint(self.path)}", self.path)
        if feat_dim is not None and feat_dim <= 0:
            raise ValueError(f"feat_dim must be positive, got {feat_dim}")
        self.feat_dim = feat_dim
        self._file: h5py.File | None = None

    def _h5(self) -> h5py.File:
        if self._file is None:
            try:
                self._file = h5py.File(self.path, "r")
            except OSError as err:
                raise NavqInputError(f"not a readable HDF5 file ({err})", self.path) from None
            logger.debug("opened %s (%d keys)", self.path, len(self._file))
        return self._file

    def __contains__(self, key: object) -> bool:
        return isinstance(key, str) and key in self._h5()

    def _dataset(self, key: str) -> h5py.Dataset:
        try:
            node = self._h5()[key]
        except KeyError:
            raise NavqInputError(f"no features for key {key!r}", self.path) from None
        if not isinstance(node, h5py.Dataset):
            raise NavqInputError(f"key {key!r} is a group, expected a dataset", self.path)
        return node

    def _float_array(self, key: str, data: np.ndarray, what: str) -> np.ndarray:
        if not np.issubdtype(data.dtype, np.number):
            raise NavqInputError(f"key {key!r}: {what} must be numeric, got dtype {data.dtype}", self.path)
        out = data.astype(np.float32)
        if not np.all(np.isfinite(out)):
            raise NavqInputError(f"key {key!r}: {what} contain NaN or infinite values", self.path)
        return out

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()


class ViewFeatureStore(_H5Store):
    """DUET's per-viewpoint view features: (36, D) float arrays keyed ``"<scan>_<vp>"``.

    Args:
        path: the HDF5 file.
        feat_dim: keep the first ``feat_dim`` columns (None: all of them).
    """

    def get(self, scan: str, viewpoint: str) -> np.ndarray:
        """The (36, feat_dim) float32 view features of a viewpoint."""
        key = feature_key(scan, viewpoint)
        ds = self._dataset(key)
        if ds.ndim != 2 or ds.shape[0] != NUM_VIEWS:
            raise NavqInputError(f"key {key!r}: expected shape ({NUM_VIEWS}, D), got {ds.shape}", self.path)
        if self.feat_dim is not None and ds.shape[1] < self.feat_dim:
            raise NavqInputError(f"key {key!r}: {ds.shape[1]} feature columns, fewer than feat_dim={self.feat_dim}", self.path)
        data = ds[:, : self.feat_dim] if self.feat_dim is not None else ds[...]
        return self._float_array(key, data, "view features")


@dataclass(frozen=True)
class ObjectFeatures:
    """DUET's object features at one viewpoint (K objects)."""

    features: np.ndarray  # (K, D) float32
    directions: np.ndarray  # (K, 2) float32: heading, elevation (radians)
    sizes: np.ndarray  # (K, 2) float32: box width, height (pixels)
    obj_ids: tuple[str, ...]

    def __len__(self) -> int:
        return len(self.obj_ids)

    def scene_objects(self, names: dict[str, str] | None = None) -> tuple[SceneObject, ...]:
        """The objects as SceneObjects (one view each: the view nearest their direction)."""
        names = names or {}
        out = []
        for k, oid in enumerate(self.obj_ids):
            heading, elevation = float(self.directions[k, 0]), float(self.directions[k, 1])
            w, h = float(self.sizes[k, 0]), float(self.sizes[k, 1])
            out.append(SceneObject(
                obj_id=oid,
                name=names.get(oid, ""),
                view_indices=(view_index(heading, elevation),),
                heading=heading,
                elevation=elevation,
                size=w * h / (IMAGE_WIDTH * IMAGE_HEIGHT),
            ))
        return tuple(out)


class ObjectFeatureStore(_H5Store):
    """DUET's per-viewpoint object features with their ``directions``/``sizes``/``obj_ids``.

    Args:
        path: the HDF5 file.
        feat_dim: keep the first ``feat_dim`` columns (None: all of them).
    """

    def get(self, scan: str, viewpoint: str) -> ObjectFeatures:
        """The objects at a viewpoint (none when the file has no key for it, as in DUET)."""
        key = feature_key(scan, viewpoint)
        if key not in self:
            return ObjectFeatures(
                np.zeros((0, self.feat_dim or 0), np.float32), np.zeros((0, ANGLE_DIMS), np.float32),
                np.zeros((0, SIZE_DIMS), np.float32), (),
            )
        ds = self._dataset(key)
        if ds.ndim != 2:
            raise NavqInputError(f"key {key!r}: expected shape (K, D), got {ds.shape}", self.path)
        if self.feat_dim is not None and ds.shape[0] > 0 and ds.shape[1] < self.feat_dim:
            raise NavqInputError(f"key {key!r}: {ds.shape[1]} feature columns, fewer than feat_dim={self.feat_dim}", self.path)
        n = ds.shape[0]
        feats = self._float_array(key, ds[:, : self.feat_dim] if self.feat_dim is not None else ds[...], "object features")
        attrs = {}
        for name, width in (("directions", ANGLE_DIMS), ("sizes", SIZE_DIMS)):
            if name not in ds.attrs:
                raise NavqInputError(f"key {key!r}: missing attribute {name!r}", self.path)
            value = np.asarray(ds.attrs[name])
            if n == 0 and value.size == 0:
                value = value.reshape(0, width)
            if value.shape != (n, width):
                raise NavqInputError(
                    f"key {key!r}: attribute {name!r} must have shape ({n}, {width}), got {value.shape}", self.path
                )
            attrs[name] = self._float_array(key, value, f"attribute {name!r}")
        if "obj_ids" not in ds.attrs:
            raise NavqInputError(f"key {key!r}: missing attribute 'obj_ids'", self.path)
        ids = np.asarray(ds.attrs["obj_ids"]).reshape(-1)
        if ids.shape != (n,):
            raise NavqInputError(f"key {key!r}: attribute 'obj_ids' must have {n} entries, got {ids.shape[0]}", self.path)
        obj_ids = tuple(v.decode() if isinstance(v, bytes) else str(v) for v in ids.tolist())
        return ObjectFeatures(feats, attrs["directions"], attrs["sizes"], obj_ids)


def attach_duet(scene: Scene, views: ViewFeatureStore, objects: ObjectFeatureStore) -> Scene:
    """A Scene like ``scene`` (text observations) whose observations also carry DUET's image rows.

    Each node keeps its view texts and description (the Q-model's text space); it gains the
    (36, D) view features, and its objects become the object file's (DUET's ``obj_ids``, each
    at the view nearest its direction, named as the text observation names it) with their
    (K, D) features. Read lazily, when a node is first observed.
    """

    def observe(node_id: str) -> NodeObservation:
        text = scene.observation(node_id)
        found = objects.get(scene.scan, node_id)  # as wide as the views: both stores keep the same feat_dim columns
        names = {o.obj_id: o.name for o in text.objects}
        return replace(text, view_features=views.get(scene.scan, node_id), objects=found.scene_objects(names),
                       object_features=found.features)

    return Scene(scene.graph, observe)
