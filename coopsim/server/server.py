"""The mapping server: ingests every robot's observations, builds the shared topological map.

Message handling (see ``docs/protocol.md``):

* ``Hello`` registers a robot (kind, ordered feature dims, which must be global dims of the server);
  the reply is a ``Welcome`` and, when a map exists, the current ``MapUpdate`` (a late joiner gets the
  map at once).
* ``ObservationBatch`` rows are checked against the robot's hello schema, deduplicated by
  (robot, seq), checked for time order against the robot's stored stream, written to the store in one
  committed transaction and only then acknowledged (``Ack`` lists every seq now stored, new or not).
* ``MapRequest`` is answered with the current ``MapUpdate``.
* Anything malformed, foreign, out of order or unexpected gets an ``Error`` reply and a log line; the
  server never raises out of :meth:`MappingServer.handle`.

Mapping runs at a low rate (figure 2.3): when ``map_every`` new observations arrived or
``map_period_s`` of sim time passed since the last map (and at least ``min_observations`` exist). It
feeds the map builder (dynamic EM on a bounded buffer), then re-learns each robot's links A, theta from
its own seq-ordered stream in the buffer and pools them per kind (``"kind:<kind>"``), annotates states
with victim sightings (the state of the robot's observation nearest in time to the sighting) and with
visits per robot kind (traversability), stores the new map version and returns it for broadcast.

Everything is deterministic given the sequence of messages (no wall clock, seeded builder), so the
in-process transport gives reproducible runs. ``coopsim serve`` sets ``background_mapping``: the fit
runs in a worker thread while the server keeps ingesting and acking, and its map is published by the
first ``pump`` after it finishes.
"""

from __future__ import annotations

import logging
import time as _time
from collections import Counter, deque
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from coopsim.errors import CoopsimError
from coopsim.server import messages as M
from coopsim.server.builder import DynamicEMBuilder, MapBuilder, assign_states, learn_links, links_from_counts
from coopsim.server.store import RobotRecord, Store
from coopsim.server.transport import ServerEndpoint
from coopsim.topo.map import TopologicalMap

log = logging.getLogger(__name__)


@dataclass
class ServerConfig:
    """Mapping-server settings.

    map_period_s: sim seconds between map updates (figure 2.3: mapping is the slowest loop).
    map_every: or after this many new observations, whichever comes first.
    min_observations: no map before this many observations are stored.
    buffer_size: bounded buffer of recent observations used for links and visits (and the EM refill).
    link_prior_weight: weight of the (3.4) initial model added to the expected transition counts.
    synchronous: SQLite synchronous mode, FULL (default) or NORMAL (WAL: still safe against a crash
        of the server process, not against power loss).
    random_state: seed of the map builder.
    keep_maps: how many map versions the store keeps (0 = all).
    background_mapping: run the EM fit in a worker thread so ingest and acks continue meanwhile
        (``coopsim serve``); off by default, because then runs depend on thread timing.
    """

    map_period_s: float = 5.0
    map_every: int = 400
    min_observations: int = 30
    buffer_size: int = 2000
    link_prior_weight: float = 1.0
    synchronous: str = "FULL"
    random_state: int = 0
    keep_maps: int = 20
    background_mapping: bool = False

    def __post_init__(self) -> None:
        bad = [
            f"{name} = {value!r} (expected {rule})"
            for name, value, ok, rule in (
                ("map_period_s", self.map_period_s, self.map_period_s > 0, "> 0"),
                ("map_every", self.map_every, self.map_every >= 1, ">= 1"),
                ("buffer_size", self.buffer_size, self.buffer_size >= 2, ">= 2"),
                ("min_observations", self.min_observations, self.min_observations >= 1, ">= 1"),
            )
            if not ok
        ]
        if bad:
            raise CoopsimError("server config: " + "; ".join(bad))


@dataclass
class ServerStats:
    batches: int = 0
    observations_new: int = 0
    observations_duplicate: int = 0
    acks: int = 0
    errors: Counter = field(default_factory=Counter)
    map_updates: int = 0
    last_map_seconds: float = 0.0


@dataclass
class _Recent:
    robot_id: str
    kind: str
    seq: int
    time: float
    heading: float
    row: np.ndarray


class MappingServer:
    """Central mapping server. Not thread-safe: call it from one thread (transports queue for it).

    ``db_path`` is the SQLite file (":memory:" for a throw-away store). On start, robots,
    observations (the recent buffer) and the latest map are loaded from it, so a restarted server
    continues where it stopped. ``initial_map`` (warm start) is used only when the store has no map.
    """

    def __init__(
        self,
        feature_names: Sequence[str],
        config: ServerConfig | None = None,
        db_path: str | Path = ":memory:",
        builder: MapBuilder | None = None,
        initial_map: TopologicalMap | None = None,
    ) -> None:
        self.feature_names = tuple(feature_names)
        if not self.feature_names or len(set(self.feature_names)) != len(self.feature_names):
            raise CoopsimError("server: feature_names must be a non-empty list of unique names")
        self._index = {n: k for k, n in enumerate(self.feature_names)}
        self.config = config or ServerConfig()
        self.store = Store(db_path, self.feature_names, synchronous=self.config.synchronous)
        self.builder: MapBuilder = builder or DynamicEMBuilder(
            self.feature_names,
            random_state=self.config.random_state,
            min_observations=self.config.min_observations,
            buffer_size=self.config.buffer_size,
        )
        self.stats = ServerStats()
        self.robots: dict[str, RobotRecord] = self.store.robots()
        self._cols: dict[str, np.ndarray] = {
            r: self._columns(rec.feature_names) for r, rec in self.robots.items()
        }
        self._last: dict[str, tuple[int, float]] = {}
        self._recent: deque[_Recent] = deque(maxlen=self.config.buffer_size)
        self._new_rows: list[np.ndarray] = []
        self.map: TopologicalMap | None = None
        self.map_version = -1
        self.map_update: M.MapUpdate | None = None
        self._map_bytes: bytes | None = None
        self._last_map_time = -np.inf
        self._latest_time = -np.inf
        self._new_since_map = 0
        self._n_stored = self.store.count_observations()
        self._executor: ThreadPoolExecutor | None = None
        self._job: tuple | None = None
        self._restore(initial_map)

    # ---- start-up ----------------------------------------------------------------------------------

    def _columns(self, names: Sequence[str]) -> np.ndarray:
        return np.array([self._index[n] for n in names], dtype=np.int64)

    def _restore(self, initial_map: TopologicalMap | None) -> None:
        for rid in self.robots:
            last = self.store.last_seq(rid)
            if last >= 0:
                t = self.store.neighbour_times(rid, last + 1)[0]
                self._last[rid] = (last, float(t))
        rows = self.store.recent_observations(self.config.buffer_size)
        for k in range(len(rows)):
            rid = rows.robot_ids[k]
            kind = self.robots[rid].kind if rid in self.robots else "unknown"
            self._recent.append(
                _Recent(
                    rid, kind, int(rows.seqs[k]), float(rows.times[k]), float(rows.headings[k]), rows.X[k]
                )
            )
        if len(rows):
            self._latest_time = float(rows.times.max())
        latest = self.store.latest_map()
        if latest is not None:
            version, payload = latest
            upd = M.decode(payload)
            if not isinstance(upd, M.MapUpdate) or upd.map is None:
                raise CoopsimError(f"database {self.store.path}: map version {version} is not a map")
            self.map = TopologicalMap.from_dict(upd.map, source=f"{self.store.path} map v{version}")
            self.builder.warm_start(self.map)
            self.map_version, self.map_update, self._map_bytes = version, upd, payload
            self._last_map_time = upd.time
            self._new_since_map = max(0, self._n_stored - upd.n_observations)
            log.info(
                "server: resumed from %s: %d robots, %d observations, map v%d (%d states)",
                self.store.path,
                len(self.robots),
                self._n_stored,
                version,
                self.map.n_states,
            )
        elif initial_map is not None:
            self.builder.warm_start(initial_map, memory=self.config.buffer_size // 2)
            self._publish_map(initial_map.copy(), time=0.0)
            self._new_since_map = self._n_stored
        else:
            self._new_since_map = self._n_stored
        if self._n_stored and latest is None:
            log.info("server: resumed from %s: %d observations, no map yet", self.store.path, self._n_stored)

    # ---- message handling --------------------------------------------------------------------------

    def handle(self, data: bytes, sender: str | None = None) -> list[bytes]:
        """Handle one message from ``sender`` (the transport's address of the robot, or None when the
        transport does not know it); return the encoded replies to that sender. Never raises."""
        try:
            msg = M.decode(data)
        except M.MessageError as exc:
            return [self._error(exc, sender)]
        try:
            if isinstance(msg, M.TO_SERVER):
                if sender is not None and msg.robot_id != sender:
                    raise M.MessageError(
                        "robot_mismatch", f"message from {sender!r} claims to be robot {msg.robot_id!r}"
                    )
                if isinstance(msg, M.Hello):
                    return self._hello(msg)
                if isinstance(msg, M.ObservationBatch):
                    return self._observations(msg)
                return self._map_request(msg)
            raise M.MessageError("unexpected", f"robots do not send {msg.TYPE!r} messages to the server")
        except M.MessageError as exc:
            return [self._error(exc, sender or getattr(msg, "robot_id", None))]
        except Exception as exc:  # noqa: BLE001 - the server keeps serving whatever happens
            log.exception("server: internal error on %s from %s", type(msg).__name__, sender)
            return [self._error(M.MessageError("internal", f"{type(exc).__name__}: {exc}"), sender)]

    def _error(self, exc: M.MessageError, robot_id: str | None) -> bytes:
        self.stats.errors[exc.code] += 1
        log.warning("server: refused message from %s: %s", robot_id or "?", exc)
        rid = robot_id if robot_id is not None and M.NAME_RE.match(robot_id) else None
        return M.encode(M.error_for(exc, rid))

    def _hello(self, msg: M.Hello) -> list[bytes]:
        unknown = [n for n in msg.feature_names if n not in self._index]
        if unknown:
            raise M.MessageError(
                "unknown_feature", f"feature dims not in the server's feature space: {unknown[:5]}"
            )
        rec = RobotRecord(msg.robot_id, msg.kind, tuple(msg.feature_names), M.schema_id(msg.feature_names))
        if self.robots.get(msg.robot_id) != rec:
            self.store.put_robot(rec)
            if msg.robot_id in self.robots:
                log.info(
                    "server: robot %s re-registered (kind %s, %d dims)",
                    msg.robot_id,
                    msg.kind,
                    len(msg.feature_names),
                )
            else:
                log.info(
                    "server: robot %s joined (kind %s, %d dims)",
                    msg.robot_id,
                    msg.kind,
                    len(msg.feature_names),
                )
            self.robots[msg.robot_id] = rec
            self._cols[msg.robot_id] = self._columns(rec.feature_names)
        last = self._last.get(msg.robot_id, (-1, 0.0))[0]
        out = [M.encode(M.Welcome(msg.robot_id, rec.schema_id, self.map_version, last))]
        if self._map_bytes is not None:
            out.append(self._map_bytes)
        return out

    def _observations(self, msg: M.ObservationBatch) -> list[bytes]:
        rid = msg.robot_id
        rec = self.robots.get(rid)
        if rec is None:
            raise M.MessageError("unknown_robot", f"robot {rid!r} sent observations before hello")
        if msg.kind != rec.kind:
            raise M.MessageError("schema", f"batch kind {msg.kind!r} != {rec.kind!r} given at hello")
        if msg.schema_id != rec.schema_id:
            raise M.MessageError("schema", f"batch schema {msg.schema_id} != {rec.schema_id} agreed at hello")
        D = len(rec.feature_names)
        if msg.features.shape[1] != D:
            raise M.MessageError("shape", f"batch has {msg.features.shape[1]} feature dims, hello had {D}")
        self.stats.batches += 1
        seqs = msg.seqs
        known = self.store.known_seqs(rid, seqs.tolist())
        new = np.array([s not in known for s in seqs.tolist()], dtype=bool)
        rejected: list[int] = []
        last_seq, last_time = self._last.get(rid, (-1, -np.inf))
        if new.any():
            first = int(np.flatnonzero(new)[0])
            if not (seqs[first] > last_seq and msg.times[first] >= last_time):
                for k in np.flatnonzero(new):
                    before, after = self.store.neighbour_times(rid, int(seqs[k]))
                    t = msg.times[k]
                    if (before is not None and t < before) or (after is not None and t > after):
                        new[k] = False
                        rejected.append(int(seqs[k]))
        out: list[bytes] = []
        if new.any():
            idx = np.flatnonzero(new)
            X = np.full((idx.size, len(self.feature_names)), np.nan)
            X[:, self._cols[rid]] = np.where(msg.present[idx], msg.features[idx], np.nan)
            sightings = [(s.time, s.position[0], s.position[1], s.confidence) for s in msg.victim_sightings]
            self.store.add_observations(rid, seqs[idx], msg.times[idx], msg.headings[idx], X, sightings)
            # committed: now it is safe to ack and to use them
            for j, k in enumerate(idx):
                self._recent.append(
                    _Recent(rid, rec.kind, int(seqs[k]), float(msg.times[k]), float(msg.headings[k]), X[j])
                )
            self._new_rows.append(X)
            if len(self._new_rows) > 4 * self.config.buffer_size:
                self._new_rows = [np.concatenate(self._new_rows)[-self.config.buffer_size :]]
            top = int(seqs[idx[-1]])
            if top > last_seq:
                self._last[rid] = (top, float(msg.times[idx[-1]]))
            self._latest_time = max(self._latest_time, float(msg.times[idx].max()))
            self._n_stored += idx.size
            self._new_since_map += idx.size
            self.stats.observations_new += idx.size
        elif msg.victim_sightings:
            # duplicates only, but the sightings may be new: store them (dedup by the store)
            sightings = [(s.time, s.position[0], s.position[1], s.confidence) for s in msg.victim_sightings]
            self.store.add_observations(
                rid,
                seqs[:0],
                msg.times[:0],
                msg.headings[:0],
                np.zeros((0, len(self.feature_names))),
                sightings,
            )
        dup = [int(s) for s in seqs.tolist() if s in known]
        self.stats.observations_duplicate += len(dup)
        acked = sorted(dup + [int(s) for s in seqs[new].tolist()])
        if acked:
            out.append(M.encode(M.Ack(rid, tuple(acked))))
            self.stats.acks += 1
        if rejected:
            out.append(
                self._error(
                    M.MessageError(
                        "out_of_order",
                        f"seqs {rejected[:5]} have times inconsistent with the stored stream of {rid}",
                        seqs=rejected,
                    ),
                    rid,
                )
            )
        return out

    def _map_request(self, msg: M.MapRequest) -> list[bytes]:
        return [self.map_query_bytes(msg.known_version)]

    def map_query_bytes(self, known_version: int = -1) -> bytes:
        """The answer to a map query (thread-safe: reads one immutable reference)."""
        data, version = self._map_bytes, self.map_version
        if data is not None and version > known_version:
            return data
        return M.encode(M.MapUpdate(version, 0.0, None, {}, 0))

    def answer_query(self, payload: bytes) -> bytes:
        """Queryable handler for transports: payload is an encoded MapRequest (or empty)."""
        known = -1
        if payload:
            try:
                req = M.decode(payload)
                if isinstance(req, M.MapRequest):
                    known = req.known_version
            except M.MessageError as exc:
                return M.encode(M.error_for(exc))
        return self.map_query_bytes(known)

    # ---- mapping -----------------------------------------------------------------------------------

    def map_due(self) -> bool:
        """Is a map update due (enough new observations or sim time since the last one)?"""
        if self._new_since_map == 0 or self._n_stored < self.config.min_observations:
            return False
        if self.map is None:
            return True
        return (
            self._new_since_map >= self.config.map_every
            or self._latest_time - self._last_map_time >= self.config.map_period_s
        )

    def maybe_update_map(self) -> bytes | None:
        """Run a map update if due; return the encoded MapUpdate to broadcast (or None).

        With ``config.background_mapping`` the fit runs in a worker thread: this call starts it when
        due and, on a later call once it has finished, learns the links and publishes its map (so
        ingest and acks go on while the EM runs)."""
        if self._job is not None:
            if not self._job[0].done():
                return None
            return self._finish_map_job()
        if not self.map_due():
            return None
        if self.config.background_mapping:
            self._start_map_job()
            return None
        return self.update_map()

    def update_map(self) -> bytes | None:
        """Refit the map now from the new observations and the bounded buffer; None if no map yet."""
        if self._job is not None:  # a background fit is running: wait for it and publish its map
            self._job[0].result()
            return self._finish_map_job()
        self._start_map_job(background=False)
        return self._finish_map_job()

    def _start_map_job(self, background: bool = True) -> None:
        recent = list(self._recent)
        if not recent:
            return
        X_recent = np.stack([r.row for r in recent])
        X_new = np.concatenate(self._new_rows) if self._new_rows else X_recent[:0]
        self._new_rows = []
        t0 = _time.perf_counter()
        if background:
            if self._executor is None:
                self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="coopsim-mapping")
            fut = self._executor.submit(self.builder.update, X_new, X_recent)
        else:
            fut = Future()
            try:
                fut.set_result(self.builder.update(X_new, X_recent))
            except Exception as exc:  # noqa: BLE001 - re-raised by _finish_map_job
                fut.set_exception(exc)
        self._job = (fut, recent, X_new, self._new_since_map, t0)

    def _finish_map_job(self) -> bytes | None:
        if self._job is None:
            return None
        fut, recent, X_new, consumed, t0 = self._job
        self._job = None
        try:
            m = fut.result()
        except Exception as exc:  # noqa: BLE001 - a failed fit must not stop the server
            if isinstance(exc, CoopsimError):
                log.warning("server: map update skipped: %s", exc)
            else:
                log.error("server: map update failed", exc_info=exc)
            self._new_rows.insert(0, X_new)  # not learnt yet: offer them to the next fit
            return None
        if m is None:
            return None
        m = m.copy()
        annotations = self._links_and_annotations(m, recent)
        data = self._publish_map(m, time=float(self._latest_time), annotations=annotations, consumed=consumed)
        self.stats.last_map_seconds = _time.perf_counter() - t0
        log.info(
            "server: map v%d: %d states over %d dims from %d observations (%.3f s)",
            self.map_version,
            m.n_states,
            m.n_features,
            self._n_stored,
            self.stats.last_map_seconds,
        )
        return data

    def _publish_map(
        self, m: TopologicalMap, time: float, annotations: dict | None = None, consumed: int | None = None
    ) -> bytes:
        """Store and install a new map version; ``consumed`` new observations are now in it (all if
        None; observations that arrived during a background fit still count towards the next)."""
        self.map_version += 1
        upd = M.MapUpdate(
            map_version=self.map_version,
            time=time if np.isfinite(time) else 0.0,
            map=m.to_dict(),
            annotations=annotations or {},
            n_observations=self._n_stored,
        )
        data = M.encode(upd)
        self.store.add_map(self.map_version, upd.time, data)
        if self.config.keep_maps:
            self.store.prune_maps(self.config.keep_maps)
        self.map, self.map_update, self._map_bytes = m, upd, data
        self._new_since_map = 0 if consumed is None else max(0, self._new_since_map - consumed)
        self._last_map_time = upd.time
        self.stats.map_updates += 1
        return data

    def _links_and_annotations(self, m: TopologicalMap, recent: list[_Recent]) -> dict:
        cols = self._columns(m.feature_names)
        ids = m.state_ids
        if m.n_states == 0:
            return {}
        by_robot: dict[str, list[_Recent]] = {}
        for r in recent:
            by_robot.setdefault(r.robot_id, []).append(r)
        pooled: dict[str, list[np.ndarray]] = {}
        visits: dict[int, Counter] = {sid: Counter() for sid in ids}
        for rid in sorted(by_robot):
            rows = sorted(by_robot[rid], key=lambda r: r.seq)
            X = np.stack([r.row[cols] for r in rows])
            seen = ~np.isnan(X).all(axis=1)
            post = np.zeros((len(rows), m.n_states))
            if seen.any():
                post[seen] = assign_states(m, X[seen])[0]
            post[~seen] = 1.0 / m.n_states
            kind = rows[0].kind
            for k in np.argmax(post[seen], axis=1) if seen.any() else []:
                visits[ids[int(k)]][kind] += 1
            seqs = np.array([r.seq for r in rows])
            heads = np.array([r.heading for r in rows])
            cuts = np.flatnonzero(np.diff(seqs) != 1) + 1
            segs = np.split(np.arange(len(rows)), cuts)
            links, counts, s_sin, s_cos = learn_links(
                m, [post[s] for s in segs], [heads[s] for s in segs], self.config.link_prior_weight
            )
            m.set_links(rid, links)
            acc = pooled.setdefault(
                kind, [np.zeros_like(counts), np.zeros_like(counts), np.zeros_like(counts)]
            )
            acc[0] += counts
            acc[1] += s_sin
            acc[2] += s_cos
        for kind in sorted(pooled):
            c, s, co = pooled[kind]
            m.set_links(f"kind:{kind}", links_from_counts(m, c, s, co, self.config.link_prior_weight))
        # victims: the state of the robot's observation nearest in time to the sighting
        victims_by_state: dict[int, list[dict]] = {sid: [] for sid in ids}
        victims: list[dict] = []
        for robot_id, t, x, y, conf in self.store.sightings():
            sid = None
            near = self.store.nearest_observation(robot_id, t)
            if near is not None:
                row = self.store.observations_by_ids([near[0]]).X[0][cols]
                if not np.isnan(row).all():
                    sid = ids[int(assign_states(m, row[None])[1][0])]
            v = {"time": t, "x": x, "y": y, "robot_id": robot_id, "confidence": conf}
            victims.append({**v, "state_id": sid})
            if sid is not None:
                victims_by_state[sid].append(v)
        for sid in ids:
            kinds = dict(sorted(visits[sid].items()))
            ann = {k: v for k, v in m.state(sid).annotations.items() if k not in ("victims", "visits")}
            m.update_state(sid, annotations={**ann, "victims": victims_by_state[sid], "visits": kinds})
        return {
            "victims": victims,
            "visits": {str(sid): dict(sorted(visits[sid].items())) for sid in ids},
        }

    # ---- transports --------------------------------------------------------------------------------

    def pump(self, endpoint: ServerEndpoint, timeout: float = 0.0, max_messages: int | None = None) -> int:
        """Handle every message waiting on ``endpoint`` (waiting up to ``timeout`` s for the first), send
        the replies, then run a map update if due and publish it. Returns the number of messages."""
        envs = endpoint.receive(timeout=timeout, max_messages=max_messages)
        for env in envs:
            for reply in self.handle(env.data, env.sender):
                endpoint.send(env.sender, reply)
        upd = self.maybe_update_map()
        if upd is not None:
            endpoint.publish(upd)
        return len(envs)

    def serve(
        self,
        endpoint: ServerEndpoint,
        should_stop: Callable[[], bool],
        poll_s: float = 0.05,
        report_every_s: float = 0.0,
    ) -> None:
        """Serve until ``should_stop()`` is true (checked at least every ``poll_s`` seconds); log the
        ingest statistics every ``report_every_s`` wall seconds (0 = never)."""
        endpoint.set_query_handler(self.answer_query)
        t_last, n_last, b_last = _time.monotonic(), self.stats.observations_new, self.stats.batches
        while not should_stop():
            self.pump(endpoint, timeout=poll_s)
            now = _time.monotonic()
            if report_every_s > 0 and now - t_last >= report_every_s and self.stats.batches != b_last:
                st = self.stats
                log.info(
                    "server: ingest %.0f obs/s; %d stored, %d new, %d duplicates, %d batches, "
                    "%d robots, map v%d, errors %s",
                    (st.observations_new - n_last) / (now - t_last),
                    self._n_stored,
                    st.observations_new,
                    st.observations_duplicate,
                    st.batches,
                    len(self.robots),
                    self.map_version,
                    dict(st.errors) or "none",
                )
                t_last, n_last, b_last = now, st.observations_new, st.batches

    def close(self) -> None:
        """Wait for a running background fit (its map is not published), then close the store."""
        if self._executor is not None:
            self._executor.shutdown(wait=True)
            self._executor = None
        self._job = None
        self.store.close()
