"""Network transport over Zenoh (eclipse-zenoh 1.x), peer mode, no router.

The server's session *listens* on one or more endpoints (``tcp/127.0.0.1:7447``); each robot's session
*connects* to them. Multicast scouting and gossip are off, so sessions only talk to the endpoints given
(parallel test runs on one machine cannot see each other). Key expressions, under a ``prefix``
(default ``coopsim``):

* ``<prefix>/up/<robot_id>`` — robot -> server (hello, observation batches, map requests); the
  server subscribes to ``<prefix>/up/*`` and takes the sender from the key;
* ``<prefix>/down/<robot_id>`` — server -> one robot (welcome, acks, errors);
* ``<prefix>/map`` — server -> every robot (map updates);
* ``<prefix>/query/map`` — the server's queryable: a late joiner ``get``s the current map at once.

Everything that must arrive is published RELIABLE with ``CongestionControl.BLOCK`` (Zenoh's default
for put is DROP under congestion); the protocol still acks at the application level, because a put
made before the peers have matched, or during a reconnection, is lost. Subscribers use callbacks that
only append to an unbounded Python queue, so a slow consumer never stalls Zenoh's network threads
(a full FifoChannel would). Open endpoints inside the process that uses them: a Zenoh session does not
survive ``fork()``; an endpoint used in another process than the one that opened it raises
:class:`~coopsim.server.transport.TransportError`.

Public factories (the in-process :class:`~coopsim.server.transport.InProcessHub` is the other
implementation of the same interfaces)::

    from coopsim.server import connect, listen
    endpoint = connect("tcp/127.0.0.1:7447", "atrvjr_0")   # ClientEndpoint of one robot
    server_endpoint = listen("tcp/127.0.0.1:7447")          # ServerEndpoint (what `coopsim serve` uses)

An address is one Zenoh endpoint ``<proto>/<host>:<port>`` or several separated by commas.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import re
import threading
import time
from collections import Counter
from collections.abc import Callable, Sequence
from functools import partial
from typing import Any

from coopsim.server import auth
from coopsim.server.auth import Credentials
from coopsim.server.messages import MAX_MESSAGE_BYTES, NAME_RE
from coopsim.server.transport import ClientEndpoint, Envelope, QueryHandler, ServerEndpoint, TransportError

log = logging.getLogger(__name__)

ENDPOINT_RE = re.compile(r"^(tcp|udp|quic|tls|ws)/(\[[0-9a-fA-F:]+\]|[A-Za-z0-9.\-]+):(\d{1,5})$")
DEFAULT_PREFIX = "coopsim"
#: reply publishers the server keeps (one per robot id it answered), least recently used dropped first
MAX_REPLY_PUBLISHERS = 1024
PREFIX_RE = re.compile(r"^[A-Za-z0-9_\-]+(/[A-Za-z0-9_\-]+)*$")


def check_endpoint(address: str) -> str:
    """Return ``address`` if it is a Zenoh endpoint like ``tcp/127.0.0.1:7447``, else TransportError."""
    m = ENDPOINT_RE.match(address)
    if not m or not 0 <= int(m.group(3)) <= 65535:
        raise TransportError(
            f"bad network address {address!r}: expected <proto>/<host>:<port> such as tcp/127.0.0.1:7447"
        )
    return address


def parse_address(address: str) -> list[str]:
    """``"tcp/127.0.0.1:7447"`` or several comma-separated endpoints -> the list of endpoints."""
    if not isinstance(address, str):
        raise TransportError(f"network address must be a string, got {type(address).__name__}")
    if address.strip() == "inproc":
        raise TransportError(
            "'inproc' is the in-process transport: use InProcessHub().client_endpoint(robot_id), "
            "not a network address"
        )
    parts = [a.strip() for a in address.split(",") if a.strip()]
    if not parts:
        raise TransportError(f"empty network address {address!r}: expected e.g. tcp/127.0.0.1:7447")
    return [check_endpoint(a) for a in parts]


def connect(
    address: str,
    robot_id: str,
    prefix: str = DEFAULT_PREFIX,
    wait_for_server_s: float = 0.0,
    credentials: Credentials | None = None,
) -> ZenohClientEndpoint:
    """The network :class:`ClientEndpoint` of robot ``robot_id``, connected to the server at ``address``
    (``coopsim serve --listen ADDRESS``). Returns at once; the session keeps retrying until the server
    is up (give ``wait_for_server_s`` to wait for it). With ``credentials`` (:mod:`coopsim.server.auth`)
    the robot logs in with its password and accepts only a server whose TLS certificate its CA signed.
    Call it inside the process that uses it."""
    return ZenohClientEndpoint(
        robot_id,
        parse_address(address),
        prefix=prefix,
        wait_for_server_s=wait_for_server_s,
        credentials=credentials,
    )


def listen(
    address: str, prefix: str = DEFAULT_PREFIX, credentials: Credentials | None = None
) -> ZenohServerEndpoint:
    """The network :class:`ServerEndpoint` listening on ``address`` (TransportError if the port is taken);
    ``credentials``: TLS identity, robot passwords and the per-robot ACL (:mod:`coopsim.server.auth`)."""
    return ZenohServerEndpoint(parse_address(address), prefix=prefix, credentials=credentials)


def _config(listen: Sequence[str], connect: Sequence[str], setup: Callable[[Any], None] | None = None):
    import zenoh

    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"peer"')
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("scouting/gossip/enabled", "false")
    cfg.insert_json5("listen/endpoints", json.dumps([check_endpoint(a) for a in listen]))
    cfg.insert_json5("connect/endpoints", json.dumps([check_endpoint(a) for a in connect]))
    # keep retrying the connection to the server if it is not up yet or restarts (first retry after
    # 0.1 s, backing off to 1 s, so a restarted server is found again within about a second)
    cfg.insert_json5("connect/timeout_ms", "-1")
    cfg.insert_json5("connect/exit_on_failure", "false")
    cfg.insert_json5(
        "connect/retry", '{"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2}'
    )
    cfg.insert_json5("listen/exit_on_failure", "true")
    if setup is not None:
        setup(cfg)
    return cfg


def _open(listen: Sequence[str], connect: Sequence[str], setup: Callable[[Any], None] | None = None):
    import zenoh

    cfg = _config(listen, connect, setup)
    try:
        return zenoh.open(cfg)
    except zenoh.ZError as exc:
        where = ", ".join(list(listen) + list(connect))
        raise TransportError(f"cannot open a Zenoh session on {where}: {exc}") from None


def _check_prefix(prefix: str) -> str:
    if not PREFIX_RE.match(prefix):
        raise TransportError(f"bad key prefix {prefix!r}: use letters, digits, '_', '-' and '/' separators")
    return prefix


class _OwnedSession:
    """A Zenoh session with the id of the process that opened it (sessions do not survive fork()) and
    the entities declared on it, which :meth:`close` undeclares first.

    Callbacks are declared ``indirect=False``: they run on Zenoh's own thread (they only append to a
    queue). With the default (indirect) callbacks zenoh-python starts a non-daemon Python thread per
    subscriber that lives until the subscriber is undeclared, so an endpoint left open would hang the
    interpreter at exit."""

    def __init__(
        self, listen: Sequence[str], connect: Sequence[str], setup: Callable[[Any], None] | None = None
    ) -> None:
        self.pid = os.getpid()
        self.session = _open(listen, connect, setup)
        self.entities: list = []

    def _keep(self, entity):
        self.entities.append(entity)
        return entity

    def subscriber(self, key: str, callback):
        import zenoh

        return self._keep(
            self.session.declare_subscriber(key, zenoh.handlers.Callback(callback, indirect=False))
        )

    def queryable(self, key: str, callback):
        import zenoh

        return self._keep(
            self.session.declare_queryable(key, zenoh.handlers.Callback(callback, indirect=False))
        )

    def publisher(self, key: str):
        """Publisher for what must arrive: RELIABLE, and BLOCK instead of Zenoh's default DROP."""
        import zenoh

        return self._keep(
            self.session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE
            )
        )

    def forget(self, entity) -> None:
        """Undeclare one entity now."""
        self.entities.remove(entity)
        try:
            entity.undeclare()
        except Exception:  # noqa: BLE001
            log.debug("zenoh: error on undeclare", exc_info=True)

    def check(self, what: str) -> None:
        if os.getpid() != self.pid:
            raise TransportError(
                f"{what} was opened in process {self.pid} and cannot be used in process {os.getpid()} "
                "(Zenoh sessions do not survive fork(): open the endpoint inside each process)"
            )

    def close(self) -> None:
        if os.getpid() != self.pid:
            return  # the parent's session: not ours to close
        for entity in reversed(self.entities):
            try:
                entity.undeclare()
            except Exception:  # noqa: BLE001
                log.debug("zenoh: error on undeclare", exc_info=True)
        self.entities.clear()
        try:
            self.session.close()
        except Exception:  # noqa: BLE001
            log.debug("zenoh: error on close", exc_info=True)


class _Inbox:
    """Unbounded queue fed by Zenoh callbacks (never blocks the network thread)."""

    def __init__(self) -> None:
        self.q: queue.SimpleQueue = queue.SimpleQueue()

    def put(self, item: object) -> None:
        self.q.put(item)

    def take(self, timeout: float, limit: int | None) -> list:
        out = []
        try:
            out.append(self.q.get(timeout=timeout) if timeout > 0 else self.q.get_nowait())
        except queue.Empty:
            return out
        while limit is None or len(out) < limit:
            try:
                out.append(self.q.get_nowait())
            except queue.Empty:
                break
        return out


class ZenohServerEndpoint(ServerEndpoint):
    """Server side: listens on ``listen`` (and optionally connects to other peers)."""

    def __init__(
        self,
        listen: Sequence[str],
        connect: Sequence[str] = (),
        prefix: str = DEFAULT_PREFIX,
        credentials: Credentials | None = None,
    ) -> None:
        if not listen and not connect:
            raise TransportError("the server needs at least one listen (or connect) endpoint")
        self.prefix = _check_prefix(prefix)
        setup = None
        if credentials is not None:
            auth.check_tls_endpoints(list(listen), credentials)
            setup = partial(auth.apply_server, creds=credentials, prefix=self.prefix)
        self._owner = _OwnedSession(listen, connect, setup)
        self.session = self._owner.session
        self._inbox = _Inbox()
        #: robot id -> message-code key (with credentials: a put must be signed by the robot its key
        #: names, else it is refused ``forbidden``)
        self._macs: dict[str, bytes] | None = (
            None if credentials is None else {r: auth.mac_key(r, pw) for r, pw in credentials.users.items()}
        )
        self._gate: Callable[[str, int], bool] | None = None
        self._affordable: Callable[[str, int], bool] = lambda sender, size: True
        self._refused: Counter = Counter()  # since the last take_refused
        self._refused_total: Counter = Counter()
        self._n_samples = 0  # puts that reached the server's subscriber (before any check)
        self._refused_lock = threading.Lock()
        self._handler: QueryHandler | None = None
        self._pubs: dict[str, object] = {}
        self._lock = threading.Lock()
        self._closed = False
        self._owner.subscriber(f"{prefix}/up/*", self._on_sample)
        self._map_pub = self._owner.publisher(f"{prefix}/map")
        self._owner.queryable(f"{prefix}/query/map", self._on_query)
        log.info("zenoh server endpoint on %s (prefix %s)", ", ".join(list(listen) + list(connect)), prefix)

    def _refuse(self, code: str, sender: str) -> None:
        with self._refused_lock:
            self._refused[code] += 1
            self._refused_total[code] += 1
            n = self._refused_total[code]
        if n <= 20 or n % 1000 == 0:
            log.warning("zenoh server: refused a put under %r: %s (%d so far)", sender, code, n)

    def _on_sample(self, sample) -> None:  # zenoh thread
        """Cheap checks first, before the payload is copied into Python: the message code (with
        credentials), the size, the sender's budget (the server's gate); then the inbox."""
        self._n_samples += 1
        try:
            sender = str(sample.key_expr).rsplit("/", 1)[-1]
            payload = sample.payload
            size = len(payload)
            if size > MAX_MESSAGE_BYTES:
                self._refuse("too_large", sender)
                return
            data = None
            gate = self._gate
            if self._macs is not None:
                if gate is not None and not self._affordable(sender, size):
                    gate(sender, size)  # over budget before anything is copied: counted, dropped
                    return
                key = self._macs.get(sender)
                att = sample.attachment
                data = payload.to_bytes()
                if key is None or not auth.verify(key, data, None if att is None else att.to_bytes()):
                    self._refuse("forbidden", sender)
                    return
            if gate is not None and not gate(sender, size):
                return  # over its budget: dropped and counted by the gate
            if data is None:
                data = payload.to_bytes()
            self._inbox.put(Envelope(sender, data, admitted=gate is not None, received=time.monotonic()))
        except Exception:  # noqa: BLE001 - never raise into zenoh
            log.exception("zenoh server: bad sample")

    def set_gate(
        self, fn: Callable[[str, int], bool], affordable: Callable[[str, int], bool] | None = None
    ) -> None:
        """``fn`` charges and admits; ``affordable`` (optional) only asks, before the message code is
        checked (so a put under robot R's key that R could not afford is dropped uncopied, and a
        spoofer never spends R's tokens)."""
        self._gate = fn
        self._affordable = affordable or (lambda sender, size: True)

    def take_refused(self) -> Counter:
        with self._refused_lock:
            out, self._refused = self._refused, Counter()
        return out

    def received(self) -> int:
        """Puts that reached the server's subscriber so far (each robot's and every other peer's)."""
        return self._n_samples

    def _on_query(self, query) -> None:  # zenoh thread
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            fn = self._handler
            if fn is None:
                query.reply_err(b"server not ready")
                return
            query.reply(f"{self.prefix}/query/map", fn(payload))
        except Exception:  # noqa: BLE001
            log.exception("zenoh server: query failed")

    def _usable(self) -> None:
        if self._closed:
            raise TransportError("zenoh server endpoint is closed")
        self._owner.check("zenoh server endpoint")

    def receive(self, timeout: float = 0.0, max_messages: int | None = None) -> list[Envelope]:
        self._usable()
        return self._inbox.take(timeout, max_messages)

    def _pub(self, robot_id: str):
        with self._lock:
            pub = self._pubs.pop(robot_id, None)
            if pub is None:
                if len(self._pubs) >= MAX_REPLY_PUBLISHERS:  # senders with ever new ids: drop the oldest
                    self._owner.forget(self._pubs.pop(next(iter(self._pubs))))
                pub = self._owner.publisher(f"{self.prefix}/down/{robot_id}")
            self._pubs[robot_id] = pub  # most recently used last
            return pub

    def send(self, robot_id: str, data: bytes) -> None:
        self._usable()
        if not NAME_RE.match(robot_id):
            log.debug("zenoh server: not replying to bad address %r", robot_id)
            return
        self._pub(robot_id).put(data)

    def publish(self, data: bytes) -> None:
        self._usable()
        self._map_pub.put(data)

    def set_query_handler(self, fn: QueryHandler) -> None:
        self._handler = fn

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._owner.close()


class ZenohClientEndpoint(ClientEndpoint):
    """Robot side: connects to the server's endpoint(s)."""

    def __init__(
        self,
        robot_id: str,
        connect: Sequence[str],
        listen: Sequence[str] = (),
        prefix: str = DEFAULT_PREFIX,
        wait_for_server_s: float = 0.0,
        credentials: Credentials | None = None,
    ) -> None:
        if not isinstance(robot_id, str) or not NAME_RE.match(robot_id):
            raise TransportError(f"robot id {robot_id!r} cannot be used in a key expression")
        if not connect and not listen:
            raise TransportError("a robot endpoint needs the server's address to connect to")
        self.robot_id = robot_id
        self.prefix = _check_prefix(prefix)
        setup = None
        if credentials is not None:
            auth.check_tls_endpoints(list(connect), credentials)
            setup = partial(auth.apply_client, creds=credentials, robot_id=robot_id)
        self._owner = _OwnedSession(listen, connect, setup)
        self.session = self._owner.session
        self._inbox = _Inbox()
        self._closed = False
        #: the key this robot signs its messages with (credentials only; see coopsim.server.auth)
        self._mac = None if credentials is None else auth.mac_key(robot_id, credentials.users[robot_id])
        self._pub = self._owner.publisher(f"{prefix}/up/{robot_id}")
        self._owner.subscriber(f"{prefix}/down/{robot_id}", self._on_sample)
        self._owner.subscriber(f"{prefix}/map", self._on_sample)
        if wait_for_server_s > 0:
            self.wait_for_server(wait_for_server_s)

    def _on_sample(self, sample) -> None:  # zenoh thread
        try:
            self._inbox.put(sample.payload.to_bytes())
        except Exception:  # noqa: BLE001
            log.exception("zenoh client: bad sample")

    def _usable(self) -> None:
        if self._closed:
            raise TransportError(f"endpoint of {self.robot_id} is closed")
        self._owner.check(f"zenoh endpoint of {self.robot_id}")

    def server_matched(self) -> bool:
        """Is a subscriber (the server) currently reachable for our publications?"""
        try:
            return bool(self._pub.matching_status.matching)
        except Exception:  # noqa: BLE001
            return False

    def wait_for_server(self, timeout: float) -> bool:
        """Wait up to ``timeout`` s until the server is reachable; True if it is."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.server_matched():
                return True
            time.sleep(0.02)
        return self.server_matched()

    def attachment(self, data: bytes) -> bytes | None:
        """The message code this robot attaches to ``data`` (None without credentials)."""
        return None if self._mac is None else auth.sign(self._mac, data)

    def send(self, data: bytes) -> None:
        self._usable()
        if self._mac is None:
            self._pub.put(data)
        else:
            self._pub.put(data, attachment=auth.sign(self._mac, data))

    def receive(self, timeout: float = 0.0) -> list[bytes]:
        self._usable()
        return self._inbox.take(timeout, None)

    def query(self, data: bytes, timeout: float = 1.0) -> bytes | None:
        self._usable()
        try:
            replies = self.session.get(f"{self.prefix}/query/map", payload=data, timeout=timeout)
            for reply in replies:
                if reply.ok is not None:
                    return reply.ok.payload.to_bytes()
        except Exception as exc:  # noqa: BLE001 - a failed query is "no answer"
            log.debug("zenoh client %s: map query failed: %s", self.robot_id, exc)
        return None

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._owner.close()
