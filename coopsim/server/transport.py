"""Transports between robots and the mapping server: the interface and the in-process one.

A transport moves opaque byte strings (encoded messages, :mod:`coopsim.server.messages`):

* :class:`ServerEndpoint` — the server's side: ``receive`` what robots sent (with the sender's robot
  id), ``send`` a reply to one robot, ``publish`` to every robot (map updates), and answer map
  queries from late joiners through ``set_query_handler``.
* :class:`ClientEndpoint` — a robot's side: ``send`` to the server, ``receive`` replies and
  published maps, ``query`` the current map (request/response, answered at once).

:class:`InProcessHub` is the default transport: plain FIFO queues in one process, deterministic —
messages are delivered in the order they were sent, nothing is lost, nothing runs in the background.
:class:`LossyClientEndpoint` wraps any client endpoint and drops (and optionally duplicates) messages
in both directions with a seeded generator, to test that the application-level acks and resends lose
nothing. The network transport is :mod:`coopsim.server.zenoh_transport`.
"""

from __future__ import annotations

import logging
import threading
from abc import ABC, abstractmethod
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from coopsim.errors import CoopsimError

log = logging.getLogger(__name__)

QueryHandler = Callable[[bytes], bytes]


class TransportError(CoopsimError):
    """A transport cannot be opened or used (bad address, closed endpoint...)."""


@dataclass(frozen=True)
class Envelope:
    """A message received by the server: the sending robot's id (transport-level) and the bytes;
    ``admitted``: the transport already charged it to the sender's budget (the gate of
    :meth:`ServerEndpoint.set_gate`); ``received``: ``time.monotonic()`` when it arrived (0 = unknown),
    for the server's queue-wait statistics."""

    sender: str
    data: bytes
    admitted: bool = False
    received: float = 0.0


class ServerEndpoint(ABC):
    @abstractmethod
    def receive(self, timeout: float = 0.0, max_messages: int | None = None) -> list[Envelope]:
        """Messages waiting (waits up to ``timeout`` s for the first one if none is waiting)."""

    @abstractmethod
    def send(self, robot_id: str, data: bytes) -> None:
        """Send to one robot."""

    @abstractmethod
    def publish(self, data: bytes) -> None:
        """Send to every robot (map updates)."""

    @abstractmethod
    def set_query_handler(self, fn: QueryHandler) -> None:
        """``fn(request_bytes) -> reply_bytes`` answers map queries; it may be called from another
        thread, so it must only read immutable state."""

    def set_gate(  # noqa: B027 - optional
        self, fn: Callable[[str, int], bool], affordable: Callable[[str, int], bool] | None = None
    ) -> None:
        """``fn(sender, size) -> admit?``: a transport that can, calls it on its receive thread before
        it copies a message (thread-safe ``fn``); the envelopes it delivers are then marked
        ``admitted``; ``affordable(sender, size)`` only asks (nothing charged), for checks made before
        the transport knows who really sent it. The default does nothing: the server checks the
        budget when it queues."""

    def take_refused(self) -> Counter:
        """Messages the transport refused itself since the last call, by error code (e.g.
        ``forbidden``: a put under a robot's key without that robot's credential); never replied to."""
        return Counter()

    def close(self) -> None:  # noqa: B027 - optional
        pass

    def __enter__(self) -> ServerEndpoint:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class ClientEndpoint(ABC):
    robot_id: str

    @abstractmethod
    def send(self, data: bytes) -> None:
        """Send to the server (may be lost on an unreliable transport)."""

    @abstractmethod
    def receive(self, timeout: float = 0.0) -> list[bytes]:
        """Replies and published messages waiting (waits up to ``timeout`` s for the first one)."""

    @abstractmethod
    def query(self, data: bytes, timeout: float = 1.0) -> bytes | None:
        """Request/response to the server's query handler (map for a late joiner); None if no answer."""

    def close(self) -> None:  # noqa: B027 - optional
        pass

    def __enter__(self) -> ClientEndpoint:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---------------------------------------------------------------------------------------- in-process


class _Queue:
    """A FIFO with an optional blocking wait (single consumer)."""

    def __init__(self) -> None:
        self.items: deque = deque()
        self.cond = threading.Condition()

    def put(self, item: object) -> None:
        with self.cond:
            self.items.append(item)
            self.cond.notify()

    def take(self, timeout: float, limit: int | None) -> list:
        with self.cond:
            if not self.items and timeout > 0:
                self.cond.wait(timeout)
            n = len(self.items) if limit is None else min(limit, len(self.items))
            return [self.items.popleft() for _ in range(n)]


class InProcessHub:
    """Deterministic in-process transport: one server endpoint, any number of robot endpoints."""

    def __init__(self) -> None:
        self._server_q = _Queue()
        self._clients: dict[str, _Queue] = {}
        self._query_handler: QueryHandler | None = None
        self._server: _InProcessServer | None = None

    def server_endpoint(self) -> ServerEndpoint:
        if self._server is None:
            self._server = _InProcessServer(self)
        return self._server

    def client_endpoint(self, robot_id: str) -> ClientEndpoint:
        if robot_id in self._clients:
            raise TransportError(f"in-process transport: robot {robot_id!r} already has an endpoint")
        self._clients[robot_id] = _Queue()
        return _InProcessClient(self, robot_id)

    @property
    def pending_to_server(self) -> int:
        return len(self._server_q.items)


class _InProcessServer(ServerEndpoint):
    def __init__(self, hub: InProcessHub) -> None:
        self.hub = hub

    def receive(self, timeout: float = 0.0, max_messages: int | None = None) -> list[Envelope]:
        return self.hub._server_q.take(timeout, max_messages)

    def send(self, robot_id: str, data: bytes) -> None:
        q = self.hub._clients.get(robot_id)
        if q is None:
            log.debug("in-process transport: reply to unknown robot %r dropped", robot_id)
            return
        q.put(bytes(data))

    def publish(self, data: bytes) -> None:
        for rid in sorted(self.hub._clients):
            self.hub._clients[rid].put(bytes(data))

    def set_query_handler(self, fn: QueryHandler) -> None:
        self.hub._query_handler = fn


class _InProcessClient(ClientEndpoint):
    def __init__(self, hub: InProcessHub, robot_id: str) -> None:
        self.hub, self.robot_id = hub, robot_id
        self.closed = False

    def send(self, data: bytes) -> None:
        if self.closed:
            raise TransportError(f"endpoint of {self.robot_id} is closed")
        self.hub._server_q.put(Envelope(self.robot_id, bytes(data)))

    def receive(self, timeout: float = 0.0) -> list[bytes]:
        return self.hub._clients[self.robot_id].take(timeout, None)

    def query(self, data: bytes, timeout: float = 1.0) -> bytes | None:
        fn = self.hub._query_handler
        return None if fn is None else fn(bytes(data))

    def close(self) -> None:
        self.closed = True
        self.hub._clients.pop(self.robot_id, None)


# ------------------------------------------------------------------------------------------- lossy


class LossyClientEndpoint(ClientEndpoint):
    """Drops each message (robot->server, server->robot and query answers) with probability ``loss``
    and delivers a second copy with probability ``duplicate``, drawing from ``rng``. Counts in
    ``stats``."""

    def __init__(
        self, inner: ClientEndpoint, rng: np.random.Generator, loss: float = 0.3, duplicate: float = 0.0
    ) -> None:
        if not (0.0 <= loss < 1.0 and 0.0 <= duplicate <= 1.0):
            raise ValueError("loss must be in [0, 1) and duplicate in [0, 1]")
        self.inner, self.rng, self.loss, self.duplicate = inner, rng, loss, duplicate
        self.robot_id = inner.robot_id
        self.stats = {"sent": 0, "dropped_out": 0, "received": 0, "dropped_in": 0, "duplicated": 0}

    def send(self, data: bytes) -> None:
        self.stats["sent"] += 1
        if self.rng.random() < self.loss:
            self.stats["dropped_out"] += 1
            return
        self.inner.send(data)
        if self.duplicate and self.rng.random() < self.duplicate:
            self.stats["duplicated"] += 1
            self.inner.send(data)

    def receive(self, timeout: float = 0.0) -> list[bytes]:
        out = []
        for data in self.inner.receive(timeout):
            self.stats["received"] += 1
            if self.rng.random() < self.loss:
                self.stats["dropped_in"] += 1
                continue
            out.append(data)
        return out

    def query(self, data: bytes, timeout: float = 1.0) -> bytes | None:
        if self.rng.random() < self.loss:
            return None
        return self.inner.query(data, timeout)

    def close(self) -> None:
        self.inner.close()
