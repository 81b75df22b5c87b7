"""The encoder interfaces every text / image encoder in navq implements.

A :class:`TextEncoder` turns strings into L2-normalised float32 rows; an
:class:`ImageEncoder` turns HxWx3 uint8 images into the same kind of rows. Also the small
helpers the concrete encoders share (input checks, normalisation, batching, progress bar).
"""

from __future__ import annotations

import logging
from abc import ABC, abstractmethod
from collections.abc import Iterator, Sequence

import numpy as np

logger = logging.getLogger(__name__)

# Show a progress bar only for big jobs: a bar per small call just clutters logs.
PROGRESS_MIN_TEXTS = 2000
# Guards the division in L2 normalisation; far below any real embedding norm.
NORM_EPS = 1e-12


class TextEncoder(ABC):
    """Strings -> (N, dim) float32 matrix with unit-length rows.

    ``name`` identifies the model *and its weights* (it is the disk-cache key), so two
    encoders with the same name must give the same vectors.
    """

    @property
    @abstractmethod
    def name(self) -> str:
        """Model id, e.g. ``"minilm-l6-v2"``, ``"hash-384"``."""

    @property
    @abstractmethod
    def dim(self) -> int:
        """Length of each embedding row."""

    @abstractmethod
    def encode(self, texts: Sequence[str]) -> np.ndarray:
        """Encode ``texts`` into a float32 (N, dim) array of L2-normalised rows."""

    def encode_tokens(self, texts: Sequence[str]) -> list[np.ndarray]:
        """Per-token embeddings: one float32 (T_i, dim) array per text.

        Rows are the model's raw token outputs (not normalised). Encoders without token
        outputs raise ``NotImplementedError``.
        """
        raise NotImplementedError(f"encoder {self.name!r} has no per-token embeddings")

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, dim={self.dim})"


class ImageEncoder(ABC):
    """HxWx3 uint8 RGB images -> (N, dim) float32 matrix with unit-length rows."""

    @property
    @abstractmethod
    def dim(self) -> int:
        """Length of each embedding row."""

    @abstractmethod
    def encode_images(self, images: Sequence[np.ndarray]) -> np.ndarray:
        """Encode ``images`` (each HxWx3 uint8, RGB) into a float32 (N, dim) array."""


def as_text_list(texts: Sequence[str]) -> list[str]:
    """Check that ``texts`` is a sequence of strings (not one string) and list it."""
    if isinstance(texts, (str, bytes)):
        raise TypeError("encode() takes a sequence of strings, got a single string: wrap it in a list")
    texts = list(texts)
    for i, text in enumerate(texts):
        if not isinstance(text, str):
            raise TypeError(f"texts[{i}] is {type(text).__name__}, expected str")
    return texts


def check_image(image: np.ndarray, index: int) -> None:
    """Raise unless ``image`` is an HxWx3 uint8 array."""
    if not isinstance(image, np.ndarray):
        raise TypeError(f"images[{index}] is {type(image).__name__}, expected a numpy array")
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"images[{index}] must be HxWx3 uint8 RGB, got {image.dtype} {image.shape}")


def l2_normalise(x: np.ndarray) -> np.ndarray:
    """Rows of ``x`` scaled to unit length, as float32."""
    x = np.asarray(x, dtype=np.float32)
    norms = np.linalg.norm(x, axis=-1, keepdims=True)
    return x / np.maximum(norms, NORM_EPS)


def empty_embeddings(dim: int) -> np.ndarray:
    """The (0, dim) result of encoding nothing."""
    return np.zeros((0, dim), dtype=np.float32)


def iter_batches(n: int, batch_size: int, desc: str) -> Iterator[slice]:
    """Slices covering range(n) in steps of ``batch_size``, with a tqdm bar for big jobs."""
    assert batch_size > 0, f"batch_size must be positive, got {batch_size}"
    starts = range(0, n, batch_size)
    if n > PROGRESS_MIN_TEXTS:
        from tqdm.auto import tqdm  # lazy: only big jobs pay for the import

        starts = tqdm(starts, desc=desc, unit="batch")
    for start in starts:
        yield slice(start, min(start + batch_size, n))
