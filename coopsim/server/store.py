"""Durable store of the mapping server: robots, observations, victim sightings and map versions.

One SQLite file in WAL mode (``PRAGMA journal_mode=WAL``) with ``synchronous=FULL`` by default: a
transaction that returned from :meth:`Store.add_observations` survives a crash of the process (and
with FULL, of the machine). The server acks observations only after that call returns, so an acked
observation is never lost. ``path=":memory:"`` gives a private in-memory store (in-process runs).

Observations are stored in the server's global feature space: one float64 row per observation with NaN
in the dimensions the robot did not observe, and the robot's own (x, y) estimate in separate columns
(metadata for co-observation rows, never a feature).
"""

from __future__ import annotations

import json
import logging
import os
import sqlite3
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from coopsim.errors import CoopsimError

log = logging.getLogger(__name__)

#: 2: observations carry the robot's position estimate (x, y); maps are protocol-2 MapUpdates
STORE_SCHEMA_VERSION = 2

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS robots (
    robot_id TEXT PRIMARY KEY, kind TEXT NOT NULL, feature_names TEXT NOT NULL, schema_id TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS observations (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    robot_id TEXT NOT NULL, seq INTEGER NOT NULL, time REAL NOT NULL, heading REAL,
    features BLOB NOT NULL, x REAL, y REAL,
    UNIQUE (robot_id, seq)
);
CREATE TABLE IF NOT EXISTS sightings (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    robot_id TEXT NOT NULL, time REAL NOT NULL, x REAL NOT NULL, y REAL NOT NULL, confidence REAL NOT NULL,
    UNIQUE (robot_id, time, x, y)
);
CREATE TABLE IF NOT EXISTS maps (version INTEGER PRIMARY KEY, time REAL NOT NULL, payload BLOB NOT NULL);
"""


class StoreError(CoopsimError):
    """The server's database cannot be opened, is foreign or does not match the server's settings."""


class StoreFault(StoreError):
    """A write could not be made durable: disk full, the db file vanished, was replaced or became
    read-only. Nothing of the failed transaction is stored; the server refuses the message with the
    retryable code ``unavailable`` (never an ack) and stops."""


@dataclass(frozen=True)
class RobotRecord:
    robot_id: str
    kind: str
    feature_names: tuple[str, ...]
    schema_id: str


@dataclass
class ObservationRows:
    """Observations as arrays (in id = arrival order unless sorted by the caller)."""

    ids: np.ndarray  # (n,) int64 store row ids (arrival order)
    robot_ids: list[str]
    seqs: np.ndarray  # (n,) int64
    times: np.ndarray  # (n,) float64
    headings: np.ndarray  # (n,) float64, NaN unknown
    X: np.ndarray  # (n, D) float64, NaN missing
    positions: np.ndarray  # (n, 2) float64, the robot's (x, y) estimate, NaN unknown

    def __len__(self) -> int:
        return int(self.seqs.shape[0])


class Store:
    """SQLite store. Not thread-safe: use it from the thread that created it (the server's)."""

    def __init__(self, path: str | Path, feature_names: Sequence[str], synchronous: str = "FULL") -> None:
        self.path = str(path)
        self.feature_names = tuple(feature_names)
        self.n_features = len(self.feature_names)
        if synchronous.upper() not in ("NORMAL", "FULL", "EXTRA"):
            raise StoreError(f"synchronous must be NORMAL, FULL or EXTRA, got {synchronous!r}")
        if self.path != ":memory:":
            parent = Path(self.path).resolve().parent
            if not parent.is_dir():
                raise StoreError(f"database {self.path}: folder {parent} does not exist")
            target = Path(self.path)
            if target.exists() and not os.access(target, os.R_OK | os.W_OK):
                raise StoreError(f"database {self.path}: not writable (permission denied)")
            if not target.exists() and not os.access(parent, os.W_OK | os.X_OK):
                raise StoreError(f"database {self.path}: folder {parent} is not writable")
        try:
            self.db = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False)
            self.db.execute("PRAGMA busy_timeout=5000")
            mode = self.db.execute("PRAGMA journal_mode=WAL").fetchone()[0]
            self.db.execute(f"PRAGMA synchronous={synchronous.upper()}")
            self.db.executescript(_SCHEMA)
        except sqlite3.DatabaseError as exc:
            raise StoreError(f"database {self.path}: cannot open ({exc})") from None
        if self.path != ":memory:" and mode.lower() != "wal":
            raise StoreError(f"database {self.path}: could not switch to WAL mode (got {mode})")
        self._identity = self._file_identity()
        self._grouped = False
        self._check_meta()

    def _file_identity(self) -> tuple[int, int] | None:
        if self.path == ":memory:":
            return None
        try:
            st = os.stat(self.path)
        except OSError:
            return None
        return (st.st_dev, st.st_ino)

    def check_file(self) -> None:
        """StoreFault unless the db file is still the one opened (not deleted, not replaced) and
        writable. SQLite keeps writing into an unlinked file without an error, so this is checked
        around every commit: an ack is sent only for rows in the file that a restart will read."""
        if self.path == ":memory:":
            return
        ident = self._file_identity()
        if ident is None:
            raise StoreFault(f"database {self.path}: the file vanished while the server was running")
        if ident != self._identity:
            raise StoreFault(f"database {self.path}: the file was replaced while the server was running")
        if not os.access(self.path, os.W_OK):
            raise StoreFault(f"database {self.path}: the file became read-only")

    @staticmethod
    def stored_feature_names(path: str | Path) -> tuple[str, ...] | None:
        """Feature names recorded in an existing store file (None if the file does not exist)."""
        if str(path) == ":memory:" or not Path(path).is_file():
            return None
        try:
            db = sqlite3.connect(f"file:{Path(path).resolve()}?mode=ro", uri=True)
            try:
                if Path(path).stat().st_size == 0:
                    return None
                tables = {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
                if "meta" not in tables:
                    raise StoreError(f"database {path}: not a coopsim server store (no meta table)")
                row = db.execute("SELECT value FROM meta WHERE key='feature_names'").fetchone()
            finally:
                db.close()
        except sqlite3.DatabaseError as exc:
            raise StoreError(f"database {path}: cannot read ({exc})") from None
        return None if row is None else tuple(json.loads(row[0]))

    # ---- meta --------------------------------------------------------------------------------------

    def _check_meta(self) -> None:
        meta = dict(self.db.execute("SELECT key, value FROM meta").fetchall())
        if not meta:
            with self._tx():
                self.db.executemany(
                    "INSERT INTO meta (key, value) VALUES (?, ?)",
                    [
                        ("format", "coopsim.server.store"),
                        ("schema_version", str(STORE_SCHEMA_VERSION)),
                        ("feature_names", json.dumps(list(self.feature_names))),
                    ],
                )
            return
        if meta.get("format") != "coopsim.server.store":
            raise StoreError(
                f"database {self.path}: not a coopsim server store (format {meta.get('format')!r})"
            )
        if meta.get("schema_version") != str(STORE_SCHEMA_VERSION):
            old = meta.get("schema_version", "?")
            why = (
                " (an older coopsim's store: its observations have no positions and its maps use "
                "protocol 1; there is no migration)"
                if old.isdigit() and int(old) < STORE_SCHEMA_VERSION
                else ""
            )
            raise StoreError(
                f"database {self.path}: store schema version {old} (this coopsim uses "
                f"{STORE_SCHEMA_VERSION}){why}; start the server with a new --db"
            )
        stored = tuple(json.loads(meta.get("feature_names", "[]")))
        if stored != self.feature_names:
            raise StoreError(
                f"database {self.path}: holds observations over {len(stored)} feature dims "
                f"{list(stored)[:5]}..., the server was started with {len(self.feature_names)} "
                f"{list(self.feature_names)[:5]}...; use another --db or the same features"
            )

    class _Tx:
        """One write transaction; any SQLite failure (disk full, read-only, I/O) or a db file that is
        not the one opened, before or after the commit, becomes a StoreFault. Inside a
        :meth:`Store.group` it is part of the group's transaction (committed with it)."""

        def __init__(self, store: Store) -> None:
            self.store = store

        def __enter__(self) -> sqlite3.Connection:
            if self.store._grouped:
                if not self.store.db.in_transaction:  # an earlier write of the group failed
                    raise StoreFault(f"database {self.store.path}: the group's transaction failed")
                return self.store.db
            self.store.check_file()
            try:
                self.store.db.execute("BEGIN IMMEDIATE")
            except sqlite3.Error as exc:
                raise StoreFault(f"database {self.store.path}: cannot write ({exc})") from None
            return self.store.db

        def __exit__(self, et: object, ev: object, tb: object) -> bool:
            db = self.store.db
            if self.store._grouped:
                if et is None:
                    return False
                self._rollback()  # the whole group is lost: its caller acks none of it
                if isinstance(ev, sqlite3.Error):
                    raise StoreFault(f"database {self.store.path}: cannot write ({ev})") from None
                return False
            if et is None:
                try:
                    db.execute("COMMIT")
                except sqlite3.Error as exc:
                    self._rollback()
                    raise StoreFault(f"database {self.store.path}: commit failed ({exc})") from None
                self.store.check_file()
                return False
            self._rollback()
            if isinstance(ev, sqlite3.Error):
                raise StoreFault(f"database {self.store.path}: cannot write ({ev})") from None
            return False

        def _rollback(self) -> None:
            try:
                if self.store.db.in_transaction:
                    self.store.db.execute("ROLLBACK")
            except sqlite3.Error:  # the transaction is gone with the failure
                pass

    def _tx(self) -> Store._Tx:
        return Store._Tx(self)

    class _Group(_Tx):
        """Group commit: the writes inside share one transaction, committed (one fsync) at the end."""

        def __enter__(self) -> sqlite3.Connection:
            if self.store._grouped:
                raise RuntimeError("store groups do not nest")
            db = Store._Tx.__enter__(self)
            self.store._grouped = True
            return db

        def __exit__(self, et: object, ev: object, tb: object) -> bool:
            self.store._grouped = False
            if et is None and not self.store.db.in_transaction:  # a write inside failed (rolled back)
                raise StoreFault(f"database {self.store.path}: the group's transaction failed")
            return Store._Tx.__exit__(self, et, ev, tb)

    def group(self) -> Store._Group:
        """One transaction for several writes (``with store.group(): ...``): a write's method returns
        before its rows are durable, and the group's exit commits them all at once or raises
        StoreFault; the caller sends no ack for anything written in a group before its exit."""
        return Store._Group(self)

    # ---- robots ------------------------------------------------------------------------------------

    def put_robot(self, rec: RobotRecord) -> None:
        with self._tx():
            self.db.execute(
                "INSERT INTO robots (robot_id, kind, feature_names, schema_id) VALUES (?, ?, ?, ?) "
                "ON CONFLICT(robot_id) DO UPDATE SET kind=excluded.kind, "
                "feature_names=excluded.feature_names, schema_id=excluded.schema_id",
                (rec.robot_id, rec.kind, json.dumps(list(rec.feature_names)), rec.schema_id),
            )

    def robots(self) -> dict[str, RobotRecord]:
        rows = self.db.execute(
            "SELECT robot_id, kind, feature_names, schema_id FROM robots ORDER BY robot_id"
        )
        return {r[0]: RobotRecord(r[0], r[1], tuple(json.loads(r[2])), r[3]) for r in rows}

    # ---- observations ------------------------------------------------------------------------------

    def known_seqs(self, robot_id: str, seqs: Sequence[int]) -> set[int]:
        """Which of ``seqs`` are already stored for this robot."""
        out: set[int] = set()
        seqs = [int(s) for s in seqs]
        for k in range(0, len(seqs), 500):
            part = seqs[k : k + 500]
            q = f"SELECT seq FROM observations WHERE robot_id=? AND seq IN ({','.join('?' * len(part))})"
            out.update(r[0] for r in self.db.execute(q, (robot_id, *part)))
        return out

    def count_range(self, robot_id: str, lo: int, hi: int) -> int:
        """How many of this robot's seqs lo..hi (inclusive) are stored (an index range count)."""
        r = self.db.execute(
            "SELECT COUNT(*) FROM observations WHERE robot_id=? AND seq BETWEEN ? AND ?", (robot_id, lo, hi)
        ).fetchone()
        return int(r[0])

    def neighbour_times(self, robot_id: str, seq: int) -> tuple[float | None, float | None]:
        """Times of the stored observations just before and just after ``seq`` (None if none)."""
        before = self.db.execute(
            "SELECT time FROM observations WHERE robot_id=? AND seq<? ORDER BY seq DESC LIMIT 1",
            (robot_id, seq),
        ).fetchone()
        after = self.db.execute(
            "SELECT time FROM observations WHERE robot_id=? AND seq>? ORDER BY seq ASC LIMIT 1",
            (robot_id, seq),
        ).fetchone()
        return (before[0] if before else None, after[0] if after else None)

    def last_seq(self, robot_id: str) -> int:
        r = self.db.execute("SELECT MAX(seq) FROM observations WHERE robot_id=?", (robot_id,)).fetchone()
        return -1 if r is None or r[0] is None else int(r[0])

    def add_observations(
        self,
        robot_id: str,
        seqs: np.ndarray,
        times: np.ndarray,
        headings: np.ndarray,
        X: np.ndarray,
        sightings: Sequence[tuple[float, float, float, float]] = (),
        positions: np.ndarray | None = None,
    ) -> np.ndarray:
        """Insert observations (global-space rows, positions (n, 2) NaN = unknown) and sightings (time,
        x, y, confidence) in one committed transaction; returns the new store ids. Existing (robot, seq)
        are skipped."""
        if X.ndim != 2 or X.shape[1] != self.n_features or X.shape[0] != len(seqs):
            raise ValueError(f"X must be ({len(seqs)}, {self.n_features}), got {X.shape}")
        P = np.full((len(seqs), 2), np.nan) if positions is None else np.asarray(positions, dtype=float)
        if P.shape != (len(seqs), 2):
            raise ValueError(f"positions must be ({len(seqs)}, 2), got {P.shape}")
        rows = [
            (
                robot_id,
                int(s),
                float(t),
                None if np.isnan(h) else float(h),
                np.ascontiguousarray(x, dtype="<f8").tobytes(),
                None if np.isnan(p).any() else float(p[0]),
                None if np.isnan(p).any() else float(p[1]),
            )
            for s, t, h, x, p in zip(seqs, times, headings, X, P, strict=True)
        ]
        with self._tx():
            before = self.db.execute("SELECT COALESCE(MAX(id), 0) FROM observations").fetchone()[0]
            self.db.executemany(
                "INSERT OR IGNORE INTO observations (robot_id, seq, time, heading, features, x, y) "
                "VALUES (?, ?, ?, ?, ?, ?, ?)",
                rows,
            )
            self.db.executemany(
                "INSERT OR IGNORE INTO sightings (robot_id, time, x, y, confidence) VALUES (?, ?, ?, ?, ?)",
                [(robot_id, *s) for s in sightings],
            )
            cur = self.db.execute("SELECT id FROM observations WHERE id>? ORDER BY id", (before,))
            ids = [r[0] for r in cur]
        return np.asarray(ids, dtype=np.int64)

    def count_observations(self, robot_id: str | None = None) -> int:
        if robot_id is None:
            return int(self.db.execute("SELECT COUNT(*) FROM observations").fetchone()[0])
        cur = self.db.execute("SELECT COUNT(*) FROM observations WHERE robot_id=?", (robot_id,))
        return int(cur.fetchone()[0])

    def seqs_of(self, robot_id: str) -> list[int]:
        cur = self.db.execute("SELECT seq FROM observations WHERE robot_id=? ORDER BY seq", (robot_id,))
        return [r[0] for r in cur]

    _COLUMNS = "id, robot_id, seq, time, heading, features, x, y"

    def _rows(self, cursor: sqlite3.Cursor) -> ObservationRows:
        ids, robots, seqs, times, heads, feats, pos = [], [], [], [], [], [], []
        for i, r, s, t, h, f, x, y in cursor:
            ids.append(i)
            robots.append(r)
            seqs.append(s)
            times.append(t)
            heads.append(np.nan if h is None else h)
            feats.append(f)
            pos.append((np.nan, np.nan) if x is None or y is None else (x, y))
        X = (
            np.frombuffer(b"".join(feats), dtype="<f8").reshape(len(feats), self.n_features).copy()
            if feats
            else np.zeros((0, self.n_features))
        )
        return ObservationRows(
            ids=np.asarray(ids, dtype=np.int64),
            robot_ids=robots,
            seqs=np.asarray(seqs, dtype=np.int64),
            times=np.asarray(times, dtype=np.float64),
            headings=np.asarray(heads, dtype=np.float64),
            X=X,
            positions=np.asarray(pos, dtype=np.float64).reshape(len(pos), 2),
        )

    def recent_observations(self, limit: int) -> ObservationRows:
        """The ``limit`` most recently stored observations, in arrival order."""
        cur = self.db.execute(
            f"SELECT {self._COLUMNS} FROM (SELECT * FROM observations ORDER BY id DESC LIMIT ?) ORDER BY id",
            (int(limit),),
        )
        return self._rows(cur)

    def observations_by_ids(self, ids: Sequence[int]) -> ObservationRows:
        ids = [int(i) for i in ids]
        parts = []
        for k in range(0, len(ids), 500):
            part = ids[k : k + 500]
            cur = self.db.execute(
                f"SELECT {self._COLUMNS} FROM observations "
                f"WHERE id IN ({','.join('?' * len(part))}) ORDER BY id",
                part,
            )
            parts.append(self._rows(cur))
        if not parts:
            return self._rows(iter(()))  # type: ignore[arg-type]
        return ObservationRows(
            ids=np.concatenate([p.ids for p in parts]),
            robot_ids=[r for p in parts for r in p.robot_ids],
            seqs=np.concatenate([p.seqs for p in parts]),
            times=np.concatenate([p.times for p in parts]),
            headings=np.concatenate([p.headings for p in parts]),
            X=np.concatenate([p.X for p in parts]),
            positions=np.concatenate([p.positions for p in parts]),
        )

    def iter_observations(self, chunk: int = 10_000) -> Iterator[ObservationRows]:
        """All observations in arrival order, in chunks."""
        last = 0
        while True:
            cur = self.db.execute(
                f"SELECT {self._COLUMNS} FROM observations WHERE id>? ORDER BY id LIMIT ?",
                (last, chunk),
            )
            rows = self._rows(cur)
            if len(rows) == 0:
                return
            last = int(rows.ids[-1])
            yield rows

    def iter_observation_features(
        self, chunk: int = 10_000
    ) -> Iterator[tuple[list[str], np.ndarray, np.ndarray]]:
        """(robot ids, times (n,), features X (n, D)) of all observations in arrival order, in chunks:
        the columns :meth:`iter_observations` reads that a scorer of the whole mission needs (the
        report's map measures), read at half its cost (no seqs, headings, positions, per-row tuples)."""
        last = 0
        while True:
            got = self.db.execute(
                "SELECT id, robot_id, time, features FROM observations WHERE id>? ORDER BY id LIMIT ?",
                (last, chunk),
            ).fetchall()
            if not got:
                return
            ids, robots, times, feats = zip(*got, strict=True)
            last = int(ids[-1])
            X = np.frombuffer(b"".join(feats), dtype="<f8").reshape(len(feats), self.n_features).copy()
            yield list(robots), np.asarray(times, dtype=np.float64), X

    def nearest_observation(self, robot_id: str, time: float) -> tuple[int, float] | None:
        """(store id, time) of this robot's observation closest in time to ``time`` (ties: earlier)."""
        before = self.db.execute(
            "SELECT id, time FROM observations WHERE robot_id=? AND time<=? "
            "ORDER BY time DESC, seq DESC LIMIT 1",
            (robot_id, time),
        ).fetchone()
        after = self.db.execute(
            "SELECT id, time FROM observations WHERE robot_id=? AND time>? "
            "ORDER BY time ASC, seq ASC LIMIT 1",
            (robot_id, time),
        ).fetchone()
        cands = [c for c in (before, after) if c is not None]
        if not cands:
            return None
        best = min(cands, key=lambda c: abs(c[1] - time))
        return int(best[0]), float(best[1])

    # ---- sightings ---------------------------------------------------------------------------------

    def sightings(self, limit: int | None = None) -> list[tuple[str, float, float, float, float]]:
        """Victim sightings (robot_id, time, x, y, confidence) in arrival order (the first ``limit``)."""
        q = "SELECT robot_id, time, x, y, confidence FROM sightings ORDER BY id"
        cur = self.db.execute(q + " LIMIT ?", (int(limit),)) if limit is not None else self.db.execute(q)
        return [tuple(r) for r in cur]  # type: ignore[misc]

    # ---- maps --------------------------------------------------------------------------------------

    def add_map(self, version: int, time: float, payload: bytes) -> None:
        """Store a map version and raise the stored version high-water mark (meta ``map_version``)."""
        with self._tx():
            self.db.execute(
                "INSERT INTO maps (version, time, payload) VALUES (?, ?, ?)", (version, time, payload)
            )
            self.db.execute(
                "INSERT INTO meta (key, value) VALUES ('map_version', ?) "
                "ON CONFLICT(key) DO UPDATE SET value=excluded.value "
                "WHERE CAST(excluded.value AS INTEGER) > CAST(meta.value AS INTEGER)",
                (str(int(version)),),
            )

    def map_version_mark(self) -> int:
        """The highest map version ever stored in this db (-1 if none): versions never go back."""
        r = self.db.execute("SELECT value FROM meta WHERE key='map_version'").fetchone()
        return int(r[0]) if r is not None and str(r[0]).lstrip("-").isdigit() else -1

    def last_time(self, robot_id: str) -> float | None:
        """Time of this robot's observation with the highest seq (None if none)."""
        r = self.db.execute(
            "SELECT time FROM observations WHERE robot_id=? ORDER BY seq DESC LIMIT 1", (robot_id,)
        ).fetchone()
        return None if r is None else float(r[0])

    def latest_map(self) -> tuple[int, bytes] | None:
        r = self.db.execute("SELECT version, payload FROM maps ORDER BY version DESC LIMIT 1").fetchone()
        return None if r is None else (int(r[0]), bytes(r[1]))

    def prune_maps(self, keep: int) -> None:
        """Delete all but the ``keep`` newest map versions."""
        with self._tx():
            self.db.execute(
                "DELETE FROM maps WHERE version NOT IN "
                "(SELECT version FROM maps ORDER BY version DESC LIMIT ?)",
                (int(keep),),
            )

    def map_versions(self) -> list[int]:
        return [r[0] for r in self.db.execute("SELECT version FROM maps ORDER BY version")]

    def close(self) -> None:
        try:
            self.db.close()
        except sqlite3.Error:  # pragma: no cover
            pass
