"""A feature store: what an encoder produces for a dataset, computed once and memory-mapped.

The unit is a *text table*: the distinct strings of a dataset (sorted) and one encoder
output per string, in fp16 ``.npy`` files opened with ``np.load(mmap_mode="r")``. A
``sentences`` table holds one unit row per string (view descriptions, object names,
instructions: REVERIE's 275k train views are 9.3k distinct strings); a ``tokens`` table holds
the per-token rows of every string back to back, with ``offsets`` marking where each starts.

Layout, under ``<cache dir>/store/`` (:func:`navq_core.encoders.default_cache_dir`)::

    <kind>-<encoder name>-<key>/manifest.json   version, kind, encoder, dim, count, rows, key
                               texts.json      the strings, in row order
                               vectors.npy     (rows, dim) float16
                               offsets.npy     (count + 1,) int64 (tokens tables only)

``key`` hashes the kind, the encoder's name and dim and every string, so another encoder
or other data gives another folder. A table is written in a temp folder and renamed into
place: a reader sees a whole table or none. Builds under one root take turns (an
exclusive ``flock`` on ``<root>/.build.lock``): a second process that needs the same table
waits for the first's build and then opens it instead of encoding it again. A folder that fails its
checks (a missing or truncated file, a manifest from another version) is rebuilt, with
a warning. To rebuild everything, delete ``<cache dir>/store``.

A new table copies the rows of strings that an existing table of the same kind and encoder
already holds, and encodes only the rest: a pool that overlaps an earlier one (houses 0-599
after 200-599) pays for its new strings only. Copied rows are the stored fp16 values, within
FP16_RTOL of the encoder's like any other row.

    store = FeatureStore(encoder)
    sentences, tokens = store.tables(view_and_instruction_texts, instruction_texts)
    sentences.rows(["a bed"])  # (1, dim) float32
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import logging
import os
import shutil
import uuid
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
from tqdm import tqdm

from navq_core.encoders.base import TextEncoder
from navq_core.encoders.cache import default_cache_dir

log = logging.getLogger(__name__)

STORE_DIRNAME = "store"  # under the cache dir
STORE_VERSION = 1  # bump when the layout changes: older folders then fail their check and are rebuilt
STORE_DTYPE = np.dtype("<f2")  # half the disk and page cache of fp32; see FP16_RTOL
# fp16 keeps 11 significant bits: a stored value is within 2**-11 (relative) of the encoder's.
FP16_RTOL = 2.0**-11
ENCODE_CHUNK = 256  # strings per encoder call: below PROGRESS_MIN_TEXTS, so the store's bar is the only one
SENTENCES, TOKENS = "sentences", "tokens"
MANIFEST, TEXTS, VECTORS, OFFSETS = "manifest.json", "texts.json", "vectors.npy", "offsets.npy"
BUILD_LOCK = ".build.lock"  # under the root: one build at a time (a dot name: never taken for a table)


@dataclass(frozen=True)
class TextTable:
    """Encoder outputs of distinct strings: row ``row[text]`` (sentences) or rows
    ``offsets[i]:offsets[i + 1]`` of ``vectors`` (tokens of string i)."""

    path: Path
    kind: str
    texts: tuple[str, ...]
    vectors: np.ndarray  # (rows, D) float16, memory-mapped
    offsets: np.ndarray | None = None  # (count + 1,) int64, tokens tables only

    @cached_property
    def row(self) -> dict[str, int]:
        return {t: i for i, t in enumerate(self.texts)}

    @property
    def dim(self) -> int:
        return int(self.vectors.shape[1])

    def rows(self, texts: Sequence[str]) -> np.ndarray:
        """(N, D) float32 sentence rows of ``texts`` (KeyError for a string not in the table)."""
        assert self.kind == SENTENCES, f"{self.path} is a {self.kind} table"
        index = np.fromiter((self.row[t] for t in texts), dtype=np.int64, count=len(texts))
        return np.asarray(self.vectors[index], dtype=np.float32)

    def tokens(self, text: str, max_len: int | None = None) -> np.ndarray:
        """(T, D) float32 token rows of one string, the first ``max_len`` of them if given."""
        assert self.offsets is not None, f"{self.path} is a {self.kind} table"
        i = self.row[text]
        start, stop = int(self.offsets[i]), int(self.offsets[i + 1])
        if max_len is not None:
            stop = min(stop, start + max_len)
        return np.asarray(self.vectors[start:stop], dtype=np.float32)


class StoredTokens(Mapping):
    """instr_id -> (T, D) float32 token rows, read from a tokens table on access (not held in memory)."""

    def __init__(self, table: TextTable, texts: Mapping[str, str], max_len: int) -> None:
        self.table, self.texts, self.max_len = table, dict(texts), max_len

    def __getitem__(self, key: str) -> np.ndarray:
        return self.table.tokens(self.texts[key], self.max_len)

    def __iter__(self) -> Iterator[str]:
        return iter(self.texts)

    def __len__(self) -> int:
        return len(self.texts)


class FeatureStore:
    """Text tables of one encoder under ``root`` (default ``<cache dir>/store``)."""

    def __init__(self, encoder: TextEncoder, root: str | Path | None = None) -> None:
        self.encoder = encoder
        self.root = Path(root) if root is not None else default_cache_dir() / STORE_DIRNAME

    def key(self, kind: str, texts: Sequence[str]) -> str:
        """Hash of the kind, the encoder's name and dim and the distinct strings."""
        h = hashlib.sha256(json.dumps([STORE_VERSION, kind, self.encoder.name, self.encoder.dim]).encode())
        for t in sorted(set(texts)):
            h.update(t.encode("utf-8", "surrogatepass") + b"\0")
        return h.hexdigest()[:20]

    def folder(self, kind: str, texts: Sequence[str]) -> Path:
        return self.root / f"{self._prefix(kind)}{self.key(kind, texts)}"

    def _prefix(self, kind: str) -> str:
        safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in self.encoder.name)
        return f"{kind}-{safe}-"

    def tables(self, sentences: Sequence[str], tokens: Sequence[str] = ()) -> tuple[TextTable, TextTable | None]:
        """The sentence table of ``sentences`` and the tokens table of ``tokens`` (None when
        empty), built where missing with one progress bar over both."""
        jobs = [(SENTENCES, sorted(set(sentences)))] + ([(TOKENS, sorted(set(tokens)))] if tokens else [])
        found = {kind: self._open(self.folder(kind, texts), kind, texts) for kind, texts in jobs}
        if all(table is not None for table in found.values()):
            return found[SENTENCES], found.get(TOKENS)
        with self._build_lock():
            # Again under the lock: another process may have built them while this one waited.
            found = {kind: found[kind] or self._open(self.folder(kind, texts), kind, texts) for kind, texts in jobs}
            todo = [(kind, texts) for kind, texts in jobs if found[kind] is None]
            total = sum(len(texts) for _, texts in todo)
            with tqdm(total=total, desc=f"feature store ({self.encoder.name})", unit="text", disable=total < ENCODE_CHUNK) as bar:
                for kind, texts in todo:
                    found[kind] = self._build(self.folder(kind, texts), kind, texts, bar)
        return found[SENTENCES], found.get(TOKENS)

    @contextlib.contextmanager
    def _build_lock(self) -> Iterator[None]:
        """Hold ``<root>/.build.lock`` (flock, exclusive; released when the process ends, however it ends)."""
        self.root.mkdir(parents=True, exist_ok=True)
        with open(self.root / BUILD_LOCK, "a") as f:
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                log.info("feature store %s: another process is building tables; waiting for it", self.root)
                fcntl.flock(f, fcntl.LOCK_EX)
            yield  # closing the file releases the lock

    # ------------------------------------------------------------------ reading
    def _open(self, path: Path, kind: str, texts: list[str]) -> TextTable | None:
        """The table in ``path``; None when absent, or when it fails a check (then it is moved away)."""
        if not path.exists():
            return None
        try:
            return _read(path, kind, texts, self.encoder)
        except (OSError, ValueError, KeyError) as err:
            log.warning("feature store %s is unusable (%s): rebuilding it", path, err)
            _discard(path)
            return None

    # ------------------------------------------------------------------ writing
    def _build(self, path: Path, kind: str, texts: list[str], bar: tqdm) -> TextTable:
        """Write the table (under _build_lock, which made the root)."""
        tmp = path.parent / f".tmp-{path.name}-{os.getpid()}-{uuid.uuid4().hex[:8]}"
        tmp.mkdir()
        try:
            rows = self._encode_into(tmp, kind, texts, bar)
            manifest = {"version": STORE_VERSION, "kind": kind, "encoder": self.encoder.name, "dim": self.encoder.dim,
                        "count": len(texts), "rows": rows, "key": self.key(kind, texts), "dtype": STORE_DTYPE.str}
            (tmp / TEXTS).write_text(json.dumps(texts), encoding="utf-8")
            (tmp / MANIFEST).write_text(json.dumps(manifest, indent=1), encoding="utf-8")  # last: marks the folder whole
            try:
                os.rename(tmp, path)
            except OSError:  # another process renamed its copy first: keep that one
                if not path.is_dir():
                    raise
                log.info("feature store %s was built meanwhile by another process", path)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        return _read(path, kind, texts, self.encoder)

    def _encode_into(self, folder: Path, kind: str, texts: list[str], bar: tqdm) -> int:
        """Fill ``folder``'s .npy files with the rows of ``texts``: copied from the existing
        tables that hold them (:meth:`_donors`), the rest encoded in chunks; returns the number of rows."""
        dim = self.encoder.dim
        donors = self._donors(kind, texts, exclude=folder)
        fresh = [i for i, t in enumerate(texts) if t not in donors]
        if len(fresh) < len(texts):
            tables = {id(table) for table, _ in donors.values()}
            log.info("feature store: %d of %d %s copied from %d existing table(s), %d to encode",
                     len(texts) - len(fresh), len(texts), kind, len(tables), len(fresh))
            bar.update(len(texts) - len(fresh))
        if kind == SENTENCES:
            out = np.lib.format.open_memmap(folder / VECTORS, mode="w+", dtype=STORE_DTYPE, shape=(len(texts), dim))
            by_table: dict[int, tuple[TextTable, list[int], list[int]]] = {}  # id -> (table, its rows, our rows)
            for i, t in enumerate(texts):
                if t in donors:
                    table, j = donors[t]
                    entry = by_table.setdefault(id(table), (table, [], []))
                    entry[1].append(j)
                    entry[2].append(i)
            for table, src, dst in by_table.values():
                out[np.asarray(dst)] = table.vectors[np.asarray(src)]
            for k in range(0, len(fresh), ENCODE_CHUNK):
                idx = fresh[k : k + ENCODE_CHUNK]
                out[np.asarray(idx)] = _checked(self.encoder.encode([texts[i] for i in idx]), len(idx), dim, self.encoder.name)
                bar.update(len(idx))
            out.flush()
            del out
            return len(texts)
        parts: list[np.ndarray | None] = [None] * len(texts)
        for i, t in enumerate(texts):
            if t in donors:
                table, j = donors[t]
                parts[i] = np.asarray(table.vectors[int(table.offsets[j]) : int(table.offsets[j + 1])])
        for k in range(0, len(fresh), ENCODE_CHUNK):
            idx = fresh[k : k + ENCODE_CHUNK]
            for i, emb in zip(idx, self.encoder.encode_tokens([texts[i] for i in idx]), strict=True):
                parts[i] = _checked(emb, None, dim, self.encoder.name)
            bar.update(len(idx))
        vectors = np.concatenate(parts) if parts else np.zeros((0, dim), STORE_DTYPE)
        np.save(folder / VECTORS, vectors)
        np.save(folder / OFFSETS, np.concatenate([[0], np.cumsum([len(x) for x in parts])]).astype(np.int64))
        return len(vectors)

    def _donors(self, kind: str, texts: list[str], exclude: Path) -> dict[str, tuple[TextTable, int]]:
        """text -> (an existing table of this kind and encoder, its row index) for the strings
        of ``texts`` already stored; a table that fails its checks is skipped (and left for
        :meth:`_open` to rebuild when it is asked for)."""
        need, found = set(texts), {}
        if not self.root.is_dir():
            return found
        for path in sorted(self.root.glob(f"{self._prefix(kind)}*")):
            if not need:
                break
            if path == exclude or not path.is_dir():
                continue
            try:
                theirs = json.loads((path / TEXTS).read_text(encoding="utf-8"))
                table = _read(path, kind, theirs, self.encoder)  # the manifest names this encoder and dim
            except (OSError, ValueError, KeyError, TypeError) as err:
                log.debug("feature store %s not reused (%s)", path, err)
                continue
            for j, t in enumerate(theirs):
                if t in need:
                    found[t] = (table, j)
                    need.discard(t)
        return found


def _checked(x: np.ndarray, n: int | None, dim: int, name: str) -> np.ndarray:
    x = np.asarray(x, dtype=np.float32)
    if x.ndim != 2 or x.shape[1] != dim or (n is not None and len(x) != n):
        raise ValueError(f"encoder {name!r} returned shape {x.shape}, expected ({n if n is not None else 'T'}, {dim})")
    if not np.isfinite(x).all() or np.abs(x).max(initial=0.0) > np.finfo(STORE_DTYPE).max:
        raise ValueError(f"encoder {name!r} returned values that fp16 cannot hold (inf, nan or beyond {np.finfo(STORE_DTYPE).max})")
    return x.astype(STORE_DTYPE)


def _read(path: Path, kind: str, texts: list[str], encoder: TextEncoder) -> TextTable:
    """Open and check a table folder (ValueError / OSError / KeyError when it does not fit)."""
    m = json.loads((path / MANIFEST).read_text(encoding="utf-8"))
    want = {"version": STORE_VERSION, "kind": kind, "encoder": encoder.name, "dim": encoder.dim, "count": len(texts), "dtype": STORE_DTYPE.str}
    wrong = {k: m.get(k) for k, v in want.items() if m.get(k) != v}
    if wrong:
        raise ValueError(f"manifest has {wrong}, expected {({k: want[k] for k in wrong})}")
    vectors = np.load(path / VECTORS, mmap_mode="r")  # ValueError when the file is truncated
    if vectors.shape != (m["rows"], encoder.dim) or vectors.dtype != STORE_DTYPE:
        raise ValueError(f"{VECTORS} is {vectors.dtype} {vectors.shape}, the manifest says ({m['rows']}, {encoder.dim})")
    offsets = None
    if kind == TOKENS:
        offsets = np.load(path / OFFSETS)
        if offsets.shape != (len(texts) + 1,) or int(offsets[-1]) != m["rows"] or (np.diff(offsets) < 0).any():
            raise ValueError(f"{OFFSETS} does not fit {len(texts)} strings of {m['rows']} rows")
    return TextTable(path, kind, tuple(texts), vectors, offsets)


def _discard(path: Path) -> None:
    """Move a bad folder out of the way (atomically), then delete it."""
    trash = path.parent / f".trash-{path.name}-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    try:
        os.rename(path, trash)
    except OSError:
        return  # another process moved it already
    shutil.rmtree(trash, ignore_errors=True)
