"""Per-peer rate limits and fair queuing of what the server receives.

Messages are queued per sender (the transport's robot address) and handed to the server **least
served first**: each sender has a virtual service time, the handling time its messages have used
(:meth:`PeerQueue.charge`; a unit per message when the server runs without a wall clock, which is
plain round-robin), and :meth:`PeerQueue.pop` takes the next message of the waiting sender that has
used the least. A sender that wakes up after being idle starts at the current virtual time (no banked
credit). So a robot sending a few cheap messages is served before a peer whose backlog is made of
expensive ones: it waits for at most the one message being handled, not for the flood's backlog
(start-time fair queuing over measured cost).

Each sender has a token bucket (``rate`` tokens per second, ``burst`` at once; ``rate = 0`` disables
it; a message costs one token per started ``TOKEN_BYTES`` of its size, so a 10 000-row batch costs
what it is worth) and a bounded queue (``queue`` messages and ``QUEUE_BYTES`` bytes); a message over a
limit is dropped before it is decoded and counted per sender in :attr:`PeerQueue.dropped`. The
network transport calls :meth:`PeerQueue.admit` on its receive thread, before it even copies the
payload (thread-safe). A robot loses nothing by a drop: it resends what was not acked. The number of
senders tracked is bounded too (the least recently heard is forgotten first).

What a message costs the server is only known once it is handled (a 9000-row batch of duplicates takes
~50 ms, a malformed one 0.05 ms), so each sender also has a **time budget**: ``time_share`` seconds of
the server's handling time per wall second (burst ``time_burst`` s). :meth:`PeerQueue.charge` debits
what a message took; a sender in debt has its messages dropped (counted) until it has paid it back.
A peer sending expensive messages thus gets at most that share of the server, however it builds them.
"""

from __future__ import annotations

import heapq
import itertools
import threading
import time as _time
from collections import Counter, OrderedDict, deque
from collections.abc import Callable
from dataclasses import dataclass, field

from coopsim.server.transport import Envelope

#: senders whose bucket and queue are kept at most (fake ids beyond it evict the oldest idle ones)
MAX_PEERS = 4096
#: a message costs one token per started TOKEN_BYTES (a robot's one-row batch is about 1 KB: 1 token;
#: a 9000-row batch of 4 dims about 900 KB: 223 tokens)
TOKEN_BYTES = 4 * 1024
#: bytes queued per sender at most
QUEUE_BYTES = 4 * 1024 * 1024


@dataclass
class _Peer:
    tokens: float
    stamp: float
    queue: deque = field(default_factory=deque)
    nbytes: int = 0
    time_tokens: float = 0.0
    time_stamp: float = 0.0
    vtime: float = 0.0  # virtual service time: the handling time (or messages) used so far
    ready: bool = False  # has an entry in the ready heap


class PeerQueue:
    """Fair queue of envelopes with per-sender token buckets. ``clock`` gives seconds (wall time by
    default; the in-process server passes none of this and keeps ``rate = 0``). Thread-safe: the
    transport's receive thread may call :meth:`admit` while the server thread puts and pops."""

    def __init__(
        self,
        rate: float = 0.0,
        burst: int = 200,
        queue: int = 256,
        clock: Callable[[], float] = _time.monotonic,
        time_share: float = 0.0,
        time_burst: float = 0.5,
    ) -> None:
        if rate < 0 or burst < 1 or queue < 1 or not 0 <= time_share <= 1 or time_burst <= 0:
            raise ValueError("rate must be >= 0, burst and queue >= 1, time_share in [0, 1], time_burst > 0")
        self.rate, self.burst, self.queue_limit, self.clock = float(rate), int(burst), int(queue), clock
        self.time_share, self.time_burst = float(time_share), float(time_burst)
        self._peers: OrderedDict[str, _Peer] = OrderedDict()
        self._ready: list[tuple[float, int, str]] = []  # heap of (virtual start, arrival order, sender)
        self._order = itertools.count()
        self._vnow = 0.0  # virtual time: the start tag of the message handled last
        self._lock = threading.Lock()
        self.dropped: Counter = Counter()  # sender -> messages dropped (rate or queue limit)
        self.queued = 0

    def _peer(self, sender: str, now: float) -> _Peer:
        p = self._peers.get(sender)
        if p is None:
            if len(self._peers) >= MAX_PEERS:
                for old, q in list(self._peers.items()):
                    if not q.queue:
                        del self._peers[old]
                        break
            p = self._peers[sender] = _Peer(
                tokens=float(self.burst), stamp=now, time_tokens=self.time_burst, time_stamp=now
            )
        else:
            self._peers.move_to_end(sender)
        return p

    def _admit(self, p: _Peer, sender: str, size: int, now: float) -> bool:
        if self.rate > 0:
            cost = float(1 + size // TOKEN_BYTES)
            p.tokens = min(float(self.burst), p.tokens + (now - p.stamp) * self.rate)
            p.stamp = now
            if p.tokens < cost:
                self.dropped[sender] += 1
                return False
            p.tokens -= cost
        if self.time_share > 0:
            p.time_tokens = min(self.time_burst, p.time_tokens + (now - p.time_stamp) * self.time_share)
            p.time_stamp = now
            if p.time_tokens < 0:  # in debt: it has used more than its share of the server's time
                self.dropped[sender] += 1
                return False
        return True

    def affordable(self, sender: str, size: int) -> bool:
        """Could ``sender`` afford a message of ``size`` bytes now? (nothing charged, nothing counted:
        the transport asks before it verifies who sent it, so a spoofer cannot spend a robot's
        tokens)"""
        with self._lock:
            p = self._peers.get(sender)
            if p is None:
                return True
            now = self.clock()
            if self.rate > 0:
                tokens = min(float(self.burst), p.tokens + (now - p.stamp) * self.rate)
                if tokens < 1 + size // TOKEN_BYTES:
                    return False
            if self.time_share > 0:
                t = min(self.time_burst, p.time_tokens + (now - p.time_stamp) * self.time_share)
                if t < 0:
                    return False
            return True

    def admit(self, sender: str, size: int) -> bool:
        """Charge a message of ``size`` bytes to ``sender``'s bucket and time budget; False (and
        counted) when it is over one. What the transport calls before copying the payload; an
        envelope admitted so is then :meth:`put` with ``admitted=True``."""
        with self._lock:
            now = self.clock()
            return self._admit(self._peer(sender, now), sender, size, now)

    def put(self, env: Envelope, admitted: bool = False) -> bool:
        """Queue one envelope; False (and counted) when its sender is over its rate or queue limit
        (``admitted``: :meth:`admit` was already called for it)."""
        with self._lock:
            now = self.clock()
            p = self._peer(env.sender, now)
            size = len(env.data)
            if not admitted and not self._admit(p, env.sender, size, now):
                return False
            if len(p.queue) >= self.queue_limit or p.nbytes + size > QUEUE_BYTES:
                self.dropped[env.sender] += 1
                return False
            if not p.ready:  # wakes up: no credit for the time it was idle
                p.vtime = max(p.vtime, self._vnow)
                heapq.heappush(self._ready, (p.vtime, next(self._order), env.sender))
                p.ready = True
            p.queue.append(env)
            p.nbytes += size
            self.queued += 1
            return True

    def charge(self, sender: str, seconds: float) -> None:
        """Debit ``seconds`` of the server's time to ``sender``: its virtual service time (the
        order :meth:`pop` serves in) and, with a time budget, its budget."""
        with self._lock:
            p = self._peers.get(sender)
            if p is None:
                return
            p.vtime += seconds
            if self.time_share > 0:
                p.time_tokens -= seconds

    def vtime(self, sender: str) -> float:
        """``sender``'s virtual service time (0 for a sender not tracked)."""
        p = self._peers.get(sender)
        return 0.0 if p is None else p.vtime

    def pop(self) -> Envelope | None:
        """The next envelope of the waiting sender that has used the least (None when empty)."""
        with self._lock:
            while self._ready:
                v, _, sender = heapq.heappop(self._ready)
                p = self._peers.get(sender)
                if p is None or not p.queue:
                    if p is not None:
                        p.ready = False
                    continue
                if v < p.vtime:  # charged since this entry was made: take its place again
                    heapq.heappush(self._ready, (p.vtime, next(self._order), sender))
                    continue
                env = p.queue.popleft()
                p.nbytes -= len(env.data)
                self.queued -= 1
                self._vnow = max(self._vnow, v)
                if p.queue:
                    heapq.heappush(self._ready, (p.vtime, next(self._order), sender))
                else:
                    p.ready = False
                return env
            return None

    def __len__(self) -> int:
        return self.queued
