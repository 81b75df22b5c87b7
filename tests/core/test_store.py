"""The feature store: round trip, keys, damaged folders, concurrent builds, pools with and
without it, and a warm pool build that never calls the encoder.

fp16 tolerance: a stored value is within FP16_RTOL = 2**-11 (relative) of the encoder's;
sentence rows are unit vectors, so every value is within 2**-11 absolute as well.
"""

from __future__ import annotations

import json
import multiprocessing
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest

from navq_core.agent.inputs import featurize
from navq_core.encoders import HashTextEncoder, TextEncoder
from navq_core.sim import NavEnv
from navq_core.store import BUILD_LOCK, FP16_RTOL, MANIFEST, OFFSETS, SENTENCES, TOKENS, VECTORS, FeatureStore
from navq_core.train.agent_data import synthetic_pool

TEXTS = ["a bed", "a toilet and a sink", "a red sofa next to a window", "stairs going down", "a bed"]


class CountingEncoder(TextEncoder):
    """Any encoder, counting the strings it is asked to encode."""

    def __init__(self, inner: TextEncoder) -> None:
        self.inner, self.encoded, self.tokenized = inner, 0, 0

    @property
    def name(self) -> str:
        return self.inner.name

    @property
    def dim(self) -> int:
        return self.inner.dim

    def encode(self, texts: Sequence[str]) -> np.ndarray:
        self.encoded += len(texts)
        return self.inner.encode(texts)

    def encode_tokens(self, texts: Sequence[str]) -> list[np.ndarray]:
        self.tokenized += len(texts)
        return self.inner.encode_tokens(texts)


def test_round_trip_within_fp16(tmp_path: Path) -> None:
    enc = HashTextEncoder(32)
    sentences, tokens = FeatureStore(enc, tmp_path).tables(TEXTS, TEXTS)
    assert isinstance(sentences.vectors, np.memmap) and sentences.vectors.dtype == np.float16
    assert len(sentences.texts) == 4  # distinct strings, one row each
    np.testing.assert_allclose(sentences.rows(TEXTS), enc.encode(TEXTS), rtol=0, atol=FP16_RTOL)
    for text, want in zip(TEXTS, enc.encode_tokens(TEXTS)):
        np.testing.assert_allclose(tokens.tokens(text), want, rtol=FP16_RTOL, atol=0)
        np.testing.assert_allclose(tokens.tokens(text, max_len=2), want[:2], rtol=FP16_RTOL, atol=0)
    with pytest.raises(KeyError):
        sentences.rows(["not in the table"])


def test_key_follows_the_encoder_and_the_content(tmp_path: Path) -> None:
    a = FeatureStore(HashTextEncoder(32), tmp_path)
    assert a.key(SENTENCES, TEXTS) == a.key(SENTENCES, list(reversed(TEXTS)))  # a set of strings
    assert a.key(SENTENCES, TEXTS) != a.key(SENTENCES, TEXTS + ["one more"])
    assert a.key(SENTENCES, TEXTS) != a.key(TOKENS, TEXTS)
    assert a.key(SENTENCES, TEXTS) != FeatureStore(HashTextEncoder(64), tmp_path).key(SENTENCES, TEXTS)  # name and dim
    a.tables(TEXTS)
    FeatureStore(HashTextEncoder(64), tmp_path).tables(TEXTS)
    assert len([p for p in tmp_path.iterdir() if not p.name.startswith(".")]) == 2


def test_warm_tables_do_not_encode(tmp_path: Path) -> None:
    cold = CountingEncoder(HashTextEncoder(32))
    FeatureStore(cold, tmp_path).tables(TEXTS, TEXTS)
    assert (cold.encoded, cold.tokenized) == (4, 4)
    warm = CountingEncoder(HashTextEncoder(32))
    FeatureStore(warm, tmp_path).tables(TEXTS, TEXTS)
    assert (warm.encoded, warm.tokenized) == (0, 0)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".") and p.name != BUILD_LOCK], "temp folders left behind"


def test_a_new_table_copies_the_rows_it_shares_with_existing_ones(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    """An overlapping pool encodes its new strings only; copied and encoded rows alike are the
    encoder's within fp16, in the new table's order; another encoder's tables are never copied."""
    enc = HashTextEncoder(32)
    first = CountingEncoder(enc)
    FeatureStore(first, tmp_path).tables(TEXTS[:3], TEXTS[:3])
    FeatureStore(HashTextEncoder(64), tmp_path).tables(["only in the 64-d table"])
    more = [*TEXTS, "a lamp", "a bathtub under a window"]  # 4 + 2 distinct strings, 3 stored
    second = CountingEncoder(enc)
    with caplog.at_level("INFO", logger="navq_core.store"):
        sentences, tokens = FeatureStore(second, tmp_path).tables(more, more)
    assert (second.encoded, second.tokenized) == (3, 3)
    assert "3 of 6 sentences copied from 1 existing table(s), 3 to encode" in caplog.text
    assert len(sentences.texts) == 6
    np.testing.assert_allclose(sentences.rows(more), enc.encode(more), rtol=0, atol=FP16_RTOL)
    for text, want in zip(more, enc.encode_tokens(more)):
        np.testing.assert_allclose(tokens.tokens(text), want, rtol=FP16_RTOL, atol=0)
    third = CountingEncoder(HashTextEncoder(64))
    FeatureStore(third, tmp_path).tables(["only in the 64-d table", "a bed"])
    assert third.encoded == 1  # the 32-d tables hold "a bed", but of another encoder


def test_a_damaged_table_is_not_copied_from(tmp_path: Path) -> None:
    enc = HashTextEncoder(32)
    sentences, _ = FeatureStore(enc, tmp_path).tables(TEXTS[:3])
    data = (sentences.path / VECTORS).read_bytes()
    (sentences.path / VECTORS).write_bytes(data[: len(data) // 2])
    counting = CountingEncoder(enc)
    table, _ = FeatureStore(counting, tmp_path).tables(TEXTS)
    assert counting.encoded == 4
    np.testing.assert_allclose(table.rows(TEXTS), enc.encode(TEXTS), rtol=0, atol=FP16_RTOL)


@pytest.mark.parametrize("damage", ["truncate vectors", "no manifest", "old version", "bad offsets"])
def test_a_damaged_table_is_rebuilt(tmp_path: Path, damage: str, caplog: pytest.LogCaptureFixture) -> None:
    enc = HashTextEncoder(32)
    store = FeatureStore(enc, tmp_path)
    sentences, tokens = store.tables(TEXTS, TEXTS)
    folder = (tokens if damage == "bad offsets" else sentences).path
    if damage == "truncate vectors":
        data = (folder / VECTORS).read_bytes()
        (folder / VECTORS).write_bytes(data[: len(data) // 2])
    elif damage == "no manifest":
        (folder / MANIFEST).unlink()
    elif damage == "old version":
        m = json.loads((folder / MANIFEST).read_text())
        (folder / MANIFEST).write_text(json.dumps({**m, "version": 0}))
    else:
        np.save(folder / OFFSETS, np.zeros(3, np.int64))
    counting = CountingEncoder(enc)
    with caplog.at_level("WARNING"):
        sentences, tokens = FeatureStore(counting, tmp_path).tables(TEXTS, TEXTS)
    assert "unusable" in caplog.text and "rebuilding" in caplog.text
    assert counting.encoded + counting.tokenized == 4  # only the damaged table
    np.testing.assert_allclose(sentences.rows(TEXTS), enc.encode(TEXTS), rtol=0, atol=FP16_RTOL)
    np.testing.assert_allclose(tokens.tokens(TEXTS[1]), enc.encode_tokens(TEXTS[1:2])[0], rtol=FP16_RTOL)


class SlowEncoder(CountingEncoder):
    """A CountingEncoder that takes a while per call, so that two builds started together overlap."""

    def encode(self, texts: Sequence[str]) -> np.ndarray:
        time.sleep(0.05)
        return super().encode(texts)


def _build(root: str, count_file: str, start) -> None:
    counting = SlowEncoder(HashTextEncoder(32))
    start.wait(60)  # both processes reach the store at once
    FeatureStore(counting, root).tables([f"text {i}" for i in range(3000)], TEXTS)
    Path(count_file).write_text(json.dumps([counting.encoded, counting.tokenized]))


def test_two_processes_building_one_table(tmp_path: Path) -> None:
    """Both succeed; the builds take turns, so the strings are encoded once between them."""
    ctx = multiprocessing.get_context("spawn")
    root, counts = tmp_path / "store", [tmp_path / f"count{k}.json" for k in range(2)]
    start = ctx.Barrier(2)
    procs = [ctx.Process(target=_build, args=(str(root), str(c), start)) for c in counts]
    for p in procs:
        p.start()
    for p in procs:
        p.join(120)
    assert [p.exitcode for p in procs] == [0, 0]
    encoded = [json.loads(c.read_text()) for c in counts]
    assert sorted(encoded) == [[0, 0], [3000, 4]], encoded  # one built both tables, the other opened them
    counting = CountingEncoder(HashTextEncoder(32))
    sentences, _ = FeatureStore(counting, root).tables([f"text {i}" for i in range(3000)], TEXTS)
    assert counting.encoded == 0 and len(sentences.texts) == 3000
    assert sorted(p.name.split("-")[0] for p in root.iterdir() if p.name != BUILD_LOCK) == [SENTENCES, TOKENS]


def test_pools_with_and_without_the_store_agree(tmp_path: Path) -> None:
    enc = HashTextEncoder(32)
    plain = synthetic_pool([0, 1], 3, 0, enc, 16)
    counting = CountingEncoder(enc)
    stored = synthetic_pool([0, 1], 3, 0, counting, 16, FeatureStore(counting, tmp_path))
    assert counting.encoded > 0
    assert set(plain.features) == set(stored.features) and set(plain.tokens) == set(stored.tokens)
    for scan, f in plain.features.items():
        g = stored.features[scan]
        assert f.ids == g.ids and g.views.dtype == np.float32
        np.testing.assert_allclose(g.views, f.views, rtol=0, atol=FP16_RTOL)
        for node in f.ids:  # object names: what featurize would have encoded at every step
            names = [o.name for o in plain.scenes[scan].observation(node).objects]
            want = enc.encode(names) if names else np.zeros((0, enc.dim), np.float32)
            np.testing.assert_allclose(g.objects(node), want, rtol=0, atol=FP16_RTOL)
    for key, t in plain.tokens.items():
        np.testing.assert_allclose(stored.tokens[key], t, rtol=FP16_RTOL, atol=0)
        np.testing.assert_allclose(stored.goals[key], plain.goals[key], rtol=0, atol=FP16_RTOL)
    warm = CountingEncoder(enc)
    again = synthetic_pool([0, 1], 3, 0, warm, 16, FeatureStore(warm, tmp_path))
    assert (warm.encoded, warm.tokenized) == (0, 0), "a warm pool build called the encoder"
    for scan, g in stored.features.items():
        np.testing.assert_array_equal(again.features[scan].views, g.views)
    # in the loop: featurize reads the stored object names instead of calling the encoder
    episode = again.episodes[0]
    obs = NavEnv(again.scenes[episode.scan], episode).reset()
    step = featurize(obs, again.features[episode.scan], warm)
    assert len(step.objects) == len(obs.view.objects) and warm.encoded == 0
