"""Robot side of the mapping-server protocol: buffer, send, resend until acked, apply map updates.

:class:`RobotClient` numbers each observation (``seq``), keeps it until the server acks it and resends
whatever was not acked within ``resend_after_s`` (at most ``max_in_flight`` observations sent and not
yet acked at a time, oldest first); so on a lossy link nothing is lost as long as the link comes back
(the server deduplicates by (robot, seq)). It says hello first (resent until welcomed), says hello
again when the server has forgotten it (``unknown_robot``), drops observations the server
permanently rejects (``Error.seqs``), and keeps the newest map (``map_update``; ``map`` is the decoded
:class:`~coopsim.topo.map.TopologicalMap`). A late joiner gets the current map at once from the
Welcome exchange, or with :meth:`RobotClient.fetch_map` (transport query).

Time: every method that needs "now" takes it as an argument (sim time in deterministic in-process
runs); when omitted, ``clock()`` is used (``time.monotonic`` by default).
"""

from __future__ import annotations

import logging
import time as _time
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from coopsim.server import messages as M
from coopsim.server.transport import ClientEndpoint

log = logging.getLogger(__name__)


@dataclass
class _Pending:
    time: float
    features: np.ndarray
    present: np.ndarray
    heading: float
    sightings: tuple[M.VictimSighting, ...]
    position: tuple[float, float]
    last_sent: float | None = None


@dataclass
class ClientStats:
    observations: int = 0
    batches_sent: int = 0
    resent: int = 0
    acked: int = 0
    rejected: int = 0
    errors: dict[str, int] = field(default_factory=dict)
    maps: int = 0
    hellos: int = 0


class RobotClient:
    """One robot's connection to the mapping server."""

    def __init__(
        self,
        endpoint: ClientEndpoint,
        robot_id: str,
        kind: str,
        feature_names: Sequence[str],
        resend_after_s: float = 1.0,
        max_batch: int = 256,
        max_pending: int = 1_000_000,
        max_in_flight: int = 4096,
        clock: Callable[[], float] = _time.monotonic,
        start_seq: int = 0,
        on_map: Callable[[M.MapUpdate], None] | None = None,
    ) -> None:
        if not M.NAME_RE.match(robot_id) or not M.NAME_RE.match(kind):
            raise M.MessageError(
                "bad_value", f"robot id {robot_id!r} / kind {kind!r} must match {M.NAME_RE.pattern}"
            )
        self.endpoint = endpoint
        self.robot_id, self.kind = robot_id, kind
        self.feature_names = tuple(feature_names)
        self.schema_id = M.schema_id(self.feature_names)
        self.resend_after_s = float(resend_after_s)
        self.max_batch = int(max_batch)
        self.max_pending = int(max_pending)
        self.max_in_flight = int(max_in_flight)
        self.clock = clock
        self.on_map = on_map
        self.next_seq = int(start_seq)
        self.pending: OrderedDict[int, _Pending] = OrderedDict()
        self.welcomed = False
        self._hello_sent: float | None = None
        self.map_update: M.MapUpdate | None = None
        self._map_obj = None
        self.stats = ClientStats()
        self.last_error: M.Error | None = None

    # ---- producing ---------------------------------------------------------------------------------

    def add_observation(
        self,
        time: float,
        features: np.ndarray,
        present: np.ndarray | None = None,
        heading: float = float("nan"),
        sightings: Sequence[M.VictimSighting] = (),
        position: Sequence[float] | np.ndarray | None = None,
    ) -> int:
        """Queue one observation (features in this robot's ``feature_names`` order); returns its seq.

        ``position``: the robot's own world (x, y) estimate (EKF/GPS) at this observation, or None when
        it has none. It is metadata, never a state feature: the server uses it only to join the
        observations of a ground robot and a blimp over it at the same instant (co-observation rows).
        """
        f = np.asarray(features, dtype=np.float64).reshape(-1)
        if f.shape[0] != len(self.feature_names):
            raise M.MessageError("shape", f"{f.shape[0]} features, expected {len(self.feature_names)}")
        if position is None:
            xy = (float("nan"), float("nan"))
        else:
            try:
                arr = np.asarray(position, dtype=np.float64).reshape(-1)
            except (TypeError, ValueError):
                arr = np.full(0, np.nan)
            if arr.shape != (2,) or not np.isfinite(arr).all():
                raise M.MessageError(
                    "bad_value", f"position must be None or two finite numbers (x, y), got {position!r}"
                )
            xy = (float(arr[0]), float(arr[1]))
        p = np.isfinite(f) if present is None else np.asarray(present, dtype=bool).reshape(-1)
        if len(self.pending) >= self.max_pending:
            old, _ = self.pending.popitem(last=False)
            log.warning(
                "client %s: more than %d unacked observations; dropped seq %d",
                self.robot_id,
                self.max_pending,
                old,
            )
        seq = self.next_seq
        self.next_seq += 1
        self.pending[seq] = _Pending(float(time), f, p, float(heading), tuple(sightings), xy)
        self.stats.observations += 1
        return seq

    # ---- sending -----------------------------------------------------------------------------------

    def _now(self, now: float | None) -> float:
        return self.clock() if now is None else float(now)

    def hello(self, now: float | None = None) -> None:
        self._hello_sent = self._now(now)
        self.stats.hellos += 1
        self.endpoint.send(M.encode(M.Hello(self.robot_id, self.kind, self.feature_names)))

    def flush(self, now: float | None = None) -> int:
        """Send observations never sent and resend those unacked for ``resend_after_s``; returns the
        number of batches sent. Before the server's Welcome, (re)sends the hello instead."""
        t = self._now(now)
        if not self.welcomed:
            if self._hello_sent is None or t - self._hello_sent >= self.resend_after_s:
                self.hello(t)
            return 0
        due, in_flight = [], 0
        for s, p in self.pending.items():
            if p.last_sent is None or t - p.last_sent >= self.resend_after_s:
                due.append(s)
            else:
                in_flight += 1
        # window: a backlog (server down for a while) goes out at most max_in_flight at a time, oldest
        # first, so resends cannot pile duplicates up in the server's inbox faster than it acks
        due = due[: max(0, self.max_in_flight - in_flight)]
        n = 0
        for k in range(0, len(due), self.max_batch):
            chunk = due[k : k + self.max_batch]
            ps = [self.pending[s] for s in chunk]
            resent = sum(p.last_sent is not None for p in ps)
            batch = M.ObservationBatch(
                robot_id=self.robot_id,
                kind=self.kind,
                schema_id=self.schema_id,
                seqs=np.asarray(chunk, dtype=np.int64),
                times=np.array([p.time for p in ps]),
                features=np.stack([p.features for p in ps]),
                present=np.stack([p.present for p in ps]),
                headings=np.array([p.heading for p in ps]),
                victim_sightings=tuple(s for p in ps for s in p.sightings),
                positions=np.array([p.position for p in ps], dtype=np.float64),
            )
            self.endpoint.send(M.encode(batch))
            for p in ps:
                p.last_sent = t
            self.stats.batches_sent += 1
            self.stats.resent += resent
            n += 1
        return n

    # ---- receiving ---------------------------------------------------------------------------------

    def poll(self, timeout: float = 0.0) -> int:
        """Process everything received (waiting up to ``timeout`` s); returns the number of messages."""
        msgs = self.endpoint.receive(timeout)
        for data in msgs:
            self.handle(data)
        return len(msgs)

    def step(self, now: float | None = None, timeout: float = 0.0) -> None:
        """``poll`` then ``flush``: call once per control tick."""
        self.poll(timeout)
        self.flush(now)

    def handle(self, data: bytes) -> None:
        try:
            msg = M.decode(data)
        except M.MessageError as exc:
            log.warning("client %s: undecodable message from server: %s", self.robot_id, exc)
            return
        if isinstance(msg, M.Ack):
            if msg.robot_id != self.robot_id:
                return
            for s in msg.seqs:
                if self.pending.pop(s, None) is not None:
                    self.stats.acked += 1
        elif isinstance(msg, M.MapUpdate):
            self._apply_map(msg)
        elif isinstance(msg, M.Welcome):
            if msg.robot_id == self.robot_id:
                if msg.schema_id != self.schema_id:
                    log.warning(
                        "client %s: server schema %s != ours %s", self.robot_id, msg.schema_id, self.schema_id
                    )
                self.welcomed = True
        elif isinstance(msg, M.Error):
            self.last_error = msg
            self.stats.errors[msg.code] = self.stats.errors.get(msg.code, 0) + 1
            for s in msg.seqs:
                if self.pending.pop(s, None) is not None:
                    self.stats.rejected += 1
                    log.warning("client %s: server rejected seq %d (%s)", self.robot_id, s, msg.code)
            if msg.code in ("unknown_robot", "schema"):
                self.welcomed = False
                self._hello_sent = None
                for p in self.pending.values():
                    p.last_sent = None
            else:
                log.warning("client %s: server error %s: %s", self.robot_id, msg.code, msg.detail)

    def _apply_map(self, msg: M.MapUpdate) -> None:
        if msg.map is None:
            return
        if self.map_update is not None and msg.map_version <= self.map_update.map_version:
            return
        self.map_update = msg
        self._map_obj = None
        self.stats.maps += 1
        if self.on_map is not None:
            self.on_map(msg)

    def fetch_map(self, timeout: float = 2.0) -> bool:
        """Ask the server for its current map now (late joiner); True if a newer map arrived."""
        known = -1 if self.map_update is None else self.map_update.map_version
        data = self.endpoint.query(M.encode(M.MapRequest(self.robot_id, known)), timeout)
        if data is None:
            return False
        before = known
        self.handle(data)
        return self.map_version > before

    # ---- state -------------------------------------------------------------------------------------

    @property
    def map_version(self) -> int:
        return -1 if self.map_update is None else self.map_update.map_version

    @property
    def map(self):  # -> TopologicalMap | None
        """The newest map received, as a TopologicalMap (decoded once per version)."""
        if self.map_update is None or self.map_update.map is None:
            return None
        if self._map_obj is None:
            from coopsim.topo.map import TopologicalMap

            self._map_obj = TopologicalMap.from_dict(self.map_update.map, source=f"map v{self.map_version}")
        return self._map_obj

    @property
    def unacked(self) -> int:
        return len(self.pending)

    def close(self) -> None:
        self.endpoint.close()
