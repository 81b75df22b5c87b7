"""Build a text encoder from a short spec string (what the CLI and node parameters take).

Specs: ``minilm``, ``hash`` or ``hash:<dim>``, ``clip:<model>:<weights path>`` and, for
tests only, ``clip:<model>:random``.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import TYPE_CHECKING

from navq_core.encoders.base import TextEncoder
from navq_core.encoders.cache import CachedTextEncoder
from navq_core.encoders.clip import ClipEncoder
from navq_core.encoders.hashing import HASH_DEFAULT_DIM, HashTextEncoder
from navq_core.encoders.minilm import MiniLMEncoder
from navq_core.errors import NavqInputError

if TYPE_CHECKING:  # only for the annotation: a hash encoder needs no torch
    import torch

logger = logging.getLogger(__name__)

VALID_SPECS = ("minilm", "hash", "hash:<dim>", "clip:<model>:<weights path>", "clip:<model>:random")
RANDOM_WEIGHTS = "random"  # the weights part of a clip spec that asks for random init


def _unknown(spec: str, why: str) -> NavqInputError:
    return NavqInputError(f"bad text encoder spec {spec!r} ({why}); valid specs: {', '.join(VALID_SPECS)}")


def spec_problem(spec: str) -> str:
    """Why ``spec`` is not a valid encoder spec ("" when it is): its syntax only, nothing loads
    (what a config check asks before any work)."""
    kind, _, rest = spec.strip().partition(":")
    if kind == "minilm" and not rest:
        return ""
    if kind == "hash":
        return "" if not rest or (rest.isdigit() and int(rest) > 0) else f"hash dim must be a positive integer, got {rest!r}"
    if kind == "clip":
        model_name, _, weights = rest.partition(":")  # the path may itself contain ':'
        return "" if model_name and weights else "clip needs a model and a weights path"
    return "unknown encoder"


def make_text_encoder(
    spec: str,
    cache_dir: str | Path | None = None,
    *,
    device: str | torch.device = "cpu",
    allow_random: bool = False,
) -> TextEncoder:
    """The encoder ``spec`` names, behind a disk cache in ``cache_dir`` if one is given.

    ``cache_dir=None`` means no cache; pass :func:`navq_core.encoders.default_cache_dir`
    for the default one. ``allow_random`` permits ``clip:<model>:random`` (tests only).

    Raises:
        NavqInputError: (a ``ValueError``) an unknown or malformed spec, or random CLIP
            weights without ``allow_random``.
    """
    if problem := spec_problem(spec):
        raise _unknown(spec, problem)
    kind, _, rest = spec.strip().partition(":")
    if kind == "minilm":
        encoder: TextEncoder = MiniLMEncoder(device=device)
    elif kind == "hash":
        encoder = HashTextEncoder(int(rest) if rest else HASH_DEFAULT_DIM)
    else:  # clip
        model_name, _, weights = rest.partition(":")
        if weights == RANDOM_WEIGHTS:
            encoder = ClipEncoder(model_name, None, allow_random=allow_random, device=device)
        else:
            encoder = ClipEncoder(model_name, weights, device=device)
    if cache_dir is not None:
        encoder = CachedTextEncoder(encoder, cache_dir)
    logger.debug("text encoder %r from spec %r", encoder.name, spec)
    return encoder
