"""A disk cache of sentence embeddings in front of any :class:`TextEncoder`.

One SQLite file holds the vectors of every encoder, keyed by (encoder name, text). Only
texts not in the file are encoded, each distinct string once: REVERIE's ~380k view
descriptions hold far fewer distinct strings. Several processes may share one cache
directory (WAL journal + busy timeout); avoid network filesystems, where SQLite locking
is unreliable. Per-token embeddings are not cached.
"""

from __future__ import annotations

import logging
import os
import sqlite3
import threading
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from navq_core.encoders.base import PROGRESS_MIN_TEXTS, TextEncoder, as_text_list, empty_embeddings
from navq_core.errors import NavqInputError

logger = logging.getLogger(__name__)

CACHE_DIR_ENV = "NAVQ_CACHE_DIR"  # overrides the default cache directory
DEFAULT_CACHE_DIR = Path("~/.cache/navq")  # per-user, XDG-style; expanded when used
CACHE_FILENAME = "text_embeddings.sqlite3"
SCHEMA_VERSION = 1  # bump when the table layout changes; stored in PRAGMA user_version
SQLITE_TIMEOUT_S = 60.0  # another process may hold the write lock while it commits a chunk
# Switching a new file to WAL needs an exclusive lock, and SQLite's busy handler does not
# always wait for it (two processes creating the cache at once): retry this often.
WAL_RETRY_S = 0.05
SQLITE_MAX_PARAMS = 500  # '?' per query, well below SQLite's limit (999 on old builds)
# Encode and commit new texts this many at a time: a crash loses one chunk, and a chunk is
# small enough that the wrapped encoder shows no progress bar of its own.
WRITE_CHUNK = PROGRESS_MIN_TEXTS
_VECTOR_DTYPE = np.dtype("<f4")  # stored byte order is fixed so cache files are portable

# A rowid table, not WITHOUT ROWID: SQLite advises against WITHOUT ROWID for rows as big as
# a 384-d vector (1.5 KiB); here it made the file 3x larger.
_SCHEMA = """
CREATE TABLE IF NOT EXISTS encoders (name TEXT PRIMARY KEY, dim INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS embeddings (encoder TEXT NOT NULL, text TEXT NOT NULL, vec BLOB NOT NULL);
CREATE UNIQUE INDEX IF NOT EXISTS embeddings_key ON embeddings (encoder, text);
"""


def default_cache_dir() -> Path:
    """``$NAVQ_CACHE_DIR`` if set, else ``~/.cache/navq``."""
    return Path(os.environ.get(CACHE_DIR_ENV) or DEFAULT_CACHE_DIR).expanduser()


@dataclass
class CacheStats:
    """Counts of distinct texts found in / added to the cache by one encoder instance."""

    hits: int = 0
    misses: int = 0


class CachedTextEncoder(TextEncoder):
    """``encoder`` behind an SQLite cache in ``cache_dir`` (default: :func:`default_cache_dir`).

    Raises:
        NavqInputError: the cache file holds ``encoder.name`` vectors of another
            dimension, or was written by an incompatible navq version.
    """

    def __init__(self, encoder: TextEncoder, cache_dir: str | Path | None = None) -> None:
        self.encoder = encoder
        self.path = Path(cache_dir if cache_dir is not None else default_cache_dir()).expanduser() / CACHE_FILENAME
        self.stats = CacheStats()
        self._lock = threading.Lock()  # one connection, shared by the threads of this process
        self._conn: sqlite3.Connection | None = None
        self._conn_pid: int | None = None  # a connection must not cross a fork
        with self._lock:
            self._connection()  # open now so a dimension mismatch fails at construction

    @property
    def name(self) -> str:
        return self.encoder.name

    @property
    def dim(self) -> int:
        return self.encoder.dim

    def encode(self, texts: Sequence[str]) -> np.ndarray:
        texts = as_text_list(texts)
        if not texts:
            return empty_embeddings(self.dim)
        unique = list(dict.fromkeys(texts))  # distinct texts, first-seen order
        with self._lock:
            found = self._lookup(unique)
        missing = [t for t in unique if t not in found]
        self.stats.hits += len(unique) - len(missing)
        self.stats.misses += len(missing)
        if missing:
            log = logger.info if len(missing) >= PROGRESS_MIN_TEXTS else logger.debug  # only big jobs are news
            log("%s: encoding %d new texts (%d cached)", self.name, len(missing), len(found))
        for start in self._chunk_starts(len(missing)):
            chunk = missing[start : start + WRITE_CHUNK]
            vectors = self._encode_checked(chunk)
            with self._lock:
                self._store(chunk, vectors)
            found.update(zip(chunk, vectors))
        row_of = {t: i for i, t in enumerate(unique)}
        table = np.stack([found[t] for t in unique]).astype(np.float32, copy=False)  # (U, dim)
        return table[[row_of[t] for t in texts]]  # (N, dim)

    def encode_tokens(self, texts: Sequence[str]) -> list[np.ndarray]:
        return self.encoder.encode_tokens(texts)  # not cached: too big, and rarely repeated

    def close(self) -> None:
        """Close the database connection (reopened automatically on next use)."""
        with self._lock:
            if self._conn is not None:
                self._conn.close()
                self._conn = None

    def num_cached(self) -> int:
        """Number of vectors cached for this encoder (all processes' writes included)."""
        with self._lock:
            query = "SELECT COUNT(*) FROM embeddings WHERE encoder = ?"
            return int(self._connection().execute(query, (self.name,)).fetchone()[0])

    def _chunk_starts(self, n: int) -> Iterable[int]:
        starts = range(0, n, WRITE_CHUNK)
        if n <= PROGRESS_MIN_TEXTS:
            return starts
        from tqdm.auto import tqdm  # lazy: only big jobs pay for the import

        return tqdm(starts, desc=f"{self.name} (cache misses)", unit="chunk")

    def _encode_checked(self, chunk: list[str]) -> np.ndarray:
        vectors = np.asarray(self.encoder.encode(chunk), dtype=_VECTOR_DTYPE)
        if vectors.shape != (len(chunk), self.dim):
            raise ValueError(f"{self.name} returned {vectors.shape} for {len(chunk)} texts, expected dim {self.dim}")
        return vectors

    def _connection(self) -> sqlite3.Connection:
        if self._conn is None or self._conn_pid != os.getpid():
            self._conn = self._open()
            self._conn_pid = os.getpid()
        return self._conn

    def _open(self) -> sqlite3.Connection:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # isolation_level=None: autocommit, with explicit BEGIN IMMEDIATE around writes.
        conn = sqlite3.connect(self.path, timeout=SQLITE_TIMEOUT_S, isolation_level=None, check_same_thread=False)
        try:
            stored_dim = self._init_schema(conn)
            if stored_dim != self.dim:
                raise NavqInputError(
                    f"cache holds {stored_dim}-d vectors for encoder {self.name!r}, but it gives "
                    f"{self.dim}-d: delete the file or use another cache directory",
                    source=self.path,
                )
        except sqlite3.DatabaseError as e:
            conn.close()
            raise NavqInputError(f"unusable embedding cache ({e})", source=self.path) from e
        except NavqInputError:
            conn.close()
            raise
        return conn

    def _init_schema(self, conn: sqlite3.Connection) -> int:
        """Create the tables if needed, register this encoder; return its stored dim."""
        _enable_wal(conn)  # readers never block the one writer
        conn.execute("PRAGMA synchronous=NORMAL")  # safe with WAL; a crash loses at most the last commit
        version = conn.execute("PRAGMA user_version").fetchone()[0]
        if version not in (0, SCHEMA_VERSION):
            raise NavqInputError(
                f"cache schema version {version}, this navq reads {SCHEMA_VERSION}: delete the file",
                source=self.path,
            )
        conn.executescript(f"BEGIN IMMEDIATE; {_SCHEMA} PRAGMA user_version = {SCHEMA_VERSION}; COMMIT;")
        conn.execute("INSERT OR IGNORE INTO encoders (name, dim) VALUES (?, ?)", (self.name, self.dim))
        return int(conn.execute("SELECT dim FROM encoders WHERE name = ?", (self.name,)).fetchone()[0])

    def _lookup(self, texts: list[str]) -> dict[str, np.ndarray]:
        conn = self._connection()
        found: dict[str, np.ndarray] = {}
        for start in range(0, len(texts), SQLITE_MAX_PARAMS):
            chunk = texts[start : start + SQLITE_MAX_PARAMS]
            marks = ",".join("?" * len(chunk))
            query = f"SELECT text, vec FROM embeddings WHERE encoder = ? AND text IN ({marks})"
            for text, blob in conn.execute(query, (self.name, *chunk)):
                vector = np.frombuffer(blob, dtype=_VECTOR_DTYPE)
                if vector.shape != (self.dim,):
                    raise NavqInputError(
                        f"cached vector for {text[:40]!r} has {vector.size} values, expected {self.dim}",
                        source=self.path,
                    )
                found[text] = vector
        return found

    def _store(self, texts: list[str], vectors: np.ndarray) -> None:
        conn = self._connection()
        rows = [(self.name, t, v.tobytes()) for t, v in zip(texts, vectors)]
        conn.execute("BEGIN IMMEDIATE")  # take the write lock up front (waits up to the timeout)
        try:
            # OR IGNORE: another process may have stored the same text meanwhile.
            conn.executemany("INSERT OR IGNORE INTO embeddings (encoder, text, vec) VALUES (?, ?, ?)", rows)
        except sqlite3.Error:
            conn.execute("ROLLBACK")
            raise
        conn.execute("COMMIT")


def _enable_wal(conn: sqlite3.Connection) -> None:
    """PRAGMA journal_mode=WAL, retried while another process holds the lock (SQLITE_TIMEOUT_S at most)."""
    deadline = time.monotonic() + SQLITE_TIMEOUT_S
    while True:
        try:
            conn.execute("PRAGMA journal_mode=WAL")
            return
        except sqlite3.OperationalError as err:
            if "locked" not in str(err) or time.monotonic() > deadline:
                raise
            time.sleep(WAL_RETRY_S)
