"""open_clip text + image encoder with weights from a local file (never from a hub).

Download the weights once, e.g. ``open_clip_pytorch_model.bin`` of
``laion/CLIP-ViT-B-32-laion2B-s34B-b79K`` or ``timm/vit_base_patch32_clip_224.openai``,
and pass its path. Random weights exist for tests only and must be asked for. Texts are
truncated to the model's context (77 BPE tokens for ViT-B-32).
"""

from __future__ import annotations

import hashlib
import logging
import pickle
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from navq_core.encoders.base import (
    ImageEncoder,
    TextEncoder,
    as_text_list,
    check_image,
    empty_embeddings,
    iter_batches,
    l2_normalise,
)
from navq_core.errors import NavqInputError

# torch and open_clip are imported inside the functions that run them: importing the
# encoders package (every CLI command, the hash encoder) must not pay torch's ~4 s import.
if TYPE_CHECKING:
    import torch

logger = logging.getLogger(__name__)

CLIP_DEFAULT_MODEL = "ViT-B-32"
CLIP_TEXT_BATCH = 256  # 77-token texts: a 256 batch is ~40 MB of activations on CPU
CLIP_IMAGE_BATCH = 36  # one panorama's worth of views per forward pass
SHA1_PREFIX_LEN = 12  # enough hex digits to tell weight files apart in a cache key
# Random weights must be reproducible, or cached vectors would disagree across processes.
RANDOM_INIT_SEED = 0
_HASH_CHUNK = 1 << 20  # read weight files 1 MiB at a time when hashing them
_SAFETENSORS_SUFFIX = ".safetensors"
# Scalars some checkpoints store as shape [] and others as [1].
_RESHAPEABLE_KEYS = ("logit_scale", "logit_bias")
_MAX_KEYS_IN_ERROR = 5  # name a few offending keys, not hundreds
_OPEN_CLIP_LOGGER = "open_clip.factory"


@contextmanager
def _quiet_logger(name: str, quiet: bool) -> Iterator[None]:
    """Raise logger ``name`` to ERROR for the duration, if ``quiet``."""
    log = logging.getLogger(name)
    level = log.level
    if quiet:
        log.setLevel(logging.ERROR)
    try:
        yield
    finally:
        log.setLevel(level)


def file_sha1(path: Path) -> str:
    """Hex SHA-1 of a file's bytes."""
    digest = hashlib.sha1()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(_HASH_CHUNK), b""):
            digest.update(chunk)
    return digest.hexdigest()


def read_state_dict(path: Path) -> dict[str, torch.Tensor]:
    """Tensors of a ``.safetensors`` file or a ``torch.save``'d state dict (``.pt``/``.bin``).

    Accepts a training checkpoint's ``{"state_dict": ...}`` and DDP's ``module.`` prefix.
    Raises :class:`NavqInputError` naming ``path`` when the file is not such a dict.
    """
    import torch

    if path.suffix == _SAFETENSORS_SUFFIX:
        from safetensors import SafetensorError
        from safetensors.torch import load_file

        try:
            checkpoint: Any = load_file(str(path), device="cpu")
        except SafetensorError as e:
            raise NavqInputError(f"not a readable safetensors file ({e})", source=path) from e
    else:
        try:
            checkpoint = torch.load(path, map_location="cpu", weights_only=True)
        except (RuntimeError, pickle.UnpicklingError, EOFError, KeyError, ValueError) as e:
            raise NavqInputError(
                "cannot read as a state dict with torch.load(weights_only=True) "
                f"({type(e).__name__}: {str(e)[:200]}); TorchScript archives such as OpenAI's "
                "original ViT-B-32.pt are not supported: use open_clip's state dict instead",
                source=path,
            ) from e
    if isinstance(checkpoint, Mapping) and "state_dict" in checkpoint:
        checkpoint = checkpoint["state_dict"]
    if not isinstance(checkpoint, Mapping) or not all(
        isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in checkpoint.items()
    ):
        raise NavqInputError("expected a dict of parameter name -> tensor", source=path)
    return {k.removeprefix("module."): v for k, v in checkpoint.items()}


def check_state_dict(expected: Mapping[str, torch.Tensor], given: dict[str, torch.Tensor], path: Path) -> None:
    """Raise :class:`NavqInputError` unless ``given`` has exactly the keys and shapes of ``expected``."""
    for key in _RESHAPEABLE_KEYS:
        if key in given and key in expected and given[key].numel() == expected[key].numel():
            given[key] = given[key].reshape(expected[key].shape)
    missing = sorted(expected.keys() - given.keys())
    unexpected = sorted(given.keys() - expected.keys())
    wrong_shape = [
        f"{k} {tuple(given[k].shape)} != {tuple(expected[k].shape)}"
        for k in sorted(expected.keys() & given.keys())
        if given[k].shape != expected[k].shape
    ]
    problems = [
        f"{len(items)} {label} (e.g. {', '.join(items[:_MAX_KEYS_IN_ERROR])})"
        for label, items in (("missing keys", missing), ("unexpected keys", unexpected), ("wrong shapes", wrong_shape))
        if items
    ]
    if problems:
        raise NavqInputError("state dict does not fit the model: " + "; ".join(problems), source=path)


class ClipEncoder(TextEncoder, ImageEncoder):
    """open_clip model as a text and image encoder; both give ``dim``-d normalised rows.

    Args:
        model_name: an open_clip architecture, e.g. ``"ViT-B-32"``.
        weights: a local ``.pt``/``.bin`` state dict or ``.safetensors`` file; ``None``
            means random weights, which needs ``allow_random=True`` (tests only).
        allow_random: permit ``weights=None``.
        device: where the model runs.
        seed: the seed of the random initialisation (ignored once weights are loaded).

    Raises:
        NavqInputError: random weights without ``allow_random``, or a missing weights file.
    """

    def __init__(
        self,
        model_name: str = CLIP_DEFAULT_MODEL,
        weights: str | Path | None = None,
        *,
        allow_random: bool = False,
        device: str | torch.device = "cpu",
        seed: int = RANDOM_INIT_SEED,
    ) -> None:
        if weights is None and not allow_random:
            raise NavqInputError(
                f"open_clip {model_name}: no weights given. Pass weights=/path/to/weights "
                "(.pt/.bin state dict or .safetensors, downloaded once, e.g. "
                "open_clip_pytorch_model.bin of laion/CLIP-ViT-B-32-laion2B-s34B-b79K); "
                "random weights (allow_random=True, spec 'clip:<model>:random') are for tests only"
            )
        self.weights = None if weights is None else Path(weights).expanduser()
        if self.weights is not None and not self.weights.is_file():
            raise NavqInputError("open_clip weights file not found", source=self.weights)
        self.model_name = model_name
        self.device = str(device)  # str so torch is not imported until the model loads
        self.seed = seed
        self._loaded: tuple[Any, Any, Any] | None = None  # (model, preprocess, tokenizer)

    @cached_property
    def name(self) -> str:
        if self.weights is None:
            return f"open_clip:{self.model_name}:random-s{self.seed}"
        return f"open_clip:{self.model_name}:{file_sha1(self.weights)[:SHA1_PREFIX_LEN]}"

    @cached_property
    def dim(self) -> int:
        import open_clip

        config = open_clip.get_model_config(self.model_name)
        if config is None:
            raise NavqInputError(f"unknown open_clip model {self.model_name!r}; see open_clip.list_models()")
        return int(config["embed_dim"])

    @property
    def model(self) -> Any:
        """The open_clip model (built and loaded on first access)."""
        return self._components()[0]

    def _components(self) -> tuple[Any, Any, Any]:
        if self._loaded is None:
            self._loaded = self._load()
        return self._loaded

    def _load(self) -> tuple[Any, Any, Any]:
        import open_clip
        import torch

        if self.model_name not in open_clip.list_models():
            raise NavqInputError(f"unknown open_clip model {self.model_name!r}; see open_clip.list_models()")
        state = None if self.weights is None else read_state_dict(self.weights)  # fail fast on a bad file
        t0 = time.perf_counter()
        # Seed the init without touching the caller's RNG. With weights to load, mute
        # open_clip's "initialized randomly" warning: it is about to stop being true.
        with torch.random.fork_rng(devices=[]), _quiet_logger(_OPEN_CLIP_LOGGER, quiet=state is not None):
            torch.manual_seed(self.seed)
            model, _, preprocess = open_clip.create_model_and_transforms(self.model_name, pretrained=None)
        if state is not None:
            check_state_dict(model.state_dict(), state, self.weights)
            model.load_state_dict(state, strict=True)
        model.to(torch.device(self.device)).eval()
        tokenizer = open_clip.get_tokenizer(self.model_name)
        source = "random init" if state is None else str(self.weights)
        logger.info("built open_clip %s (%s) in %.1f s", self.model_name, source, time.perf_counter() - t0)
        return model, preprocess, tokenizer

    def encode(self, texts: Sequence[str]) -> np.ndarray:
        import torch

        texts = as_text_list(texts)
        if not texts:
            return empty_embeddings(self.dim)
        model, _, tokenizer = self._components()
        out = np.empty((len(texts), self.dim), dtype=np.float32)
        with torch.inference_mode():
            for batch in iter_batches(len(texts), CLIP_TEXT_BATCH, desc=self.name):
                ids = tokenizer(texts[batch]).to(self.device)  # (B, 77)
                out[batch] = model.encode_text(ids, normalize=True).float().cpu().numpy()
        return l2_normalise(out)

    def encode_tokens(self, texts: Sequence[str]) -> list[np.ndarray]:
        """Projected final-layer token features, start and end tokens included: (T_i, dim).

        The end token's row, normalised, is the text's :meth:`encode` vector.
        """
        import open_clip
        import torch

        texts = as_text_list(texts)
        model, _, tokenizer = self._components()
        if not isinstance(model, open_clip.CLIP) or model.text_pool_type != "argmax":
            raise NotImplementedError(
                f"token features are implemented for open_clip's plain CLIP text tower only, not "
                f"{type(model).__name__} ({self.model_name}); use the minilm or hash encoder"
            )
        result: list[np.ndarray] = []
        with torch.inference_mode():
            for batch in iter_batches(len(texts), CLIP_TEXT_BATCH, desc=self.name):
                ids = tokenizer(texts[batch]).to(self.device)  # (B, L)
                out = model.forward_intermediates(
                    text=ids, text_indices=1, normalize_intermediates=True, intermediates_only=True
                )
                x = out["text_intermediates"][-1]  # (B, L, width), after ln_final
                proj = model.text_projection
                x = proj(x) if isinstance(proj, torch.nn.Linear) else x @ proj  # (B, L, dim)
                ends = ids.argmax(dim=-1)  # the end-of-text token has the largest id
                x = x.float().cpu().numpy()
                result.extend(x[i, : int(end) + 1].copy() for i, end in enumerate(ends))
        return result

    def encode_images(self, images: Sequence[np.ndarray]) -> np.ndarray:
        import torch
        from PIL import Image

        images = list(images)
        for i, image in enumerate(images):
            check_image(image, i)
        if not images:
            return empty_embeddings(self.dim)
        model, preprocess, _ = self._components()
        out = np.empty((len(images), self.dim), dtype=np.float32)
        with torch.inference_mode():
            for batch in iter_batches(len(images), CLIP_IMAGE_BATCH, desc=f"{self.name} images"):
                pixels = torch.stack([preprocess(Image.fromarray(im)) for im in images[batch]])  # (B, 3, 224, 224)
                out[batch] = model.encode_image(pixels.to(self.device), normalize=True).float().cpu().numpy()
        return l2_normalise(out)
