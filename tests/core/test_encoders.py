"""Tests for navq_core.encoders: hash encoder, disk cache and factory (fast, no torch);
MiniLM and open_clip with random weights (slow: they load real models on CPU).

No test may reach the network: the hub is switched offline and sockets refuse to connect.
"""

import os
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

os.environ["HF_HUB_OFFLINE"] = "1"  # before anything imports huggingface_hub
os.environ["TRANSFORMERS_OFFLINE"] = "1"

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from navq_core.encoders import (  # noqa: E402
    CACHE_DIR_ENV,
    VALID_SPECS,
    CachedTextEncoder,
    ClipEncoder,
    HashTextEncoder,
    MiniLMEncoder,
    TextEncoder,
    default_cache_dir,
    make_text_encoder,
)
from navq_core.encoders.cache import CACHE_FILENAME, WRITE_CHUNK  # noqa: E402
from navq_core.errors import NavqInputError  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parents[2]
ATOL = 1e-5  # float32 round-off allowed when two code paths compute the same vector


@pytest.fixture(scope="module", autouse=True)
def no_network():
    """Make any socket connection in this module's tests (and model fixtures) fail loudly."""

    def refuse(*args, **kwargs):
        raise RuntimeError("a test tried to open a network connection")

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(socket.socket, "connect", refuse)
        mp.setattr(socket.socket, "connect_ex", refuse)
        mp.setattr(socket, "create_connection", refuse)
        yield


def cos(a: np.ndarray, b: np.ndarray) -> float:
    return float(a @ b)  # rows are unit length


def assert_unit_rows(x: np.ndarray, n: int, dim: int) -> None:
    assert x.shape == (n, dim) and x.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(x, axis=1), 1.0, atol=ATOL)


def run_python(code: str, **env: str) -> str:
    """Run ``code`` in a fresh interpreter with the repo importable; return its stdout."""
    full_env = {**os.environ, "PYTHONPATH": str(REPO_ROOT), **env}
    result = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)], env=full_env, capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0, result.stderr
    return result.stdout


class CountingEncoder(TextEncoder):
    """Wraps an encoder and records the texts of every encode() call."""

    def __init__(self, inner: TextEncoder, name: str | None = None, dim: int | None = None) -> None:
        self.inner = inner
        self._name = name or inner.name
        self._dim = dim or inner.dim
        self.calls: list[list[str]] = []

    @property
    def name(self) -> str:
        return self._name

    @property
    def dim(self) -> int:
        return self._dim

    def encode(self, texts):
        self.calls.append(list(texts))
        return self.inner.encode(texts)


# ----------------------------------------------------------------------------- import cost


def test_import_is_cheap_and_hash_needs_no_torch():
    out = run_python(
        """
        import sys
        from navq_core.encoders import HashTextEncoder, make_text_encoder
        make_text_encoder("hash").encode(["a chair"])
        HashTextEncoder().encode_tokens(["a chair"])
        print(sorted(m for m in ("torch", "open_clip", "sentence_transformers") if m in sys.modules))
        """
    )
    assert out.strip() == "[]"


# ----------------------------------------------------------------------------- hash encoder


def test_hash_shapes_dtype_and_normalisation():
    enc = HashTextEncoder()
    assert (enc.name, enc.dim) == ("hash-384", 384)
    x = enc.encode(["a toilet and a sink", "", "!!!", "dining#chair"])
    assert_unit_rows(x, 4, 384)
    assert enc.encode([]).shape == (0, 384)
    np.testing.assert_array_equal(x[1], x[2])  # no words at all: the same "empty" vector


def test_hash_is_deterministic_across_processes():
    texts = ["walk past the sofa", "stop at the sink"]
    here = HashTextEncoder().encode(texts).tobytes().hex()
    code = f"""
        from navq_core.encoders import HashTextEncoder
        print(HashTextEncoder().encode({texts!r}).tobytes().hex())
        """
    # Python's own hash() would differ between these two seeds.
    assert run_python(code, PYTHONHASHSEED="1").strip() == here
    assert run_python(code, PYTHONHASHSEED="2").strip() == here


def test_hash_shared_words_are_more_similar():
    enc = HashTextEncoder()
    query, near, far = enc.encode(["a toilet and a sink", "the sink next to the toilet", "kitchen stove"])
    assert cos(query, near) > cos(query, far) + 0.2
    same = enc.encode(["Dining chair.", "dining#chair"])
    assert cos(same[0], same[1]) == pytest.approx(1.0, abs=ATOL)  # case and punctuation ignored
    ordered, swapped = enc.encode(["red chair blue table", "blue chair red table"])
    assert cos(ordered, swapped) < 1.0 - 0.05  # bigrams keep some word order


def test_hash_dim_and_tokens():
    enc = HashTextEncoder(dim=64)
    assert enc.name == "hash-64"
    assert_unit_rows(enc.encode(["a b c"]), 1, 64)
    tokens = enc.encode_tokens(["a toilet, and a sink", ""])
    assert [t.shape for t in tokens] == [(5, 64), (1, 64)]
    np.testing.assert_array_equal(tokens[0][0], tokens[0][3])  # "a" twice
    with pytest.raises(ValueError, match="positive"):
        HashTextEncoder(dim=0)


def test_encode_rejects_a_bare_string():
    with pytest.raises(TypeError, match="single string"):
        HashTextEncoder().encode("a chair")
    with pytest.raises(TypeError, match=r"texts\[1\]"):
        HashTextEncoder().encode(["a chair", 3])


# ----------------------------------------------------------------------------- disk cache


def test_cache_round_trip_dedups_and_hits(tmp_path):
    counting = CountingEncoder(HashTextEncoder())
    cached = CachedTextEncoder(counting, tmp_path)
    texts = ["a chair", "a table", "a chair", "a sofa", "a table"]
    first = cached.encode(texts)
    assert counting.calls == [["a chair", "a table", "a sofa"]]  # distinct texts only, once
    np.testing.assert_array_equal(first, HashTextEncoder().encode(texts))
    assert (cached.stats.hits, cached.stats.misses) == (0, 3)
    second = cached.encode(texts[::-1])
    assert len(counting.calls) == 1  # all hits: the encoder is not called again
    np.testing.assert_array_equal(second, first[::-1])
    assert (cached.stats.hits, cached.stats.misses) == (3, 3)
    assert cached.encode([]).shape == (0, 384) and cached.num_cached() == 3
    assert (tmp_path / CACHE_FILENAME).is_file()


def test_cache_shared_by_two_instances(tmp_path):
    CachedTextEncoder(HashTextEncoder(), tmp_path).encode(["a chair", "a table"])
    counting = CountingEncoder(HashTextEncoder())
    other = CachedTextEncoder(counting, tmp_path)
    out = other.encode(["a table", "a lamp", "a chair"])
    assert counting.calls == [["a lamp"]]  # only the text the first instance did not store
    np.testing.assert_array_equal(out, HashTextEncoder().encode(["a table", "a lamp", "a chair"]))
    # Same text, other encoder name: a separate key, so it is encoded again.
    other_dim = CountingEncoder(HashTextEncoder(dim=32))
    CachedTextEncoder(other_dim, tmp_path).encode(["a table"])
    assert other_dim.calls == [["a table"]]


def test_cache_shared_by_two_processes(tmp_path):
    # Each process encodes more than one write chunk; half of the texts overlap.
    n = WRITE_CHUNK + 500
    code = """
        import sys
        from navq_core.encoders import CachedTextEncoder, HashTextEncoder
        start = int(sys.argv[1])
        enc = CachedTextEncoder(HashTextEncoder(), sys.argv[2])
        enc.encode([f"text {{i}}" for i in range(start, start + {n})])
        """.format(n=n)
    env = {**os.environ, "PYTHONPATH": str(REPO_ROOT)}
    procs = [
        subprocess.Popen([sys.executable, "-c", textwrap.dedent(code), str(start), str(tmp_path)], env=env)
        for start in (0, n // 2)
    ]
    assert [p.wait(timeout=60) for p in procs] == [0, 0]
    texts = [f"text {i}" for i in range(n // 2 + n)]
    counting = CountingEncoder(HashTextEncoder())
    cached = CachedTextEncoder(counting, tmp_path)
    np.testing.assert_array_equal(cached.encode(texts), HashTextEncoder().encode(texts))
    assert counting.calls == [] and cached.num_cached() == len(texts)


def test_cache_dimension_mismatch_is_a_clear_error(tmp_path):
    CachedTextEncoder(CountingEncoder(HashTextEncoder(dim=8), name="fake"), tmp_path).encode(["a"])
    with pytest.raises(NavqInputError, match=r"8-d vectors for encoder 'fake'.*16-d") as err:
        CachedTextEncoder(CountingEncoder(HashTextEncoder(dim=16), name="fake"), tmp_path)
    assert CACHE_FILENAME in str(err.value)


def test_cache_corrupt_file_is_a_clear_error(tmp_path):
    (tmp_path / CACHE_FILENAME).write_bytes(b"this is not an sqlite database" * 100)
    with pytest.raises(NavqInputError, match="unusable embedding cache"):
        CachedTextEncoder(HashTextEncoder(), tmp_path)


def test_default_cache_dir(monkeypatch, tmp_path):
    monkeypatch.setenv(CACHE_DIR_ENV, str(tmp_path))
    assert default_cache_dir() == tmp_path
    monkeypatch.delenv(CACHE_DIR_ENV)
    assert default_cache_dir() == Path.home() / ".cache" / "navq"


# ----------------------------------------------------------------------------- factory


def test_factory_specs(tmp_path):
    assert isinstance(make_text_encoder("hash"), HashTextEncoder)
    assert make_text_encoder("hash:256").dim == 256
    assert isinstance(make_text_encoder("minilm"), MiniLMEncoder)  # lazy: nothing loaded yet
    cached = make_text_encoder("hash:32", cache_dir=tmp_path)
    assert isinstance(cached, CachedTextEncoder) and cached.name == "hash-32"
    random_clip = make_text_encoder("clip:ViT-B-32:random", allow_random=True)
    assert isinstance(random_clip, ClipEncoder) and random_clip.weights is None


@pytest.mark.parametrize("spec", ["bert", "", "hash:abc", "hash:0", "minilm:cuda", "clip", "clip:ViT-B-32"])
def test_factory_bad_spec_lists_valid_specs(spec):
    with pytest.raises(ValueError, match="valid specs") as err:
        make_text_encoder(spec)
    assert all(valid in str(err.value) for valid in VALID_SPECS)


def test_clip_random_weights_need_the_flag(tmp_path):
    with pytest.raises(NavqInputError, match="no weights given.*weights="):
        make_text_encoder("clip:ViT-B-32:random")
    with pytest.raises(NavqInputError, match="no weights given"):
        ClipEncoder("ViT-B-32")
    with pytest.raises(NavqInputError, match="not found") as err:
        make_text_encoder(f"clip:ViT-B-32:{tmp_path / 'missing.pt'}")
    assert "missing.pt" in str(err.value)


# ----------------------------------------------------------------------------- MiniLM (real model)


@pytest.fixture(scope="module")
def minilm():
    enc = MiniLMEncoder(device="cpu")
    t0 = time.perf_counter()
    enc.model  # noqa: B018  (load now, so the tests below time only encoding)
    print(f"MiniLM load: {time.perf_counter() - t0:.1f} s")
    return enc


@pytest.mark.slow
def test_minilm_dims_and_similarities(minilm):
    rooms = minilm.encode(["bathroom", "bedroom", "kitchen"])
    scenes = minilm.encode(["a toilet and a sink", "a bed and a nightstand", "an oven and a refrigerator"])
    assert_unit_rows(scenes, 3, 384)
    sims = scenes @ rooms.T  # (3 scenes, 3 rooms)
    assert list(sims.argmax(axis=1)) == [0, 1, 2], sims  # each scene nearest its own room
    off_diagonal = np.where(np.eye(3, dtype=bool), -1.0, sims).max(axis=1)
    assert np.all(np.diag(sims) > off_diagonal + 0.1), sims  # by a clear margin
    toilet, bathroom, stove = minilm.encode(["a toilet and a sink", "bathroom", "kitchen stove"])
    assert cos(toilet, bathroom) > cos(toilet, stove) + 0.2
    assert minilm.encode([]).shape == (0, 384)


@pytest.mark.slow
def test_minilm_token_embeddings(minilm):
    tokens = minilm.encode_tokens(["a toilet and a sink", "bathroom"])
    # [CLS] + 5 word pieces + [SEP]; [CLS] bathroom [SEP]
    assert [t.shape for t in tokens] == [(7, 384), (3, 384)]
    assert all(t.dtype == np.float32 for t in tokens)


@pytest.mark.slow
def test_minilm_behind_cache(minilm, tmp_path):
    texts = ["go to the kitchen", "stop at the sink", "go to the kitchen"]
    cached = CachedTextEncoder(minilm, tmp_path)
    np.testing.assert_allclose(cached.encode(texts), minilm.encode(texts), atol=ATOL)
    assert cached.stats.misses == 2 and cached.name == "minilm-l6-v2"


# ----------------------------------------------------------------------------- open_clip (random weights)


@pytest.fixture(scope="module")
def clip_random():
    # seed 1, not the default 0: reloaded copies init with seed 0, so equal outputs prove the load.
    enc = ClipEncoder("ViT-B-32", None, allow_random=True, device="cpu", seed=1)
    t0 = time.perf_counter()
    enc.model  # noqa: B018
    print(f"open_clip ViT-B-32 random init (incl. torch/open_clip import): {time.perf_counter() - t0:.1f} s")
    return enc


TEXTS = ["a chair", "a toilet and a sink"]


@pytest.mark.slow
def test_clip_text_and_image_dims_agree(clip_random):
    assert clip_random.dim == 512 and clip_random.name == "open_clip:ViT-B-32:random-s1"
    assert_unit_rows(clip_random.encode(TEXTS), 2, 512)
    rng = np.random.default_rng(0)
    images = [rng.integers(0, 256, size, dtype=np.uint8) for size in [(480, 640, 3), (100, 120, 3)]]
    assert_unit_rows(clip_random.encode_images(images), 2, 512)
    with pytest.raises(ValueError, match="HxWx3 uint8"):
        clip_random.encode_images([np.zeros((8, 8), dtype=np.uint8)])


@pytest.mark.slow
def test_clip_token_features_end_in_the_pooled_vector(clip_random):
    tokens = clip_random.encode_tokens(TEXTS)
    assert [t.shape for t in tokens] == [(4, 512), (7, 512)]  # start + BPE tokens + end
    pooled = np.stack([t[-1] / np.linalg.norm(t[-1]) for t in tokens])
    np.testing.assert_allclose(pooled, clip_random.encode(TEXTS), atol=ATOL)


@pytest.mark.slow
@pytest.mark.parametrize("suffix", [".pt", ".safetensors"])
def test_clip_weights_reload_gives_identical_outputs(clip_random, tmp_path, suffix):
    import torch
    from safetensors.torch import save_file

    path = tmp_path / f"weights{suffix}"
    state = {k: v.contiguous() for k, v in clip_random.model.state_dict().items()}
    if suffix == ".pt":
        torch.save(state, path)
    else:
        save_file(state, str(path))
    loaded = ClipEncoder("ViT-B-32", path)
    assert loaded.name.startswith("open_clip:ViT-B-32:") and "random" not in loaded.name
    np.testing.assert_array_equal(loaded.encode(TEXTS), clip_random.encode(TEXTS))


@pytest.mark.slow
def test_clip_wrong_state_dict_is_a_clear_error(clip_random, tmp_path):
    import torch

    from navq_core.encoders.clip import check_state_dict, read_state_dict

    bad = tmp_path / "not_clip.pt"
    torch.save({"encoder.weight": torch.zeros(3)}, bad)
    with pytest.raises(NavqInputError, match=r"not_clip\.pt: state dict does not fit.*missing keys.*unexpected"):
        ClipEncoder("ViT-B-32", bad).model  # noqa: B018
    expected = clip_random.model.state_dict()
    wrong_shape = {**expected, "text_projection": torch.zeros(3, 3)}
    with pytest.raises(NavqInputError, match=r"wrong shapes \(e\.g\. text_projection \(3, 3\)"):
        check_state_dict(expected, wrong_shape, bad)
    # A training checkpoint with DDP's prefix is unwrapped.
    wrapped = tmp_path / "ckpt.pt"
    torch.save({"state_dict": {"module.visual.proj": torch.ones(2)}, "epoch": 3}, wrapped)
    assert list(read_state_dict(wrapped)) == ["visual.proj"]


@pytest.mark.slow
@pytest.mark.parametrize("name", ["garbage.pt", "garbage.safetensors", "empty.bin"])
def test_clip_unreadable_weights_file_names_the_file(clip_random, tmp_path, name):
    path = tmp_path / name
    path.write_bytes(b"" if name == "empty.bin" else b"definitely not weights" * 10)
    with pytest.raises(NavqInputError, match=name.replace(".", r"\.")):
        ClipEncoder("ViT-B-32", path).model  # noqa: B018
