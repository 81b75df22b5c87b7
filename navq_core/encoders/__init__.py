"""Text and image encoders behind one interface, plus a disk cache and a spec factory.

    from navq_core.encoders import make_text_encoder, default_cache_dir
    enc = make_text_encoder("minilm", cache_dir=default_cache_dir())
    vecs = enc.encode(["a toilet and a sink", "a bed"])  # (2, 384) float32, unit rows

Importing this package is cheap: torch, open_clip and sentence-transformers load only when
a model is first used, and the hash encoder never needs them.
"""

from navq_core.encoders.base import PROGRESS_MIN_TEXTS, ImageEncoder, TextEncoder
from navq_core.encoders.cache import CACHE_DIR_ENV, CacheStats, CachedTextEncoder, default_cache_dir
from navq_core.encoders.clip import ClipEncoder
from navq_core.encoders.factory import VALID_SPECS, make_text_encoder
from navq_core.encoders.hashing import HashTextEncoder
from navq_core.encoders.minilm import MiniLMEncoder

__all__ = [
    "CACHE_DIR_ENV",
    "PROGRESS_MIN_TEXTS",
    "VALID_SPECS",
    "CacheStats",
    "CachedTextEncoder",
    "ClipEncoder",
    "HashTextEncoder",
    "ImageEncoder",
    "MiniLMEncoder",
    "TextEncoder",
    "default_cache_dir",
    "make_text_encoder",
]
