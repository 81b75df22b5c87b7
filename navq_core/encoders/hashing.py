"""A cheap, deterministic text encoder: signed feature hashing of words and word bigrams.

No model and no torch, so it serves unit tests and quick runs. Texts that share words get
similar vectors; the hash is blake2b, so vectors are the same in every process (Python's
``hash()`` is salted per process).
"""

from __future__ import annotations

import hashlib
import logging
import re
from collections.abc import Sequence
from functools import lru_cache

import numpy as np

from navq_core.encoders.base import TextEncoder, as_text_list, empty_embeddings, iter_batches, l2_normalise

logger = logging.getLogger(__name__)

HASH_DEFAULT_DIM = 384  # same width as MiniLM, so the two are drop-in replacements
# The name ("hash-<dim>") is the disk-cache key: rename it if the features below change.
# Bigrams add a little word-order signal but must not outweigh shared words.
BIGRAM_WEIGHT = 0.5
# Texts with no word at all still need a unit vector; this feature stands in for them.
EMPTY_FEATURE = "<empty>"
# Each feature is spread over this many signed slots, so one hash collision between two
# unrelated words moves their similarity by 1/NUM_PROBES of what a single slot would.
NUM_PROBES = 4
HASH_BATCH_SIZE = 1024  # only sets the progress-bar granularity; the encoder has no model
# Function words that would otherwise dominate short instructions ("go to the ... and the ...").
STOP_WORDS = frozenset("a an the and or of to is are be it its this that there then".split())
# Lower-cased runs of letters/digits: splits punctuation and REVERIE's "dining#chair".
_WORD_RE = re.compile(r"[^\W_]+")


def tokenize(text: str) -> list[str]:
    """Lower-cased words of ``text`` (punctuation, '#' and '_' split words)."""
    return _WORD_RE.findall(text.lower())


def content_words(words: list[str]) -> list[str]:
    """``words`` without :data:`STOP_WORDS`, unless that would leave nothing."""
    return [w for w in words if w not in STOP_WORDS] or words


@lru_cache(maxsize=1 << 18)  # vocabularies are small; hashing each feature once is enough
def _feature_hashes(feature: str) -> tuple[int, ...]:
    """NUM_PROBES independent 64-bit hashes of ``feature``."""
    digest = hashlib.blake2b(feature.encode("utf-8"), digest_size=8 * NUM_PROBES).digest()
    return tuple(int.from_bytes(digest[8 * i : 8 * i + 8], "little") for i in range(NUM_PROBES))


class HashTextEncoder(TextEncoder):
    """Bag of hashed content words (+ weighted bigrams of them), signed, L2-normalised."""

    def __init__(self, dim: int = HASH_DEFAULT_DIM) -> None:
        if not isinstance(dim, int) or dim <= 0:
            raise ValueError(f"hash encoder dim must be a positive int, got {dim!r}")
        self._dim = dim

    @property
    def name(self) -> str:
        return f"hash-{self._dim}"

    @property
    def dim(self) -> int:
        return self._dim

    def _add(self, row: np.ndarray, feature: str, weight: float) -> None:
        for h in _feature_hashes(feature):
            sign = 1.0 if (h >> 63) & 1 else -1.0  # top bit: sign; signed hashing cancels collisions
            row[h % self._dim] += sign * weight

    def _vector(self, words: list[str]) -> np.ndarray:
        row = np.zeros(self._dim, dtype=np.float32)
        if not words:
            self._add(row, EMPTY_FEATURE, 1.0)
        for word in words:
            self._add(row, word, 1.0)
        for first, second in zip(words, words[1:]):
            self._add(row, f"{first} {second}", BIGRAM_WEIGHT)
        if not row.any():  # every feature cancelled out (a rare collision): fall back
            self._add(row, EMPTY_FEATURE, 1.0)
        return row

    def encode(self, texts: Sequence[str]) -> np.ndarray:
        texts = as_text_list(texts)
        if not texts:
            return empty_embeddings(self._dim)
        unique = list(dict.fromkeys(texts))  # repeated texts are hashed once
        table = np.empty((len(unique), self._dim), dtype=np.float32)  # (U, dim)
        for batch in iter_batches(len(unique), HASH_BATCH_SIZE, desc=self.name):
            for i in range(batch.start, batch.stop):
                table[i] = self._vector(content_words(tokenize(unique[i])))
        row_of = {t: i for i, t in enumerate(unique)}
        return l2_normalise(table)[[row_of[t] for t in texts]]  # (N, dim)

    def encode_tokens(self, texts: Sequence[str]) -> list[np.ndarray]:
        """One unit vector per word of :func:`tokenize`, stop words included (an empty text
        gives one row)."""
        texts = as_text_list(texts)
        result = []
        for text in texts:
            words = tokenize(text) or [EMPTY_FEATURE]
            result.append(l2_normalise(np.stack([self._vector([w]) for w in words])))
        return result
