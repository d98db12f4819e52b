"""The mapping server as its own process (`coopsim serve`) over the Zenoh transport on loopback.

Every test talks to a real ``coopsim serve`` subprocess on a free port; robots are clients in this
process. Covered: SIGKILL of the server mid-stream and a restart on the same db lose no acknowledged
observation and store every observation exactly once; malformed messages get errors while the server
keeps serving; 30 % loss over the network; a late joiner gets the current map at once; exit status 2
on bad arguments; clean shutdown on SIGTERM.
"""

import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
from test_server import AIR, GROUND, NAMES, _malformed_cases, _rows

from coopsim.cli import main
from coopsim.server import LossyClientEndpoint, RobotClient, Store, TransportError, connect
from coopsim.server import messages as M
from coopsim.server.transport import ClientEndpoint

pytest.importorskip("zenoh")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _serve(address, db, log_path, *extra):
    cmd = [sys.executable, "-m", "coopsim.cli", "serve", "--insecure", "--listen", address, "--db", str(db)]
    cmd += ["--feature-names", ",".join(NAMES), "--stats-every", "0", *extra]
    log = open(log_path, "ab")
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
    log.close()
    return proc


def _stop(proc, sig=signal.SIGTERM, timeout=10.0) -> int:
    if proc.poll() is None:
        proc.send_signal(sig)
    return proc.wait(timeout)


class Recorder(ClientEndpoint):
    """Passes everything through and remembers every seq the server acknowledged."""

    def __init__(self, inner):
        self.inner, self.robot_id = inner, inner.robot_id
        self.acked: set[int] = set()
        self.errors: list[M.Error] = []

    def send(self, data):
        self.inner.send(data)

    def receive(self, timeout=0.0):
        out = self.inner.receive(timeout)
        for data in out:
            msg = M.decode(data)
            if isinstance(msg, M.Ack):
                self.acked.update(msg.seqs)
            elif isinstance(msg, M.Error):
                self.errors.append(msg)
        return out

    def query(self, data, timeout=1.0):
        return self.inner.query(data, timeout)

    def close(self):
        self.inner.close()


@pytest.fixture
def server(tmp_path):
    """A running `coopsim serve` (first map after 60 observations, then every 200)."""
    address = f"tcp/127.0.0.1:{_free_port()}"
    args = ("--min-observations", "60", "--map-every", "200", "--map-period", "1e9")
    proc = _serve(address, tmp_path / "s.db", tmp_path / "serve.log", *args)
    yield address, proc, tmp_path / "s.db"
    _stop(proc, signal.SIGKILL)


def _wait(cond, timeout, step=None):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if step is not None:
            step()
        if cond():
            return True
        time.sleep(0.005)
    return cond()


def _ready(endpoint, timeout=20.0):
    """Wait until the server answers this endpoint (both directions matched): map requests are
    resent every 0.3 s until one answer arrives (a reply to a subscriber the server has not seen yet
    is lost, as the protocol expects)."""
    assert endpoint.wait_for_server(timeout)
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        endpoint.send(M.encode(M.MapRequest(endpoint.robot_id)))
        if endpoint.receive(0.3):
            while endpoint.receive(0.05):  # drain duplicate answers
                pass
            return
    raise AssertionError(f"{endpoint.robot_id}: no answer from the server")


@pytest.fixture
def procs():
    """Server processes a test starts; whatever is left running is killed at the end."""
    started: list[subprocess.Popen] = []
    yield started
    for p in started:
        _stop(p, signal.SIGKILL)


def test_sigkill_mid_stream_and_restart_lose_no_acked_observation(tmp_path, procs):
    address = f"tcp/127.0.0.1:{_free_port()}"
    db = tmp_path / "s.db"
    proc = _serve(address, db, tmp_path / "serve.log", "--min-observations", "1000000")
    procs.append(proc)
    spec = {"atrvjr_0": ("atrv_jr", GROUND), "blimp_0": ("blimp", AIR)}
    ends = {rid: Recorder(connect(address, rid)) for rid in spec}
    clients = [
        RobotClient(ends[rid], rid, kind, names, resend_after_s=0.3, max_batch=8)
        for rid, (kind, names) in spec.items()
    ]
    assert all(e.inner.wait_for_server(20) for e in ends.values()), "server did not come up"
    rng = np.random.default_rng(0)
    produced = {rid: 0 for rid in spec}
    tick = 0

    def produce():
        nonlocal tick
        tick += 1
        for c in clients:
            c.add_observation(0.125 * tick, _rows(rng, 1, c.feature_names, start=tick)[0], heading=0.5)
            produced[c.robot_id] += 1

    def step():
        for c in clients:
            c.step()

    def total_acked():
        return sum(len(e.acked) for e in ends.values())

    # stream until 300 observations are acked, then kill the server while others are in flight
    assert _wait(lambda: total_acked() >= 300, 20, lambda: (produce(), step()))
    produce()
    step()
    in_flight = sum(c.unacked for c in clients)
    assert in_flight > 0
    proc.send_signal(signal.SIGKILL)
    assert proc.wait(10) == -signal.SIGKILL
    # acks the server sent just before dying may still be on their way: let them arrive
    end = time.monotonic() + 0.5
    while time.monotonic() < end:
        step()
        time.sleep(0.01)
    acked_before = {rid: set(e.acked) for rid, e in ends.items()}

    # every acknowledged observation is in the db the killed server left behind
    store = Store(db, NAMES)
    for rid, acked in acked_before.items():
        assert acked <= set(store.seqs_of(rid)), rid
    store.close()

    # robots keep producing while the server is down (nothing acked), then it restarts on the same db
    for _ in range(40):
        produce()
        step()
        time.sleep(0.005)
    assert all(e.acked == acked_before[rid] for rid, e in ends.items())
    proc = _serve(address, db, tmp_path / "serve.log", "--min-observations", "1000000")
    procs.append(proc)
    for _ in range(60):
        produce()
        step()
        time.sleep(0.005)
    assert _wait(lambda: all(c.unacked == 0 for c in clients), 30, step), [c.unacked for c in clients]
    assert _stop(proc) == 0

    store = Store(db, NAMES)
    for c in clients:
        assert store.seqs_of(c.robot_id) == list(range(produced[c.robot_id]))  # all, exactly once
        assert ends[c.robot_id].acked == set(range(produced[c.robot_id]))
        assert c.stats.hellos == 1  # the restarted server remembered the robots
    assert store.count_observations() == sum(produced.values())
    store.close()
    log = (tmp_path / "serve.log").read_text()
    assert "resumed from" in log and "stopped:" in log
    for c in clients:
        c.close()


def test_malformed_messages_over_the_network_get_errors_and_serving_continues(server):
    address, proc, _ = server
    senders = {"atrvjr_0", "ghost_0", "blimp_0"}
    ends = {rid: connect(address, rid) for rid in senders}
    for e in ends.values():
        _ready(e)
    good = RobotClient(ends["atrvjr_0"], "atrvjr_0", "atrv_jr", GROUND, resend_after_s=0.3)
    rng = np.random.default_rng(1)
    for i, x in enumerate(_rows(rng, 10, GROUND)):
        good.add_observation(0.125 * i, x)
    assert _wait(lambda: good.unacked == 0, 10, good.step)
    # a stored observation at t=10 (seq 20), as in the in-process case list
    ends["atrvjr_0"].send(
        M.encode(M.make_batch("atrvjr_0", "atrv_jr", GROUND, [20], [10.0], np.zeros((1, 4))))
    )
    assert _wait(lambda: any(isinstance(M.decode(d), M.Ack) for d in ends["atrvjr_0"].receive(0.1)), 10)
    kinds = set()
    for name, data, sender, code in _malformed_cases():
        ends[sender].send(data)
        got = []
        assert _wait(lambda: got.extend(ends[sender].receive(0.05)) or got, 10), name  # noqa: B023
        err = M.decode(got[0])
        assert isinstance(err, M.Error) and err.code == code, (name, err)
        kinds.add(code)
    assert len(kinds) >= 12
    # fuzz: 100 randomly mutated batches, each answered (an Error, or an Ack if the mutation left it valid)
    fz = connect(address, "fuzz_0")
    _ready(fz)
    fz.send(M.encode(M.Hello("fuzz_0", "atrv_jr", GROUND)))
    assert _wait(lambda: any(isinstance(M.decode(d), M.Welcome) for d in fz.receive(0.05)), 10)
    frng = np.random.default_rng(9)
    for k in range(100):
        raw = bytearray(
            M.encode(M.make_batch("fuzz_0", "atrv_jr", GROUND, [k], [float(k)], np.zeros((1, 4))))
        )
        for _ in range(int(frng.integers(1, 4))):
            raw[int(frng.integers(len(raw)))] = int(frng.integers(256))
        fz.send(bytes(raw))
    replies = []
    assert _wait(lambda: replies.extend(fz.receive(0.05)) or len(replies) >= 100, 30), len(replies)
    assert all(isinstance(M.decode(r), M.Ack | M.Error) for r in replies)
    fz.close()
    # still serving: new observations are acked and the process is alive
    for i, x in enumerate(_rows(rng, 5, GROUND)):
        good.add_observation(100.0 + i, x)
    assert _wait(lambda: good.unacked == 0, 10, good.step)
    assert proc.poll() is None
    for e in ends.values():
        e.close()


def test_thirty_percent_loss_over_the_network_loses_nothing(server):
    address, _, _ = server
    spec = {"atrvjr_1": ("atrv_jr", GROUND), "blimp_1": ("blimp", AIR)}
    clients, lossy = [], {}
    for k, (rid, (kind, names)) in enumerate(spec.items()):
        inner = connect(address, rid)
        assert inner.wait_for_server(20)
        lossy[rid] = LossyClientEndpoint(inner, np.random.default_rng(20 + k), loss=0.3, duplicate=0.1)
        clients.append(RobotClient(lossy[rid], rid, kind, names, resend_after_s=0.3, max_batch=16))
    rng = np.random.default_rng(2)
    n = 300
    for i in range(n):
        for c in clients:
            c.add_observation(0.125 * i, _rows(rng, 1, c.feature_names, start=i)[0])
        if i % 10 == 0:
            for c in clients:
                c.step()
    assert _wait(
        lambda: all(c.unacked == 0 for c in clients), 60, lambda: [c.step(timeout=0.01) for c in clients]
    )
    for c in clients:
        assert c.stats.acked == n and c.stats.rejected == 0
        st = lossy[c.robot_id].stats
        # the loss was applied: at least 3 sigma below the binomial mean (the client resends little,
        # its timeout following the round trip, so a batch count of ~60 is enough here)
        n_out = st["sent"]
        assert st["dropped_out"] >= 0.3 * n_out - 3 * (0.21 * n_out) ** 0.5 and st["dropped_in"] > 0
    # counted in the server's store: every observation once
    store = Store(server[2], NAMES)
    for c in clients:
        assert store.seqs_of(c.robot_id) == list(range(n)), c.robot_id
    store.close()
    for c in clients:
        c.close()


def test_late_joiner_gets_the_current_map_at_once(server):
    address, _, _ = server
    mapper = RobotClient(connect(address, "atrvjr_2"), "atrvjr_2", "atrv_jr", GROUND, resend_after_s=0.5)
    assert mapper.endpoint.wait_for_server(20)
    rng = np.random.default_rng(3)
    for i, x in enumerate(_rows(rng, 240, GROUND)):
        mapper.add_observation(0.125 * i, x)
    assert _wait(
        lambda: mapper.unacked == 0 and mapper.map_version >= 0, 60, lambda: mapper.step(timeout=0.01)
    )
    version = mapper.map_version
    # the joiner says hello: Welcome and the current map come back together, without a new map update
    late = RobotClient(connect(address, "blimp_2"), "blimp_2", "blimp", AIR)
    assert late.endpoint.wait_for_server(20)
    t0 = time.monotonic()
    assert _wait(lambda: late.map_version >= 0, 5, lambda: late.step(timeout=0.01))
    assert time.monotonic() - t0 < 3.0
    assert late.welcomed and late.map_version >= version and late.map.n_states >= 1
    # and through the queryable (Zenoh get), answered at once
    other = RobotClient(connect(address, "blimp_3"), "blimp_3", "blimp", AIR)
    assert other.endpoint.wait_for_server(20)
    t0 = time.monotonic()
    assert other.fetch_map(timeout=5.0)
    assert time.monotonic() - t0 < 3.0 and other.map_version >= version
    for c in (mapper, late, other):
        c.close()


@pytest.mark.parametrize(
    "args, message",
    [
        (["--listen", "nonsense", "--db", "{tmp}/a.db", "--feature-names", "a,b"], "bad network address"),
        (["--listen", "tcp/127.0.0.1:70000", "--db", "{tmp}/a.db", "--feature-names", "a"], "bad network"),
        (
            ["--listen", "tcp/127.0.0.1:{port}", "--db", "{tmp}/no/a.db", "--feature-names", "a"],
            "does not exist",
        ),
        (["--listen", "tcp/127.0.0.1:{port}", "--db", "{tmp}/new.db"], "no feature names"),
        (["--listen", "tcp/127.0.0.1:{port}", "--db", "{tmp}/junk.db", "--feature-names", "a"], "junk.db"),
        (["--listen", "tcp/127.0.0.1:{port}", "--db", "{tmp}", "--feature-names", "a"], "is a folder"),
    ],
)
def test_serve_bad_arguments_exit_2(tmp_path, args, message, capsys):
    (tmp_path / "junk.db").write_bytes(b"not a database at all" * 50)
    argv = [a.format(tmp=tmp_path, port=_free_port()) for a in args]
    assert main(["serve", "--insecure", *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_serve_port_in_use_exits_2(tmp_path):
    """As a process: the exit status is 2 and the message names the address."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        r = subprocess.run(
            [sys.executable, "-m", "coopsim.cli", "serve", "--insecure", "--listen", f"tcp/127.0.0.1:{port}"]
            + ["--db", str(tmp_path / "x.db"), "--feature-names", "a"],
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert r.returncode == 2 and "Address already in use" in r.stderr and f":{port}" in r.stderr, r.stderr


def test_endpoint_refuses_use_after_fork(server):
    address, _, _ = server
    ep = connect(address, "forked_0")
    pid = os.fork()
    if pid == 0:  # child: the parent's session must not be used here
        try:
            ep.send(b"x")
            os._exit(1)
        except TransportError:
            os._exit(0)
        except BaseException:
            os._exit(2)
    _, status = os.waitpid(pid, 0)
    assert os.WEXITSTATUS(status) == 0
    ep.close()


def test_reply_publishers_are_bounded(monkeypatch):
    """A flood of senders with new ids cannot grow the server's reply publishers without bound."""
    from coopsim.server import listen
    from coopsim.server import zenoh_transport as Z

    monkeypatch.setattr(Z, "MAX_REPLY_PUBLISHERS", 4)
    address = f"tcp/127.0.0.1:{_free_port()}"
    srv = listen(address)
    ends = [connect(address, f"r{k}") for k in range(6)]
    assert all(e.wait_for_server(20) for e in ends)
    for k in range(6):
        srv.send(f"r{k}", b"hi")
    srv.send("r5", b"again")
    assert len(srv._pubs) == 4 and list(srv._pubs)[-1] == "r5"
    assert "r0" not in srv._pubs and "r1" not in srv._pubs  # least recently used went first
    # the kept publisher still delivers once the robot's subscription has reached the server
    assert _wait(lambda: srv._pubs["r5"].matching_status.matching, 10)
    srv.send("r5", b"third")
    got = []
    assert _wait(lambda: got.extend(ends[5].receive(0.05)) or b"third" in got, 10), got
    for e in ends:
        e.close()
    srv.close()
