"""Robot side of the mapping-server protocol: buffer, send, resend until acked, apply map updates.

:class:`RobotClient` numbers each observation (``seq``), keeps it until the server acks it and resends
whatever was not acked within its resend timeout (at most ``max_in_flight`` observations sent and not
yet acked at a time, oldest first); so on a lossy link nothing is lost as long as the link comes back
(the server deduplicates by (robot, seq)). The resend timeout adapts to the measured ack round trip
the way TCP's does (RFC 6298: ``srtt + 4 rttvar`` from acks of observations sent once, doubled at
each tick that had to resend and back to it at the next such ack), never below ``resend_after_s``
nor above ``max_resend_s``: when a loaded server answers slowly, the robot waits
for the ack instead of resending everything every ``resend_after_s`` (duplicates that would load the
server further: a congestion collapse); on a fast link it is ``resend_after_s`` exactly.

The resend queue is bounded: beyond ``max_pending``
unacked observations the oldest is dropped and counted (``stats.dropped``), and a tick costs O(what it
sends): never-sent seqs wait in a FIFO, sent ones in a FIFO by send time, acked entries are skipped
lazily when they reach the front.

Sessions across runs: observations are numbered from ``start_seq`` but sent only after the server's
``Welcome``; at the first Welcome, if the server already holds seqs of this robot id up to
``Welcome.last_seq`` (an earlier mission, or this robot before a crash), every queued observation is
renumbered to follow them, so a second mission against the same server is stored, not acked as
duplicates. A Welcome whose ``map_version`` is below the map held (the server lost its db) lets the
client accept that server's lower versions again. It says hello first (resent until welcomed), says hello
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
from collections import OrderedDict, deque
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
    sends: int = 0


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
    dropped: int = 0  # oldest unacked observations dropped over max_pending
    resumed_from: int = -1  # Welcome.last_seq the numbering was moved past (-1: not moved)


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
        max_pending: int = 100_000,
        max_in_flight: int = 4096,
        clock: Callable[[], float] = _time.monotonic,
        max_resend_s: float | None = None,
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
        self.max_resend_s = float(max_resend_s) if max_resend_s is not None else 4.0 * self.resend_after_s
        if not 0 < self.resend_after_s <= self.max_resend_s:
            raise ValueError("resend_after_s must be > 0 and <= max_resend_s")
        self._srtt: float | None = None  # smoothed ack round trip (acks of observations sent once)
        self._rttvar = 0.0
        self._backoff = 1.0  # doubled at each tick that resent, reset by a round-trip sample
        self._t_poll: float | None = None  # "now" of the step that polls (RTT samples)
        self.max_batch = int(max_batch)
        self.max_pending = int(max_pending)
        self.max_in_flight = int(max_in_flight)
        self.clock = clock
        self.on_map = on_map
        if self.max_pending < 1 or self.max_in_flight < 1 or self.max_batch < 1:
            raise ValueError("max_pending, max_in_flight and max_batch must be >= 1")
        self.next_seq = int(start_seq)
        self.pending: OrderedDict[int, _Pending] = OrderedDict()
        self._unsent: deque[int] = deque()  # seqs never sent, in order (acked/dropped ones skipped)
        self._n_unsent = 0  # pending observations never sent
        self._sent: deque[tuple[float, int, int]] = deque()  # (sent at, seq, send count) in send order
        self._resumed = False
        self._min_version = -1  # maps with a version above this are accepted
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
            old = next(iter(self.pending))
            self._remove(old)
            self.stats.dropped += 1
            if self.stats.dropped == 1 or self.stats.dropped % 1000 == 0:
                log.warning(
                    "client %s: more than %d unacked observations; dropped the oldest (seq %d; %d so far)",
                    self.robot_id,
                    self.max_pending,
                    old,
                    self.stats.dropped,
                )
        seq = self.next_seq
        self.next_seq += 1
        self.pending[seq] = _Pending(float(time), f, p, float(heading), tuple(sightings), xy)
        self._unsent.append(seq)
        self._n_unsent += 1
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
        """Send observations never sent and resend those unacked for ``resend_timeout``; returns the
        number of batches sent. Before the server's Welcome, (re)sends the hello instead."""
        t = self._now(now)
        if not self.welcomed:
            if self._hello_sent is None or t - self._hello_sent >= self.resend_after_s:
                self.hello(t)
            return 0
        due = self._due(t)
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
            for s, p in zip(chunk, ps, strict=True):
                if p.last_sent is None:
                    self._n_unsent -= 1
                p.last_sent = t
                p.sends += 1
                self._sent.append((t, s, p.sends))
            self.stats.batches_sent += 1
            self.stats.resent += resent
            n += 1
        return n

    def _due(self, t: float) -> list[int]:
        """Seqs to send now, oldest first: expired sends, then never-sent ones, within the window of
        ``max_in_flight`` sent-and-unacked observations (a backlog after an outage goes out at most
        that many at a time, so resends cannot pile duplicates up in the server's inbox faster than
        it acks). Cost: O(returned + stale entries skipped), each entry skipped once."""
        expired: list[int] = []
        while self._sent and len(expired) < self.max_in_flight:
            sent_at, s, k = self._sent[0]
            p = self.pending.get(s)
            if p is None or p.sends != k:  # acked, dropped, or sent again since
                self._sent.popleft()
                continue
            if t - sent_at < self.resend_timeout:
                break
            self._sent.popleft()
            expired.append(s)
        if expired:  # no ack within the timeout: wait longer next time (until a round trip is seen)
            self._backoff = min(64.0, 2.0 * self._backoff)
        while self._unsent and self._unsent[0] not in self.pending:
            self._unsent.popleft()
        in_flight = len(self.pending) - self._n_unsent - len(expired)
        budget = max(0, self.max_in_flight - in_flight)
        due = expired[:budget]
        for s in reversed(expired[budget:]):  # keep their turn
            self._sent.appendleft((self.pending[s].last_sent, s, self.pending[s].sends))
        while self._unsent and len(due) < budget:
            s = self._unsent.popleft()
            p = self.pending.get(s)
            if p is not None and p.last_sent is None:
                due.append(s)
        due.sort()  # a batch's seqs are strictly increasing (protocol)
        return due

    def _remove(self, seq: int) -> bool:
        """Forget a pending observation (acked, rejected or dropped); False if it was not pending."""
        p = self.pending.pop(seq, None)
        if p is None:
            return False
        if p.last_sent is None:
            self._n_unsent -= 1
        return True

    # ---- receiving ---------------------------------------------------------------------------------

    def poll(self, timeout: float = 0.0) -> int:
        """Process everything received (waiting up to ``timeout`` s); returns the number of messages."""
        msgs = self.endpoint.receive(timeout)
        for data in msgs:
            self.handle(data)
        return len(msgs)

    def step(self, now: float | None = None, timeout: float = 0.0) -> None:
        """``poll`` then ``flush``: call once per control tick."""
        self._t_poll = self._now(now)
        try:
            self.poll(timeout)
        finally:
            self._t_poll = None
        self.flush(now)

    @property
    def resend_timeout(self) -> float:
        """Seconds an unacked observation waits before it is resent (see the module doc)."""
        base = self.resend_after_s if self._srtt is None else self._srtt + 4.0 * self._rttvar
        return min(self.max_resend_s, max(self.resend_after_s, base) * self._backoff)

    def _rtt_sample(self, r: float) -> None:
        self._backoff = 1.0
        if self._srtt is None:
            self._srtt, self._rttvar = r, r / 2.0
        else:
            self._rttvar = 0.75 * self._rttvar + 0.25 * abs(self._srtt - r)
            self._srtt = 0.875 * self._srtt + 0.125 * r

    def handle(self, data: bytes) -> None:
        try:
            msg = M.decode(data)
        except M.MessageError as exc:
            log.warning("client %s: undecodable message from server: %s", self.robot_id, exc)
            return
        if isinstance(msg, M.Ack):
            if msg.robot_id != self.robot_id:
                return
            t = self._t_poll
            sample = None
            for s in msg.seqs:
                p = self.pending.get(s)
                if t is not None and p is not None and p.sends == 1 and p.last_sent is not None:
                    sample = t - p.last_sent  # Karn: only observations sent once give a round trip
                if self._remove(s):
                    self.stats.acked += 1
            if sample is not None and sample >= 0:
                self._rtt_sample(sample)
        elif isinstance(msg, M.MapUpdate):
            self._apply_map(msg)
        elif isinstance(msg, M.Welcome):
            if msg.robot_id == self.robot_id:
                if msg.schema_id != self.schema_id:
                    log.warning(
                        "client %s: server schema %s != ours %s", self.robot_id, msg.schema_id, self.schema_id
                    )
                self._welcome(msg)
        elif isinstance(msg, M.Error):
            self.last_error = msg
            self.stats.errors[msg.code] = self.stats.errors.get(msg.code, 0) + 1
            for s in msg.seqs:
                if self._remove(s):
                    self.stats.rejected += 1
                    log.warning("client %s: server rejected seq %d (%s)", self.robot_id, s, msg.code)
            if msg.code in ("unknown_robot", "schema"):
                self.welcomed = False
                self._hello_sent = None
                for p in self.pending.values():
                    p.last_sent = None
                self._unsent = deque(self.pending)
                self._n_unsent = len(self.pending)
                self._sent.clear()
            else:
                log.warning("client %s: server error %s: %s", self.robot_id, msg.code, msg.detail)

    def _welcome(self, msg: M.Welcome) -> None:
        if not self._resumed and self.stats.batches_sent == 0:
            base = next(iter(self.pending)) if self.pending else self.next_seq
            shift = msg.last_seq + 1 - base
            if shift > 0:  # the server holds this robot id's seqs from before: continue after them
                self.pending = OrderedDict((s + shift, p) for s, p in self.pending.items())
                self._unsent = deque(s + shift for s in self._unsent)
                self.next_seq += shift
                self.stats.resumed_from = msg.last_seq
                log.info(
                    "client %s: the server holds seqs up to %d; numbering continues from %d",
                    self.robot_id,
                    msg.last_seq,
                    base + shift,
                )
        self._resumed = True
        if msg.map_version < self.map_version:
            log.warning(
                "client %s: the server's map version %d is below ours (%d): it lost its db; "
                "accepting its versions again",
                self.robot_id,
                msg.map_version,
                self.map_version,
            )
            self._min_version = msg.map_version - 1
        self.welcomed = True

    def _apply_map(self, msg: M.MapUpdate) -> None:
        if msg.map is None:
            return
        if msg.map_version <= self._min_version:
            return
        self.map_update = msg
        self._min_version = msg.map_version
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
