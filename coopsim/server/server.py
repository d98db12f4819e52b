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

Mapping runs at a low rate (figure 2.3): when ``map_every`` new observations arrived or ``map_period_s``
of sim time passed since the last map (and at least ``min_observations`` exist). It builds the rows the
EM fits from the bounded buffer -- a blimp's observation and the ground robot's of one place (their own
position estimates, metadata only, within ``coobs_radius_m``; taken at most ``coobs_dt_s`` apart, any
time by default) are joined into one **co-observation row** with both kinds' feature blocks, replacing
the two single rows -- and feeds the new ones to the map builder (dynamic EM on a bounded buffer with
sufficient statistics of the rows that left it). Then it learns each robot's links A, theta with the
temporal model (:func:`coopsim.topo.links.learn_stream_links`: Baum-Welch expected transition counts of
a forward-backward over the robot's own seq-ordered stream, marginal over its own dims, with the (3.4)
prior of weight ``link_prior_weight``), counting only the transitions not counted before and adding them
to the robot's counts carried over from the previous map (by state id), so the counts cover the robot's
whole history; pools them per kind (``"kind:<kind>"``); annotates states with victim sightings (the
state of the robot's observation nearest in time to the sighting) and with visits per robot kind (a
co-observation row counts for both kinds); stores the new map version and returns it for broadcast. See
``docs/mapping.md``.

Everything is deterministic given the sequence of messages (no wall clock, seeded builder), so the
in-process transport gives reproducible runs. ``coopsim serve`` sets ``background_mapping``: the fit
runs in a worker thread while the server keeps ingesting and acking, and its map is published by the
first ``pump`` after it finishes.
"""

from __future__ import annotations

import contextlib
import logging
import math
import time as _time
from collections import Counter, deque
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from coopsim.errors import CoopsimError
from coopsim.server import messages as M
from coopsim.server.allocation import AllocationConfig, VictimAllocator
from coopsim.server.builder import DynamicEMBuilder, MapBuilder, assign_states
from coopsim.server.coobs import coobs_partners
from coopsim.server.fairness import PeerQueue
from coopsim.server.store import RobotRecord, Store, StoreFault
from coopsim.server.transport import ServerEndpoint
from coopsim.topo.links import (
    LinkLearnerConfig,
    LinkSegment,
    aggregate_links,
    learn_stream_links,
    remap_links,
)
from coopsim.topo.map import TopologicalMap

log = logging.getLogger(__name__)

#: with a wall-clock budget, one pump handles messages for at most this long (then map and stats run)
PUMP_SECONDS = 0.25
#: one store transaction (group commit) takes at most this many messages, and with a wall clock at
#: most about this long of handling: a message's ack waits for the rest of its group and one commit
GROUP_MESSAGES = 64
GROUP_SECONDS = 0.003
#: with a wall clock, Error replies to one sender at most this many per second (burst
#: ERROR_REPLIES_BURST): a flood of refused messages is counted in full but not answered in full
ERROR_REPLIES_PER_S = 50.0
ERROR_REPLIES_BURST = 200.0
#: senders whose queue-wait statistics are kept at most
MAX_WAIT_SENDERS = 64


@dataclass
class ServerConfig:
    """Mapping-server settings.

    map_period_s: sim seconds between map updates (figure 2.3: mapping is the slowest loop).
    map_every: or after this many new observations, whichever comes first.
    min_observations: no map before this many observations are stored.
    buffer_size: bounded buffer of recent observations (the EM's rows, links, visits).
    em_max_work: at most this many row x state Gaussian evaluations in one map update's EM
        (``DynamicEM.partial_max_work``: EM iterations <= em_max_work / (buffer rows x states)), so the
        cost per update does not grow with the map (docs/mapping.md "Streams"); 0 = no bound.
    blas_threads: BLAS threads of a map update (threadpoolctl), 0 = the library's default. The EM's
        products are small (buffer rows x states x d(d+1)/2); OpenBLAS's 2 threads on a busy 2-core
        machine made one 2000 x 15 x 171 product 25 ms of CPU instead of 1.1
        (benchmarks/bench_blas_threads.py); the cost per update then grew with the map faster than its
        size, as larger products cross OpenBLAS's threading threshold.
    link_prior_weight: strength kappa of the (3.4) initial model, a Dirichlet prior of that many
        pseudo-transitions per row added to the expected transition counts.
    link_iterations: Baum-Welch iterations per map update at most (E-step with the current A, A
        update); fewer once no a_ij moves by more than ``link_tol``. From the (3.4) start (a_ii = c =
        0.5) one iteration is little better than products of posteriors; ~10 converge.
    link_overlap: already-counted observations before the first new one that the forward-backward
        runs over (context for alpha; their transitions are not counted again).
    coobs_radius_m: join a blimp's observation and another kind's (the ATRV-Jr's) of the same instant
        into one row when their own position estimates are at most this far apart horizontally;
        default 8 m, the half-width of the blimp's down-camera footprint at the formation altitude
        (15 m above the ATRV-Jr with a 60 deg camera: 15 tan 30 deg = 8.7 m, so the ATRV-Jr is in the
        image). 0 disables co-observation rows.
    coobs_dt_s: at most this many seconds apart. Default ``inf``: the two views of **one place**
        join whenever they were taken, the blimp's down camera having seen the ground the ATRV-Jr
        stands on (the site is static; among the partners in range the one nearest in time is taken,
        each observation in one row at most); 0.3 s is "the same instant" only (in-process runs tick
        in lock-step; 0.3 s allows one 8 Hz tick of skew), the rule before docs/evaluation.md "v5".
    synchronous: SQLite synchronous mode, FULL (default) or NORMAL (WAL: still safe against a crash
        of the server process, not against power loss).
    random_state: seed of the map builder.
    em_missing_aware: the dynamic EM's structure search prices a new state by the parameters its
        rows inform and seeds its covariance with missing dims counted as distance 1
        (``DynamicEM.missing_aware``). Off by default: its maps keep more states, and in a 2-hour
        mission the server's cost per update grew 3x (docs/mapping.md "The BIC price with missing
        data").
    em_view_search: the dynamic EM's per-view structure search (``DynamicEM.view_search``): new states
        are seeded on one robot kind's rows (views, found from the missingness patterns) in turn and
        judged by the gain on that view's rows against that view's BIC price (docs/mapping.md
        "Per-view structure search"). Off by default.
    em_view_weights: per-view state probabilities c_j^(v) in the EM (``DynamicEM.view_weights``),
        so that the shared c_j does not reward pairing one kind's place with another kind's in a
        state (docs/mapping.md "Per-view structure search"). Off by default.
    em_per_view: one dynamic EM per robot kind's view (its own dims only), the views' states joined
        into one node of the map where the co-observation rows tie them
        (:class:`~coopsim.topo.view_map.ViewMapEM`, docs/mapping.md "One EM per view"); in place of
        one EM over all dims. Not with ``em_view_search`` / ``em_view_weights`` (they are ways of
        running the one EM over all dims).
    em_per_view_members: with ``em_per_view``, how many states of one view a node may hold (a node
        is then a sum of Gaussians (3.6), one component per choice of a member state in each view);
        1: one state per view.
    keep_maps: how many map versions the store keeps (0 = all).
    background_mapping: run the map update (EM fit, links, annotations) in a worker thread so ingest
        and acks continue meanwhile (``coopsim serve``); off by default, because then runs depend on
        thread timing.
    seq_window: a new seq may exceed the robot's highest stored seq by at most this much (a seq far
        ahead is refused ``bad_value``: it would make the robot's real seqs look old).
    max_robots: robots registered at most; a hello from one more is refused ``limit``.
    max_sightings: victim sightings kept at most (one per ``sighting_cell_m`` cell); more are
        dropped and counted (``ServerStats.sightings_dropped``).
    sighting_cell_m: sightings in one cell of this size (m) are one place: the first is kept.
    peer_rate, peer_burst, peer_queue: per-sender token bucket (tokens/s, a token per started 4 KiB;
        0 = no limit; burst) and queue length of the fair queue :meth:`MappingServer.pump` drains
        round-robin; what is over them is dropped before decoding and counted (``ServerStats.dropped``).
    peer_time_share: share of the server's handling time (wall clock) a sender may use, 0 = no
        budget (deterministic in-process runs); a sender in debt has its messages dropped.
    """

    map_period_s: float = 5.0
    map_every: int = 400
    min_observations: int = 30
    buffer_size: int = 2000
    em_max_work: int = 400_000
    blas_threads: int = 1
    link_prior_weight: float = 1.0
    link_iterations: int = 20
    link_tol: float = 1e-3
    link_overlap: int = 20
    coobs_radius_m: float = 8.0
    coobs_dt_s: float = math.inf
    synchronous: str = "FULL"
    random_state: int = 0
    em_missing_aware: bool = False
    em_view_search: bool = False
    em_view_weights: bool = False
    em_per_view: bool = False
    em_per_view_members: int = 1
    keep_maps: int = 20
    background_mapping: bool = False
    seq_window: int = 1_000_000
    max_robots: int = 256
    max_sightings: int = 1000
    sighting_cell_m: float = 1.0
    peer_rate: float = 0.0
    peer_burst: int = 200
    peer_queue: int = 256
    peer_time_share: float = 0.0
    allocation: AllocationConfig | None = None
    """victim allocation among the ground robots, published with every map update
    (:mod:`coopsim.server.allocation`); None = none (each ground robot picks its own goal)"""

    def __post_init__(self) -> None:
        bad = [
            f"{name} = {value!r} (expected {rule})"
            for name, value, ok, rule in (
                ("map_period_s", self.map_period_s, self.map_period_s > 0, "> 0"),
                ("map_every", self.map_every, self.map_every >= 1, ">= 1"),
                ("buffer_size", self.buffer_size, self.buffer_size >= 2, ">= 2"),
                ("em_max_work", self.em_max_work, self.em_max_work >= 0, ">= 0"),
                ("blas_threads", self.blas_threads, self.blas_threads >= 0, ">= 0"),
                ("min_observations", self.min_observations, self.min_observations >= 1, ">= 1"),
                ("link_prior_weight", self.link_prior_weight, self.link_prior_weight >= 0, ">= 0"),
                ("link_iterations", self.link_iterations, self.link_iterations >= 1, ">= 1"),
                ("link_overlap", self.link_overlap, self.link_overlap >= 0, ">= 0"),
                ("link_tol", self.link_tol, self.link_tol >= 0, ">= 0"),
                ("coobs_radius_m", self.coobs_radius_m, self.coobs_radius_m >= 0, ">= 0"),
                ("coobs_dt_s", self.coobs_dt_s, self.coobs_dt_s >= 0, ">= 0"),
                ("seq_window", self.seq_window, self.seq_window >= 1, ">= 1"),
                ("max_robots", self.max_robots, self.max_robots >= 1, ">= 1"),
                ("max_sightings", self.max_sightings, self.max_sightings >= 0, ">= 0"),
                ("sighting_cell_m", self.sighting_cell_m, self.sighting_cell_m > 0, "> 0"),
                ("peer_rate", self.peer_rate, self.peer_rate >= 0, ">= 0"),
                ("peer_burst", self.peer_burst, self.peer_burst >= 1, ">= 1"),
                ("peer_queue", self.peer_queue, self.peer_queue >= 1, ">= 1"),
                ("peer_time_share", self.peer_time_share, 0 <= self.peer_time_share <= 1, "in [0, 1]"),
                ("em_missing_aware", self.em_missing_aware, type(self.em_missing_aware) is bool, "a bool"),
                ("em_view_search", self.em_view_search, type(self.em_view_search) is bool, "a bool"),
                ("em_view_weights", self.em_view_weights, type(self.em_view_weights) is bool, "a bool"),
                ("em_per_view", self.em_per_view, type(self.em_per_view) is bool, "a bool"),
                (
                    "em_per_view_members",
                    self.em_per_view_members,
                    type(self.em_per_view_members) is int and self.em_per_view_members >= 1,
                    "an int >= 1",
                ),
                (
                    "em_per_view",
                    self.em_per_view,
                    not (self.em_per_view is True and (self.em_view_search or self.em_view_weights)),
                    "not with em_view_search or em_view_weights",
                ),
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
    map_failures: int = 0
    last_map_seconds: float = 0.0
    sightings_merged: int = 0  # a sighting in a cell that already has one
    sightings_dropped: int = 0  # over max_sightings
    dropped: Counter = field(default_factory=Counter)  # per sender: over its rate or queue limit
    #: refused by the transport before decoding, by code (also in ``errors``): ``forbidden`` (a put
    #: under a robot's key without that robot's credential), ``too_large``; never replied to
    refused: Counter = field(default_factory=Counter)
    #: Error replies not sent (over ``ERROR_REPLIES_PER_S`` for their sender; counted in ``errors``)
    errors_unreplied: int = 0
    #: per sender (at most MAX_WAIT_SENDERS): time from arrival to handling and handling time (wall)
    waits: dict = field(default_factory=dict)


@dataclass
class WaitStats:
    """Queue wait (arrival on the transport's thread -> start of handling) and handling time of one
    sender's messages, in seconds (``coopsim serve`` logs them with the ingest statistics)."""

    n: int = 0
    wait_sum: float = 0.0
    wait_max: float = 0.0
    busy_sum: float = 0.0

    def add(self, wait: float, busy: float) -> None:
        self.n += 1
        self.wait_sum += wait
        self.wait_max = max(self.wait_max, wait)
        self.busy_sum += busy

    def summary(self) -> str:
        if not self.n:
            return "-"
        return (
            f"{self.n} msgs, wait mean {1000 * self.wait_sum / self.n:.1f} ms max "
            f"{1000 * self.wait_max:.0f} ms, handling {1000 * self.busy_sum / self.n:.2f} ms/msg"
        )


@dataclass(eq=False)
class _Recent:
    """One stored observation in the server's buffer (row in the global feature space)."""

    robot_id: str
    kind: str
    seq: int
    time: float
    heading: float
    row: np.ndarray
    position: tuple[float, float] | None = None
    fed: bool = False  # already given to the map builder (alone or in a co-observation row)


@dataclass(eq=False)
class _EMRow:
    """A row the EM fits: one observation, or a co-observation (two robots of different kinds at the
    same instant and place, both feature blocks present)."""

    row: np.ndarray
    members: tuple[_Recent, ...]

    @property
    def new(self) -> bool:
        return any(not r.fed for r in self.members)


def _blas_limit(threads: int) -> Any:
    """A context limiting the BLAS libraries to ``threads`` threads (0: no limit)."""
    if threads <= 0:
        return contextlib.nullcontext()
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=threads, user_api="blas")


def _position(p: np.ndarray) -> tuple[float, float] | None:
    return None if np.isnan(p).any() else (float(p[0]), float(p[1]))


@dataclass(frozen=True)
class _Sighting:
    """A stored victim sighting and the global-space row of the robot's observation nearest to it in
    time (the state it is annotated to is that row's state)."""

    robot_id: str
    time: float
    x: float
    y: float
    confidence: float
    row: np.ndarray | None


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
            partial_max_work=self.config.em_max_work or None,
            missing_aware=self.config.em_missing_aware,
            per_view=self.config.em_per_view,
            **(
                {"max_per_view": self.config.em_per_view_members}
                if self.config.em_per_view
                else {"view_search": self.config.em_view_search, "view_weights": self.config.em_view_weights}
            ),
        )
        self.stats = ServerStats()
        self.robots: dict[str, RobotRecord] = self.store.robots()
        self._cols: dict[str, np.ndarray] = {
            r: self._columns(rec.feature_names) for r, rec in self.robots.items()
        }
        self._last: dict[str, tuple[int, float]] = {}
        self._recent: deque[_Recent] = deque(maxlen=self.config.buffer_size)
        self._counted: dict[str, set[int]] = {}  # seqs s whose transition s-1 -> s is in the counts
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
        self._sightings: dict[tuple[int, int], _Sighting] = {}
        #: victim allocation (config.allocation), fed with the robots' positions as they arrive
        self.allocator = VictimAllocator(self.config.allocation) if self.config.allocation else None
        self._alloc_seen: dict[str, int] = {}
        c = self.config
        self._queue = PeerQueue(c.peer_rate, c.peer_burst, c.peer_queue, time_share=c.peer_time_share)
        self._error_replies: dict[str, list[float]] = {}
        #: set when the store failed (disk full, db vanished/replaced/read-only): ``serve`` stops
        self.fault: str | None = None
        self._restore(initial_map)

    # ---- start-up ----------------------------------------------------------------------------------

    def _columns(self, names: Sequence[str]) -> np.ndarray:
        return np.array([self._index[n] for n in names], dtype=np.int64)

    def _restore(self, initial_map: TopologicalMap | None) -> None:
        for rid in self.robots:
            last = self.store.last_seq(rid)
            if last >= 0:
                t = self.store.last_time(rid)
                self._last[rid] = (last, float(t if t is not None else -np.inf))
        for robot_id, t, x, y, conf in self.store.sightings(limit=self.config.max_sightings):
            near = self.store.nearest_observation(robot_id, t)
            row = None if near is None else self.store.observations_by_ids([near[0]]).X[0]
            self._sightings.setdefault(self._cell(x, y), _Sighting(robot_id, t, x, y, conf, row))
        rows = self.store.recent_observations(self.config.buffer_size)
        for k in range(len(rows)):
            rid = rows.robot_ids[k]
            kind = self.robots[rid].kind if rid in self.robots else "unknown"
            self._recent.append(
                _Recent(
                    rid,
                    kind,
                    int(rows.seqs[k]),
                    float(rows.times[k]),
                    float(rows.headings[k]),
                    rows.X[k],
                    _position(rows.positions[k]),
                    fed=True,  # the builder refills from the whole buffer after a restart
                )
            )
        if len(rows):
            self._latest_time = float(rows.times.max())
        self.map_version = self.store.map_version_mark()  # versions never go back on this db
        latest = self.store.latest_map()
        if latest is not None:
            version, payload = latest
            upd = M.decode(payload)
            if not isinstance(upd, M.MapUpdate) or upd.map is None:
                raise CoopsimError(f"database {self.store.path}: map version {version} is not a map")
            self.map = TopologicalMap.from_dict(upd.map, source=f"{self.store.path} map v{version}")
            # the map stands for every observation it was built from; the buffer refills the recent ones
            self.builder.warm_start(self.map, memory=max(0, upd.n_observations - len(rows)))
            marks = upd.annotations.get("link_seqs", {}) if isinstance(upd.annotations, dict) else {}
            for r in self._recent:
                mark = marks.get(r.robot_id)
                if isinstance(mark, int) and r.seq <= mark:
                    self._counted.setdefault(r.robot_id, set()).add(r.seq)
            self.map_version, self.map_update, self._map_bytes = version, upd, payload
            self.map_version = max(version, self.store.map_version_mark())
            alloc = upd.annotations.get("allocation") if isinstance(upd.annotations, dict) else None
            if self.allocator is not None and isinstance(alloc, dict):
                try:
                    self.allocator.restore(alloc)
                except (KeyError, TypeError, ValueError) as exc:
                    log.warning(
                        "server: allocation of map v%d not resumed (%s): starting afresh", version, exc
                    )
                    self.allocator = VictimAllocator(self.config.allocation)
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
            if self.fault is not None and not isinstance(msg, M.MapRequest):
                raise M.MessageError("unavailable", f"the server's store failed: {self.fault}")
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
        except StoreFault as exc:
            self._set_fault(str(exc))
            err = M.MessageError("unavailable", f"not stored (nothing acked): {exc}")
            return [self._error(err, sender or getattr(msg, "robot_id", None))]
        except Exception as exc:  # noqa: BLE001 - the server keeps serving whatever happens
            log.exception("server: internal error on %s from %s", type(msg).__name__, sender)
            return [self._error(M.MessageError("internal", f"{type(exc).__name__}: {exc}"), sender)]

    def _set_fault(self, what: str) -> None:
        if self.fault is None:
            log.error("server: %s; refusing observations (code unavailable) and stopping", what)
        self.fault = what

    def _cell(self, x: float, y: float) -> tuple[int, int]:
        c = self.config.sighting_cell_m
        return (int(np.floor(x / c)), int(np.floor(y / c)))

    def _error(self, exc: M.MessageError, robot_id: str | None) -> bytes:
        self.stats.errors[exc.code] += 1
        # a flood must not turn into a flood of log lines: the first few per code, then every 1000th
        n = self.stats.errors[exc.code]
        if n <= 20 or n % 1000 == 0:
            log.warning(
                "server: refused message from %s: %s (%d %s so far)", robot_id or "?", exc, n, exc.code
            )
        rid = robot_id if robot_id is not None and M.NAME_RE.match(robot_id) else None
        return M.encode(M.error_for(exc, rid))

    def _hello(self, msg: M.Hello) -> list[bytes]:
        unknown = [n for n in msg.feature_names if n not in self._index]
        if unknown:
            raise M.MessageError(
                "unknown_feature", f"feature dims not in the server's feature space: {unknown[:5]}"
            )
        rec = RobotRecord(msg.robot_id, msg.kind, tuple(msg.feature_names), M.schema_id(msg.feature_names))
        old = self.robots.get(msg.robot_id)
        if old is not None and old.kind != msg.kind:
            raise M.MessageError(
                "conflict", f"robot {msg.robot_id!r} is registered as a {old.kind}, not a {msg.kind}"
            )
        if old is None and len(self.robots) >= self.config.max_robots:
            raise M.MessageError("limit", f"the server accepts {self.config.max_robots} robots")
        if old != rec:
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
        last_seq, last_time = self._last.get(rid, (-1, -np.inf))
        known = self._known_seqs(rid, seqs, last_seq)
        new = np.array([s not in known for s in seqs.tolist()], dtype=bool)
        rejected: list[int] = []
        ahead = new & (seqs > max(last_seq, -1) + self.config.seq_window)
        far = [int(s) for s in seqs[ahead].tolist()]
        new &= ~ahead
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
        rows = np.full((len(seqs), len(self.feature_names)), np.nan)
        rows[:, self._cols[rid]] = np.where(msg.present, msg.features, np.nan)
        sightings = self._new_sightings(rid, msg, rows)
        if new.any():
            idx = np.flatnonzero(new)
            X = rows[idx]
            P = msg.xy[idx]
            self.store.add_observations(
                rid, seqs[idx], msg.times[idx], msg.headings[idx], X, [s[0] for s in sightings], P
            )
            self._keep_sightings(sightings)
            # committed: now it is safe to ack and to use them
            for j, k in enumerate(idx):
                self._recent.append(
                    _Recent(
                        rid,
                        rec.kind,
                        int(seqs[k]),
                        float(msg.times[k]),
                        float(msg.headings[k]),
                        X[j],
                        _position(P[j]),
                    )
                )
            top = int(seqs[idx[-1]])
            if top > last_seq:
                self._last[rid] = (top, float(msg.times[idx[-1]]))
            self._latest_time = max(self._latest_time, float(msg.times[idx].max()))
            self._n_stored += idx.size
            self._new_since_map += idx.size
            self.stats.observations_new += idx.size
        elif sightings:
            # duplicates only, but the sightings may be new: store them
            self.store.add_observations(
                rid,
                seqs[:0],
                msg.times[:0],
                msg.headings[:0],
                np.zeros((0, len(self.feature_names))),
                [s[0] for s in sightings],
            )
            self._keep_sightings(sightings)
        dup = [int(s) for s in seqs.tolist() if s in known]
        self.stats.observations_duplicate += len(dup)
        acked = sorted(dup + [int(s) for s in seqs[new].tolist()])
        if acked:
            out.append(M.encode(M.Ack(rid, tuple(acked))))
            self.stats.acks += 1
        if far:
            out.append(
                self._error(
                    M.MessageError(
                        "bad_value",
                        f"seqs {far[:5]} are more than seq_window = {self.config.seq_window} beyond "
                        f"the highest stored seq {last_seq} of {rid}",
                        seqs=far,
                    ),
                    rid,
                )
            )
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

    def _known_seqs(self, rid: str, seqs: np.ndarray, last_seq: int) -> set[int]:
        """Which of a batch's (strictly increasing) seqs are stored. Cheap for the common cases: none
        can be above the highest stored seq, and a run of consecutive seqs that is all stored is
        answered by one index range count (a resent or replayed 9000-row batch costs one query, not
        9000 lookups)."""
        if len(seqs) == 0 or int(seqs[0]) > last_seq:
            return set()
        lo, top = int(seqs[0]), min(int(seqs[-1]), last_seq)
        if int(seqs[-1]) - lo + 1 == len(seqs) and self.store.count_range(rid, lo, top) == top - lo + 1:
            return set(range(lo, top + 1))
        return self.store.known_seqs(rid, [s for s in seqs.tolist() if s <= last_seq])

    def _new_sightings(
        self, rid: str, msg: M.ObservationBatch, rows: np.ndarray
    ) -> list[tuple[tuple[float, float, float, float], tuple[int, int], _Sighting]]:
        """The batch's sightings in a cell without one yet, at most up to ``max_sightings`` (the others
        are counted, not stored), each with the batch row nearest to it in time."""
        out: list = []
        cells: set[tuple[int, int]] = set()
        for s in msg.victim_sightings:
            cell = self._cell(*s.position)
            if cell in self._sightings or cell in cells:
                self.stats.sightings_merged += 1
                continue
            if len(self._sightings) + len(out) >= self.config.max_sightings:
                self.stats.sightings_dropped += 1
                continue
            k = int(np.argmin(np.abs(msg.times - s.time)))
            rec = _Sighting(rid, s.time, s.position[0], s.position[1], s.confidence, rows[k].copy())
            out.append(((s.time, s.position[0], s.position[1], s.confidence), cell, rec))
            cells.add(cell)
        return out

    def _keep_sightings(self, sightings: list) -> None:
        for _, cell, rec in sightings:
            self._sightings[cell] = rec

    def _map_request(self, msg: M.MapRequest) -> list[bytes]:
        return [self.map_query_bytes(msg.known_version)]

    def map_query_bytes(self, known_version: int = -1) -> bytes:
        """The answer to a map query (thread-safe: reads one immutable reference)."""
        data, version = self._map_bytes, self.map_version
        if data is not None and version > known_version:
            return data
        return M.encode(M.MapUpdate(-1, 0.0, None, {}, 0))  # no map, or nothing newer (protocol.md)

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
            self._job[0].exception()
            return self._finish_map_job()
        self._start_map_job(background=False)
        return self._finish_map_job()

    def _start_map_job(self, background: bool = True) -> None:
        recent = list(self._recent)
        if not recent:
            return
        em_rows = self.em_rows(recent)
        X_recent = np.stack([e.row for e in em_rows])
        new = [e for e in em_rows if e.new]
        X_new = np.stack([e.row for e in new]) if new else X_recent[:0]
        fed = [r for e in new for r in e.members if not r.fed]
        t0 = _time.perf_counter()
        # everything the update reads, snapshotted: the worker never touches the store or live state
        args = (
            X_new,
            X_recent,
            recent,
            em_rows,
            self.map,
            {r: set(c) for r, c in self._counted.items()},
            dict(self.robots),
            list(self._sightings.values()),
        )
        if background:
            if self._executor is None:
                self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="coopsim-mapping")
            fut = self._executor.submit(self._map_work, *args)
        else:
            fut = Future()
            try:
                fut.set_result(self._map_work(*args))
            except Exception as exc:  # noqa: BLE001 - handled by _finish_map_job
                fut.set_exception(exc)
        self._job = (fut, em_rows, fed, self._new_since_map, t0)

    def _map_work(
        self,
        X_new: np.ndarray,
        X_recent: np.ndarray,
        recent: list[_Recent],
        em_rows: list[_EMRow],
        prev: TopologicalMap | None,
        counted: dict[str, set[int]],
        robots: dict[str, RobotRecord],
        sightings: list[_Sighting],
    ) -> tuple[TopologicalMap, dict, dict[str, set[int]]] | None:
        """One map update (EM fit, links, annotations) on snapshots: runs in the worker thread with
        ``background_mapping``, so acks never wait for it; with ``config.blas_threads`` BLAS threads."""
        with _blas_limit(self.config.blas_threads):
            m = self.builder.update(X_new, X_recent)
            if m is None:
                return None
            m = m.copy()
            annotations = self._links_and_annotations(m, recent, em_rows, prev, counted, robots, sightings)
        return m, annotations, counted

    def _finish_map_job(self) -> bytes | None:
        if self._job is None:
            return None
        fut, em_rows, fed, consumed, t0 = self._job
        self._job = None
        try:
            result = fut.result()
        except Exception as exc:  # noqa: BLE001 - a failed update must not stop the server
            self.stats.map_failures += 1
            if isinstance(exc, CoopsimError):
                log.warning("server: map update skipped: %s", exc)
            else:
                log.error("server: map update failed", exc_info=exc)
            return None  # the rows stay unfed: the next fit gets them
        for r in fed:
            r.fed = True
        if result is None:
            return None
        m, annotations, counted = result
        if self.allocator is not None:
            annotations = {**annotations, "allocation": self._allocate(annotations)}
        try:
            data = self._publish_map(
                m, time=float(self._latest_time), annotations=annotations, consumed=consumed
            )
        except StoreFault as exc:
            self._set_fault(str(exc))
            return None
        self._counted = counted
        self.stats.last_map_seconds = _time.perf_counter() - t0
        log.info(
            "server: map v%d: %d states over %d dims from %d observations, %d co-observation rows (%.3f s)",
            self.map_version,
            m.n_states,
            m.n_features,
            self._n_stored,
            sum(len(e.members) > 1 for e in em_rows),
            self.stats.last_map_seconds,
        )
        return data

    def _allocate(self, annotations: dict) -> dict:
        """The victim allocation of this map update (:mod:`coopsim.server.allocation`): the robots'
        positions received since the last one, the sightings as annotated, one Hungarian re-solve at
        the latest observation time."""
        assert self.allocator is not None
        rows = []
        for r in self._recent:
            if r.seq > self._alloc_seen.get(r.robot_id, -1):
                rows.append((r.robot_id, r.kind, r.time, r.position))
                self._alloc_seen[r.robot_id] = r.seq
        self.allocator.set_sightings(annotations.get("victims", []))
        self.allocator.add_positions(rows)
        t = float(self._latest_time) if np.isfinite(self._latest_time) else 0.0
        return self.allocator.update(t)

    # ---- co-observation rows -----------------------------------------------------------------------

    def em_rows(self, recent: Sequence[_Recent]) -> list[_EMRow]:
        """The rows the EM fits from buffer entries ``recent`` (arrival order).

        Co-observation rows (DESIGN.md 3, "Ground and air views of one place"): for every pair of robots
        of different kinds, each observation of the one is paired with the other's observation nearest
        in time, when they are at most ``coobs_dt_s`` apart and their own (x, y) estimates at most
        ``coobs_radius_m`` apart, each observation in one pair at most (greedy in time order, pairs of
        robots in id order). A pair becomes one row with both feature blocks (a dimension both observed:
        the mean of the two values) that replaces the two single rows, placed where the later of the
        two arrived. Observations without a position, or with no partner, stay single rows.
        """
        partner: dict[int, _Recent] = {}
        cfg = self.config
        if cfg.coobs_radius_m > 0:
            by_robot: dict[str, list[_Recent]] = {}
            for r in recent:
                if r.position is not None:
                    by_robot.setdefault(r.robot_id, []).append(r)
            rids = sorted(by_robot)
            r2 = cfg.coobs_radius_m**2
            for i, a in enumerate(rids):
                for b in rids[i + 1 :]:
                    if by_robot[a][0].kind == by_robot[b][0].kind:
                        continue
                    A = sorted((r for r in by_robot[a] if id(r) not in partner), key=lambda r: r.time)
                    B = sorted((r for r in by_robot[b] if id(r) not in partner), key=lambda r: r.time)
                    if not A or not B:
                        continue
                    ta = np.array([r.time for r in A])
                    xa = np.array([r.position for r in A], dtype=float)
                    tb = np.array([r.time for r in B])
                    xb = np.array([r.position for r in B], dtype=float)
                    for i, k in enumerate(coobs_partners(ta, xa, tb, xb, cfg.coobs_dt_s, r2)):
                        if k >= 0:
                            partner[id(A[i])], partner[id(B[k])] = B[k], A[i]
        out: list[_EMRow] = []
        done: set[int] = set()
        for r in recent:
            p = partner.get(id(r))
            if p is None:
                out.append(_EMRow(r.row, (r,)))
            elif id(p) in done:
                a, b = r.row, p.row
                both = ~np.isnan(a) & ~np.isnan(b)
                row = np.where(np.isnan(a), b, a)
                row[both] = 0.5 * (a[both] + b[both])
                out.append(_EMRow(row, (p, r)))
            else:
                done.add(id(r))
        return out

    # ---- links and annotations ---------------------------------------------------------------------

    def _link_config(self) -> LinkLearnerConfig:
        c = self.config
        return LinkLearnerConfig(kappa=c.link_prior_weight, n_iter=c.link_iterations, tol=c.link_tol)

    def _learn_links(
        self,
        m: TopologicalMap,
        recent: list[_Recent],
        prev: TopologicalMap | None,
        counted_by_robot: dict[str, set[int]],
        robots: dict[str, RobotRecord],
    ) -> dict[str, int]:
        """Every robot's links on the new map ``m``, with the temporal model; returns per robot the
        highest seq whose transition is counted (stored with the map for a restart).

        The counts of the previous map carry over by state id (:func:`remap_links`: counts of removed
        states dropped, new states start at 0). Each robot's seq-ordered buffer rows (marginal over its
        own dims) are cut into runs of consecutive seqs; a transition s-1 -> s not counted yet is
        counted now: the forward-backward runs over its run from ``link_overlap`` rows before the first
        such transition to as many after the last, with ``link_iterations`` Baum-Welch iterations
        (:func:`learn_stream_links`), and adds those transitions' expected counts xi to the carried-over
        ones. So counts accumulate over the whole mission at a cost set by the new rows.
        """
        cfg = self._link_config()
        if prev is not None and prev.n_states and m.n_states:
            for key, L in prev.links.items():  # robots and kinds; kinds with robots here are re-pooled
                m.set_links(key, remap_links(L, prev.state_ids, m, cfg.kappa))
        cols = self._columns(m.feature_names)
        by_robot: dict[str, list[_Recent]] = {}
        for r in recent:
            by_robot.setdefault(r.robot_id, []).append(r)
        ov = self.config.link_overlap
        for rid in sorted(by_robot):
            rows = sorted(by_robot[rid], key=lambda r: r.seq)
            seqs = np.array([r.seq for r in rows])
            present = set(seqs.tolist())
            counted = counted_by_robot.get(rid, set()) & present
            need = np.array([s not in counted and (s - 1) in present for s in seqs.tolist()], dtype=bool)
            cuts = np.flatnonzero(np.diff(seqs) != 1) + 1
            segments = []
            for run in np.split(np.arange(len(rows)), cuts):
                k = run[need[run]]
                if k.size == 0:
                    continue
                lo, hi = max(int(run[0]), int(k[0]) - 1 - ov), min(int(run[-1]) + 1, int(k[-1]) + 1 + ov)
                X = np.stack([r.row[cols] for r in rows[lo:hi]])
                heads = np.array([r.heading for r in rows[lo:hi]])
                segments.append(LinkSegment(X, heads, count=need[lo + 1 : hi]))
            if segments:
                try:
                    learn_stream_links(m, rid, segments, kind=rows[0].kind, config=cfg)
                except CoopsimError as exc:  # numerics guard: this robot's links wait for the next map
                    log.warning("server: links of %s not updated: %s", rid, exc)
                    counted_by_robot[rid] = counted
                    continue
            counted |= set(seqs[need].tolist())
            counted_by_robot[rid] = counted
        for kind in sorted({rec.kind for rec in robots.values()}):
            keys = [k for k, rec in sorted(robots.items()) if rec.kind == kind and k in m.links]
            if keys:
                aggregate_links(m, keys, kind, config=cfg)
        return {rid: int(max(c)) for rid, c in sorted(counted_by_robot.items()) if c}

    def _links_and_annotations(
        self,
        m: TopologicalMap,
        recent: list[_Recent],
        em_rows: list[_EMRow],
        prev: TopologicalMap | None,
        counted: dict[str, set[int]],
        robots: dict[str, RobotRecord],
        sightings: list[_Sighting],
    ) -> dict:
        ids = m.state_ids
        if m.n_states == 0:
            return {}
        link_seqs = self._learn_links(m, recent, prev, counted, robots)
        cols = self._columns(m.feature_names)
        # visits per kind: the state of every EM row (a co-observation row counts for both kinds)
        visits: dict[int, Counter] = {sid: Counter() for sid in ids}
        # where each state's observations were taken (position metadata): for plots and evaluation
        # only, never read by localization or planning
        where = {sid: np.zeros(3) for sid in ids}
        X = np.stack([e.row[cols] for e in em_rows])
        seen = ~np.isnan(X).all(axis=1)
        if seen.any():
            best = assign_states(m, X[seen])[1]
            for e, k in zip((e for e, s in zip(em_rows, seen, strict=True) if s), best, strict=True):
                for kind in sorted({r.kind for r in e.members}):
                    visits[ids[int(k)]][kind] += 1
                for r in e.members:
                    if r.position is not None:
                        where[ids[int(k)]] += (r.position[0], r.position[1], 1.0)
        # victims: the state of the robot's observation nearest in time to the sighting
        victims_by_state: dict[int, list[dict]] = {sid: [] for sid in ids}
        victims: list[dict] = []
        # one assignment for all sightings (at most max_sightings, one per cell)
        sight_rows = [None if s.row is None else s.row[cols] for s in sightings]
        ok = [k for k, r in enumerate(sight_rows) if r is not None and not np.isnan(r).all()]
        sight_state: dict[int, int] = {}
        if ok:
            best = assign_states(m, np.stack([sight_rows[k] for k in ok]))[1]
            sight_state = {k: ids[int(b)] for k, b in zip(ok, best, strict=True)}
        for k, s in enumerate(sightings):
            sid = sight_state.get(k)
            robot_id, t, x, y, conf = s.robot_id, s.time, s.x, s.y, s.confidence
            v = {"time": t, "x": x, "y": y, "robot_id": robot_id, "confidence": conf}
            victims.append({**v, "state_id": sid})
            if sid is not None:
                victims_by_state[sid].append(v)
        for sid in ids:
            kinds = dict(sorted(visits[sid].items()))
            ann = {
                k: v
                for k, v in m.state(sid).annotations.items()
                if k not in ("victims", "visits", "position")
            }
            ann.update(victims=victims_by_state[sid], visits=kinds)
            w = where[sid]
            if w[2] > 0:
                ann["position"] = [round(float(w[0] / w[2]), 2), round(float(w[1] / w[2]), 2)]
            m.update_state(sid, annotations=ann)
        return {
            "victims": victims,
            "visits": {str(sid): dict(sorted(visits[sid].items())) for sid in ids},
            "link_seqs": link_seqs,
        }

    def _publish_map(
        self, m: TopologicalMap, time: float, annotations: dict | None = None, consumed: int | None = None
    ) -> bytes:
        """Store and install a new map version; ``consumed`` new observations are now in it (all if
        None; observations that arrived during a background fit still count towards the next)."""
        version = self.map_version + 1
        upd = M.MapUpdate(
            map_version=version,
            time=time if np.isfinite(time) else 0.0,
            map=m.to_dict(),
            annotations=annotations or {},
            n_observations=self._n_stored,
        )
        data = M.encode(upd)
        self.store.add_map(version, upd.time, data)  # StoreFault: not installed, not published
        if self.config.keep_maps:
            self.store.prune_maps(self.config.keep_maps)
        self.map_version = version
        self.map, self.map_update, self._map_bytes = m, upd, data
        self._new_since_map = 0 if consumed is None else max(0, self._new_since_map - consumed)
        self._last_map_time = upd.time
        self.stats.map_updates += 1
        return data

    # ---- transports --------------------------------------------------------------------------------

    def _take(self, endpoint: ServerEndpoint, timeout: float, max_messages: int | None) -> None:
        """Move what waits on ``endpoint`` into the fair queue (and the transport's own refusals into
        the error counts)."""
        for env in endpoint.receive(timeout=timeout, max_messages=max_messages):
            if not self._queue.put(env, admitted=env.admitted):
                self.stats.dropped[env.sender] += 1
        take_refused = getattr(endpoint, "take_refused", None)  # endpoints before the gate lack it
        for code, n in (take_refused() if take_refused is not None else {}).items():
            self.stats.errors[code] += n
            self.stats.refused[code] += n

    def pump(self, endpoint: ServerEndpoint, timeout: float = 0.0, max_messages: int | None = None) -> int:
        """Take every message waiting on ``endpoint`` (waiting up to ``timeout`` s for the first) into
        the fair queue (per-sender rate and queue limits: what is over them is dropped, counted in
        ``stats.dropped``), handle the queued messages least-served sender first (at most
        ``max_messages``; with a wall-clock budget, for at most ``PUMP_SECONDS``), taking new
        arrivals into the queue after every message so a robot's message waits for at most the one
        being handled, send the replies, then run a map update if due and publish it. Returns the
        number of messages handled."""
        wall = self.config.peer_time_share > 0
        self._take(endpoint, timeout if len(self._queue) == 0 else 0.0, max_messages)
        n = 0
        t_end = _time.monotonic() + PUMP_SECONDS if wall else 0.0
        while (max_messages is None or n < max_messages) and len(self._queue) and self.fault is None:
            n += self._pump_group(
                endpoint, wall, GROUP_MESSAGES if max_messages is None else max_messages - n
            )
            if wall and _time.monotonic() >= t_end:
                break
        while self.fault is not None and (max_messages is None or n < max_messages) and len(self._queue):
            env = self._queue.pop()  # after a store fault: each is refused `unavailable`
            n += 1
            for reply in self.handle(env.data, env.sender):
                endpoint.send(env.sender, reply)
        upd = self.maybe_update_map()
        if upd is not None:
            endpoint.publish(upd)
        return n

    def _pump_group(self, endpoint: ServerEndpoint, wall: bool, limit: int) -> int:
        """Handle up to ``limit`` queued messages (with a wall clock: for at most ``GROUP_SECONDS``)
        in one store transaction, then send their replies: one commit (one fsync) for all of them
        instead of one each. Nothing is sent before the commit; if it fails, the group's senders get
        ``unavailable`` (retryable) instead of its replies, and the server is in fault."""
        out: list[tuple[str, list[bytes]]] = []
        n = 0
        t_group = _time.perf_counter() + GROUP_SECONDS
        try:
            with self.store.group():
                while n < limit and self.fault is None:
                    env = self._queue.pop()
                    if env is None:
                        break
                    n += 1
                    t0 = _time.perf_counter() if wall else 0.0
                    out.append((env.sender, self.handle(env.data, env.sender)))
                    if wall:
                        t1 = _time.perf_counter()
                        self._queue.charge(env.sender, t1 - t0)
                        self._note_wait(env, t1 - t0)
                        if t1 >= t_group:
                            break
                    else:
                        self._queue.charge(env.sender, 1.0)  # deterministic runs: a unit per message
                    self._take(endpoint, 0.0, None)  # new arrivals join before the next turn
        except StoreFault as exc:
            self._set_fault(str(exc))
        if self.fault is not None:  # nothing of this group is acked: it may not be durable
            err = M.MessageError("unavailable", f"not stored (nothing acked): {self.fault}")
            for sender in dict.fromkeys(s for s, _ in out):
                endpoint.send(sender, self._error(err, sender))
            return n
        if wall:  # the least-served senders' replies first: a robot's ack is not sent after a flood's
            out.sort(key=lambda sr: self._queue.vtime(sr[0]))
        for sender, replies in out:
            for reply in replies:
                if wall and reply.startswith(b'{"type":"error"') and not self._may_reply_error(sender):
                    self.stats.errors_unreplied += 1
                    continue
                endpoint.send(sender, reply)
        return n

    def _may_reply_error(self, sender: str) -> bool:
        """Token bucket of Error replies per sender (``ERROR_REPLIES_PER_S``, wall clock)."""
        now = _time.monotonic()
        b = self._error_replies.get(sender)
        if b is None:
            if len(self._error_replies) >= MAX_WAIT_SENDERS * 64:
                self._error_replies.clear()
            b = self._error_replies[sender] = [ERROR_REPLIES_BURST, now]
        b[0] = min(ERROR_REPLIES_BURST, b[0] + (now - b[1]) * ERROR_REPLIES_PER_S)
        b[1] = now
        if b[0] < 1.0:
            return False
        b[0] -= 1.0
        return True

    def _note_wait(self, env, handling_s: float) -> None:
        if env.received <= 0:
            return
        w = self.stats.waits.get(env.sender)
        if w is None:
            if len(self.stats.waits) >= MAX_WAIT_SENDERS:
                return
            w = self.stats.waits[env.sender] = WaitStats()
        w.add(_time.monotonic() - env.received - handling_s, handling_s)

    def serve(
        self,
        endpoint: ServerEndpoint,
        should_stop: Callable[[], bool],
        poll_s: float = 0.05,
        report_every_s: float = 0.0,
    ) -> None:
        """Serve until ``should_stop()`` is true (checked at least every ``poll_s`` seconds); log the
        ingest statistics every ``report_every_s`` wall seconds (0 = never). Stops with a StoreFault
        when the store failed (disk full, db vanished, replaced or read-only): what was acked is in
        the db, the failed message was refused ``unavailable`` (retryable) and nothing else is acked."""
        endpoint.set_query_handler(self.answer_query)
        if hasattr(endpoint, "set_gate"):
            endpoint.set_gate(
                self._queue.admit, self._queue.affordable
            )  # budgets checked on the receive thread, before any copy
        t_last, n_last, b_last = _time.monotonic(), self.stats.observations_new, self.stats.batches
        while not should_stop():
            if self.fault is not None:
                raise StoreFault(f"{self.fault}; the server stopped (acked observations are durable)")
            self.pump(endpoint, timeout=poll_s)
            now = _time.monotonic()
            if report_every_s > 0 and now - t_last >= report_every_s and self.stats.batches != b_last:
                st = self.stats
                log.info(
                    "server: ingest %.0f obs/s; %d stored, %d new, %d duplicates, %d batches, "
                    "%d robots, map v%d, errors %s, dropped %d, error replies not sent %d, "
                    "transport received %d; waits %s",
                    (st.observations_new - n_last) / (now - t_last),
                    self._n_stored,
                    st.observations_new,
                    st.observations_duplicate,
                    st.batches,
                    len(self.robots),
                    self.map_version,
                    dict(st.errors) or "none",
                    sum(st.dropped.values()),
                    st.errors_unreplied,
                    getattr(endpoint, "received", lambda: -1)(),
                    "; ".join(f"{k}: {w.summary()}" for k, w in sorted(st.waits.items())) or "-",
                )
                st.waits.clear()
                t_last, n_last, b_last = now, st.observations_new, st.batches

    def close(self) -> None:
        """Wait for a running background fit (its map is not published), then close the store."""
        if self._executor is not None:
            self._executor.shutdown(wait=True)
            self._executor = None
        self._job = None
        self.store.close()
