"""Soak of `coopsim serve` (issue 12): robots x simulated minutes, random SIGKILLs, packet loss and a
hostile peer; checks that no acked observation is lost.

Setup: `coopsim serve --credentials` on a loopback TLS port (a throw-away PKI,
:func:`coopsim.server.auth.write_local_credentials`; ``--insecure`` runs it open), ``--robots`` robots
(half ATRV-Jr, half blimp) in this process, each a :class:`RobotClient` behind a
:class:`LossyClientEndpoint` (``--loss`` both ways) over Zenoh, producing one observation per 0.125 s
of simulated time for ``--sim-minutes`` at ``--ticks-per-s`` ticks per wall second (8 = real time;
resends use wall time). The server is SIGKILLed ``--kills`` times at random ticks and restarted on
the same db after ``--down-s``. A hostile peer (its own process, authenticated as ``hostile_0``)
puts at least ``--hostile-rate`` messages/s during the odd half-minutes of simulated time (on/off
windows, so both latencies are measured in one run under the same machine load): puts under the
other robots' keys (unsigned or with its own message code: refused ``forbidden``) and batches in
their names under its own key (``robot_mismatch``), oversized batches, extreme values (1e300, seq
2^63-1, times 1e12), random bytes, hellos for fake ids and for the real robots with another kind,
and valid one-row batches of its own (pre-encoded, so the hostile process keeps its rate on a loaded
machine). ``--hostile-sink`` makes it flood a second server instead (a control: the same CPU load,
none of the handling); ``--hostile-rate 0`` runs no hostile peer (a control of the windows).

Acks are stamped when they arrive (the loop polls every millisecond between ticks), so a latency is
first send -> arrival of the ack, not rounded up to the next tick. Printed: per robot produced /
acked / stored / acked-but-missing / duplicates; the hostile peer's rate and what the server refused
(``forbidden``, ``robot_mismatch``, other codes, dropped over budget, error replies not sent, puts
that reached it: summed over the server's lives from its statistics lines); the server's mean queue
wait and handling time per sender; the median ack latency without / with the hostile peer over all
acked observations and without the first ``--guard-s`` of each window and ``--kill-guard-s`` after a
kill; CPU seconds per wall second of the server, the hostile peer and the robots in each kind of
window, and the server's by thread (Zenoh's ``rx`` threads run the receive callbacks); RSS; the
machine's load average.

Checks (exit 1 if one fails): every (robot, seq) a robot saw acked is in the db exactly once, and at
the end every observation produced is stored; ``PRAGMA integrity_check`` is ok; the hostile peer put
at least 0.9 x min(1000, ``--hostile-rate``) messages/s; both latency ratios (with / without the
hostile peer) are at most ``--latency-limit``; the server's RSS stays bounded (max over the last
third of the run <= 1.5x the max over the first third + 20 MB, in runs of 10 simulated minutes or
more; and <= 1 GB in any run).

    python benchmarks/soak_server.py --ticks-per-s 8 --down-s 3   # the issue's soak, in real time
    python benchmarks/soak_server.py --sim-minutes 1 --kills 1    # short (what the CI test runs)
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import signal
import socket
import sqlite3
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from coopsim.server import LossyClientEndpoint, RobotClient, connect
from coopsim.server import messages as M
from coopsim.server.auth import load_credentials, write_local_credentials
from coopsim.server.transport import ClientEndpoint

NAMES = ("laser.free_mean", "laser.free_std", "gps.x", "gps.y", "imu.pitch", "down_cam.hue")
KINDS = {"atrv_jr": NAMES[:4], "blimp": NAMES[2:]}
TICK_S = 0.125


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cpu_s(pid: int | None) -> float:
    """User + system CPU seconds of a process so far (its threads included); nan if it is gone."""
    if pid is None:
        return float("nan")
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def _thread_cpu_s(pid: int | None) -> dict[str, float]:
    """CPU seconds per thread name (Zenoh's runtime threads are named, Python's are ``python``)."""
    out: dict[str, float] = {}
    if pid is None:
        return out
    try:
        for task in Path(f"/proc/{pid}/task").iterdir():
            try:
                stat = (task / "stat").read_text()
                name = stat[stat.index("(") + 1 : stat.rindex(")")].rstrip("-0123456789") or "?"
                f = stat.rsplit(")", 1)[1].split()
                out[name] = out.get(name, 0.0) + (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")
            except (OSError, ValueError, IndexError):
                continue
    except OSError:
        pass
    return out


class _CpuBook:
    """CPU seconds per wall second of the server, the hostile peer and this process (the robots),
    booked to the window (hostile on / off) they were spent in."""

    def __init__(self) -> None:
        self.acc = {False: np.zeros(4), True: np.zeros(4)}  # wall, server, hostile, robots
        self.mark: np.ndarray | None = None
        self.threads: dict[bool, dict[str, float]] = {False: {}, True: {}}
        self.thread_mark: dict[str, float] = {}

    def now(self, server_pid: int | None, hostile_pid: int | None) -> np.ndarray:
        return np.array([time.monotonic(), _cpu_s(server_pid), _cpu_s(hostile_pid), time.process_time()])

    def book(self, on: bool, server_pid: int | None, hostile_pid: int | None) -> None:
        """Book what was spent since the last call to window ``on`` (a process that is down: 0)."""
        cur = self.now(server_pid, hostile_pid)
        if self.mark is not None:
            self.acc[on] += np.nan_to_num(cur - self.mark, nan=0.0)
        self.mark = cur
        th = _thread_cpu_s(server_pid)
        for name, v in th.items():
            d = v - self.thread_mark.get(name, 0.0)
            if d > 0:
                self.threads[on][name] = self.threads[on].get(name, 0.0) + d
        self.thread_mark = th

    def rates(self, on: bool) -> tuple[float, float, float]:
        wall, srv, hos, rob = self.acc[on]
        return (srv / wall, hos / wall, rob / wall) if wall > 0 else (float("nan"),) * 3


def _rss_mb(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return float("nan")


def _server_counts(log: Path) -> dict:
    """Error codes, budget drops and queue waits the server logged, summed over its lives (each
    life's last statistics line; a life ends at the next 'listening on')."""
    import ast
    import re

    lives: list[list[str]] = []
    for ln in log.read_text(errors="replace").splitlines():
        if "listening on" in ln:
            lives.append([])
        elif lives and ("server: ingest" in ln or "stopped:" in ln):
            lives[-1].append(ln)
    errors: dict[str, int] = {}
    dropped = unreplied = received = 0
    waits: dict[str, list[float]] = {}
    for life in lives:
        for ln in life:  # waits are per statistics period: every line counts
            for who, n, mean, busy in re.findall(
                r"(\w+): (\d+) msgs, wait mean ([\d.]+) ms max \d+ ms, handling ([\d.]+) ms/msg", ln
            ):
                w = waits.setdefault(who, [0, 0.0, 0.0])
                w[0] += int(n)
                w[1] += int(n) * float(mean) / 1000
                w[2] += int(n) * float(busy) / 1000
        if not life:
            continue
        periodic = [ln for ln in life if "server: ingest" in ln]
        if periodic:
            m = re.search(r"error replies not sent (\d+), transport received (\d+)", periodic[-1])
            if m:
                unreplied += int(m.group(1))
                received += int(m.group(2))
        last = life[-1]
        m = re.search(r"errors (\{.*?\}|none)", last)
        if m and m.group(1) != "none":
            for k, v in ast.literal_eval(m.group(1)).items():
                errors[k] = errors.get(k, 0) + v
        m = re.search(r"dropped (\{.*?\}|none|\d+)", last)
        if m and m.group(1) not in ("none",):
            v = m.group(1)
            dropped += sum(ast.literal_eval(v).values()) if v.startswith("{") else int(v)
    return {
        "errors": errors,
        "dropped": dropped,
        "unreplied": unreplied,
        "received": received,
        "waits": {k: (int(n), ws / n, bs / n) for k, (n, ws, bs) in waits.items() if n},
    }


class _Watch(ClientEndpoint):
    """Between the client and the lossy link: records the wall time each seq was first sent and when
    its ack reached the client (what the robot saw)."""

    def __init__(self, inner: ClientEndpoint) -> None:
        self.inner, self.robot_id = inner, inner.robot_id
        self.first_sent: dict[int, float] = {}
        self.acked: dict[int, float] = {}
        self._held: list[bytes] = []

    def poll(self) -> None:
        """Take what has arrived now and stamp its acks (the soak polls every millisecond between
        ticks, so an ack's time is when it arrived, not the robot's next tick)."""
        out = self.inner.receive(0.0)
        if out:
            now = time.monotonic()
            for data in out:
                if data[:40].find(b'"ack"') >= 0:
                    for s in M.decode(data).seqs:
                        self.acked.setdefault(int(s), now)
            self._held.extend(out)

    def send(self, data: bytes) -> None:
        if data[:40].find(b'"obs"') >= 0:
            now = time.monotonic()
            for s in M.decode(data).seqs:
                self.first_sent.setdefault(int(s), now)
        self.inner.send(data)

    def receive(self, timeout: float = 0.0) -> list[bytes]:
        self.poll()
        out, self._held = self._held, []
        return out

    def query(self, data: bytes, timeout: float = 1.0) -> bytes | None:
        return self.inner.query(data, timeout)

    def close(self) -> None:
        self.inner.close()


class _Signed:
    """A raw publisher whose puts carry the message code of the hostile peer's own credential."""

    def __init__(self, pub, ep) -> None:
        self.pub, self.ep = pub, ep

    def put(self, data: bytes) -> None:
        sign = getattr(self.ep, "attachment", None)  # (the code before message codes had none)
        code = None if sign is None else sign(data)
        if code is None:
            self.pub.put(data)
        else:
            self.pub.put(data, attachment=code)


def _hostile_session(address: str, creds_path: str | None, victims: list[str]):
    """The hostile peer's session and its messages: (endpoint, [(publisher, bytes)], own publisher)."""
    import json

    creds = load_credentials(creds_path) if creds_path else None
    ep = connect(address, "hostile_0", credentials=creds)
    ep.wait_for_server(30)
    sess = ep.session
    # a flooder uses Zenoh's default publishers (DROP under congestion), not the robots' BLOCK ones;
    # what it puts under its own key it signs with its own credential (it is an authenticated peer)
    own = _Signed(sess.declare_publisher("coopsim/up/hostile_0"), ep)
    # puts under the other robots' keys: unsigned, or signed with its own code (refused `forbidden`)
    spoof = {v: sess.declare_publisher(f"coopsim/up/{v}") for v in victims}
    spoof_signed = {v: _Signed(p, ep) for v, p in spoof.items()}
    g = KINDS["atrv_jr"]
    msgs: list[tuple[object, bytes]] = []
    for v in victims:
        kind = "blimp" if v.startswith("atrvjr") else "atrv_jr"
        msgs.append((spoof[v], M.encode(M.Hello(v, kind, KINDS[kind]))))
        fake = M.make_batch(v, "atrv_jr", g, [10**6], [1.0], np.zeros((1, 4)))
        msgs.append((spoof[v], M.encode(fake)))
        msgs.append((spoof_signed[v], M.encode(fake)))
        msgs.append((own, M.encode(fake)))  # body claims the victim, key is ours: robot_mismatch
    wire = M.as_mapping(M.make_batch("hostile_0", "atrv_jr", g, [0], [0.0], np.zeros((1, 4))))
    msgs.append((own, json.dumps({**wire, "features": M.encode_array(np.full((1, 4), 1e300))}).encode()))
    msgs.append((own, json.dumps({**wire, "seqs": M.encode_array(np.array([2**63 - 1]))}).encode()))
    msgs.append((own, json.dumps({**wire, "times": M.encode_array(np.array([1e12]))}).encode()))
    big = M.make_batch("hostile_0", "atrv_jr", g, range(9000), np.arange(9000.0), np.zeros((9000, 4)))
    msgs.append((own, M.encode(big)))  # oversized (9000 rows)
    own.put(M.encode(M.Hello("hostile_0", "atrv_jr", g)))
    return ep, msgs, own


def _batch_template(rng):
    """``fill(seq) -> bytes``: a valid one-row batch of ``hostile_0`` with these random features and
    seq ``seq`` at time ``seq * 0.01`` (the encoding of M.make_batch, with the two arrays swapped in)."""
    import base64
    import struct

    x = rng.normal(size=(1, 4))
    data = M.encode(M.make_batch("hostile_0", "atrv_jr", KINDS["atrv_jr"], [7], [0.07], x))
    s7 = base64.b64encode(struct.pack("<q", 7))
    t7 = base64.b64encode(struct.pack("<d", 0.07))
    assert data.count(s7) == 1 and data.count(t7) == 1
    head, rest = data.split(s7)
    mid, tail = rest.split(t7)

    def fill(seq: int) -> bytes:
        s = base64.b64encode(struct.pack("<q", seq))
        t = base64.b64encode(struct.pack("<d", seq * 0.01))
        return b"".join((head, s, mid, t, tail))

    return fill


def _hostile(
    address: str, creds_path: str | None, victims: list[str], rate: float, on, stop, sent, ready
) -> None:
    """The hostile peer's process: floods while ``on`` is set; reconnects when the server restarts."""
    rng = np.random.default_rng(99)
    # pre-encoded pools, so this process (on a loaded machine) can keep up the rate: valid batches as
    # templates whose seq and time are filled in per message, random byte strings
    valid = [_batch_template(rng) for _ in range(64)]
    noise = [bytes(rng.integers(0, 256, size=int(rng.integers(1, 4000)), dtype=np.uint8)) for _ in range(256)]
    ep, msgs, own = _hostile_session(address, creds_path, victims)
    ready.set()
    seq = n = 0
    lost_since = None
    while not stop.is_set():
        if not ep.server_matched():
            lost_since = lost_since or time.monotonic()
            if time.monotonic() - lost_since > 2.0:  # the server was restarted: a new session
                ep.close()
                ep, msgs, own = _hostile_session(address, creds_path, victims)
                lost_since = None
        else:
            lost_since = None
        if not on.is_set():
            time.sleep(0.01)
            continue
        t0 = time.monotonic()
        for _ in range(int(rate // 20) + 1):
            r = rng.random()
            if r < 0.5:  # valid one-row batches from our own id: the expensive kind (each one stored)
                seq += 1
                own.put(valid[seq % len(valid)](seq))
            elif r < 0.55:
                own.put(noise[int(rng.integers(len(noise)))])
            elif r < 0.6:
                own.put(M.encode(M.Hello(f"fake_{int(rng.integers(10**6))}", "blimp", KINDS["blimp"])))
            else:
                pub, data = msgs[int(rng.integers(len(msgs)))]
                pub.put(data)
            n += 1
        sent.value = n
        time.sleep(max(0.0, 0.05 - (time.monotonic() - t0)))
    ep.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robots", type=int, default=4)
    ap.add_argument("--sim-minutes", type=float, default=30.0)
    ap.add_argument("--kills", type=int, default=3)
    ap.add_argument("--down-s", type=float, default=1.5, help="wall seconds the server stays down")
    ap.add_argument("--loss", type=float, default=0.3)
    ap.add_argument(
        "--hostile-rate",
        type=float,
        default=1500.0,
        help="messages/s the hostile peer sends (0 = no hostile peer: a control of the windows)",
    )
    ap.add_argument("--ticks-per-s", type=float, default=80.0, help="simulation ticks per wall second")
    ap.add_argument("--insecure", action="store_true", help="run the server without credentials")
    ap.add_argument(
        "--peer-rate",
        type=float,
        default=None,
        help="the server's --peer-rate (default: 100 x the speed-up over real time)",
    )
    ap.add_argument(
        "--latency-limit",
        type=float,
        default=2.0,
        help="largest allowed ratio of the median ack latency with / without the hostile peer "
        "(0 = report only: a short run is dominated by the kills)",
    )
    ap.add_argument(
        "--hostile-sink",
        action="store_true",
        help="control run: the hostile peer floods a second `coopsim serve` (same machine, same load) "
        "instead of the robots' server, to tell CPU contention from the server's own handling",
    )
    ap.add_argument(
        "--guard-s",
        type=float,
        default=5.0,
        help="simulated seconds after each switch of the hostile window left out of the second latency "
        "figure (a backlog of one window would otherwise be counted in the next)",
    )
    ap.add_argument(
        "--kill-guard-s",
        type=float,
        default=10.0,
        help="simulated seconds after each SIGKILL left out of the second latency figure",
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--dir", type=Path, default=None, help="keep the db and logs here")
    args = ap.parse_args(argv)

    rng = np.random.default_rng(args.seed)
    work = args.dir or Path(tempfile.mkdtemp(prefix="coopsim_soak_"))
    work.mkdir(parents=True, exist_ok=True)
    db, log = work / "soak.db", work / "serve.log"
    robots = {
        f"{'atrvjr' if k % 2 == 0 else 'blimp'}_{k // 2}": ("atrv_jr" if k % 2 == 0 else "blimp")
        for k in range(args.robots)
    }
    port = _free_port()
    if args.insecure:
        address, auth_args, creds_path = f"tcp/127.0.0.1:{port}", ["--insecure"], None
    else:
        pw = {r: f"pw-{r}-{rng.integers(10**9)}" for r in [*robots, "hostile_0"]}
        server_creds, robot_creds = write_local_credentials(work / "pki", pw)
        address, auth_args, creds_path = (
            f"tls/127.0.0.1:{port}",
            ["--credentials", str(server_creds)],
            str(robot_creds),
        )
    cmd = [sys.executable, "-m", "coopsim.cli", "serve", *auth_args, "--listen", address, "--db", str(db)]
    cmd += ["--feature-names", ",".join(NAMES), "--stats-every", "5", "--min-observations", "60"]
    cmd += ["--map-every", "2000", "--map-period", "60"]
    # the loop runs speedup x faster than real time: so do the robots' message rates, so the server's
    # per-robot budgets (coopsim serve's defaults: 100 tokens/s and 0.2 of its time for an 8 Hz
    # robot) are scaled alike (the time share saturates at 1: no time budget at 5x and more)
    speedup = args.ticks_per_s * TICK_S
    cmd += ["--peer-rate", str(args.peer_rate if args.peer_rate is not None else 100.0 * speedup)]
    cmd += ["--peer-time-share", str(min(1.0, 0.2 * speedup))]

    def start() -> subprocess.Popen:
        with open(log, "ab") as fh:
            return subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT)

    proc = start()
    creds = load_credentials(creds_path) if creds_path else None
    watches: dict[str, _Watch] = {}
    clients: list[RobotClient] = []
    for k, (rid, kind) in enumerate(robots.items()):
        inner = connect(address, rid, credentials=creds)
        lossy = LossyClientEndpoint(inner, np.random.default_rng(args.seed + 10 + k), loss=args.loss)
        watches[rid] = _Watch(lossy)
        clients.append(
            RobotClient(
                watches[rid], rid, kind, KINDS[kind], resend_after_s=0.3, max_batch=64, max_resend_s=3.0
            )
        )
    for c in clients:
        assert c.endpoint.inner.inner.wait_for_server(60), "server did not come up"

    target, sink = address, None
    if args.hostile_sink:
        target = f"{address.split('/')[0]}/127.0.0.1:{_free_port()}"
        sink_cmd = [c if c != address else target for c in cmd]
        sink_cmd[sink_cmd.index(str(db))] = str(work / "sink.db")
        with open(work / "sink.log", "ab") as fh:
            sink = subprocess.Popen(sink_cmd, stdout=fh, stderr=subprocess.STDOUT)
    ctx = mp.get_context("spawn")
    on, stop, ready, sent = ctx.Event(), ctx.Event(), ctx.Event(), ctx.Value("q", 0)
    hostile = None
    if args.hostile_rate > 0:
        hostile = ctx.Process(
            target=_hostile, args=(target, creds_path, list(robots), args.hostile_rate, on, stop, sent, ready)
        )
        hostile.start()
        assert ready.wait(120), "the hostile peer did not start"

    n_ticks = int(args.sim_minutes * 60 / TICK_S)
    kill_at = sorted(
        int(x)
        for x in rng.choice(np.arange(n_ticks // 10, n_ticks * 9 // 10), size=args.kills, replace=False)
    )
    window = int(30 / TICK_S)  # half-minute windows of sim time: hostile on in the odd ones
    rss: list[tuple[float, float]] = []
    t_start = time.monotonic()
    sent_on_s, sent_n0 = 0.0, 0
    places = np.array([[0, 0, 0, 0, 0, 0], [6, 3, 20, 0, 1, 2], [0, 6, 20, 20, -1, -2]], dtype=float)
    tick_of: dict[tuple[str, int], int] = {}
    down_until = None
    kill_ticks: list[int] = []
    cpu = _CpuBook()
    hpid = hostile.pid if hostile is not None else None
    load0 = os.getloadavg()
    cpu.book(False, proc.pid, hpid)
    for tick in range(n_ticks):
        w_on = (tick // window) % 2 == 1
        if w_on != on.is_set():
            cpu.book(not w_on, proc.pid if proc.poll() is None else None, hpid)
        if w_on and not on.is_set():
            on.set()
            t_on, n_on = time.monotonic(), sent.value
        elif not w_on and on.is_set():
            on.clear()
            sent_on_s += time.monotonic() - t_on
            sent_n0 += sent.value - n_on
        if kill_at and tick == kill_at[0]:
            kill_at.pop(0)
            cpu.book(w_on, proc.pid, hpid)
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            down_until = time.monotonic() + args.down_s
            kill_ticks.append(tick)
            print(f"  tick {tick}: server SIGKILLed", flush=True)
        if down_until is not None and time.monotonic() >= down_until:
            proc, down_until = start(), None
            cpu.book(w_on, None, hpid)
            cpu.mark[1] = _cpu_s(proc.pid)  # the new process's CPU counts from here
        place = (tick // 200) % 3
        for c in clients:
            cols = [NAMES.index(n) for n in c.feature_names]
            x = places[place, cols] + rng.normal(scale=0.3, size=len(cols))
            seq = c.add_observation(tick * TICK_S, x, heading=0.1)
            tick_of[(c.robot_id, seq)] = tick
            c.step()
        if tick % 200 == 0 and proc.poll() is None:
            rss.append((time.monotonic() - t_start, _rss_mb(proc.pid)))
        # pace: ticks_per_s simulation ticks per wall second; meanwhile stamp acks as they arrive
        t_next = t_start + (tick + 1) / args.ticks_per_s
        while time.monotonic() < t_next:
            for w in watches.values():
                w.poll()
            time.sleep(0.001)
    cpu.book(on.is_set(), proc.pid if proc.poll() is None else None, hpid)
    load1 = os.getloadavg()
    if on.is_set():
        on.clear()
        sent_on_s += time.monotonic() - t_on
        sent_n0 += sent.value - n_on
    stop.set()
    if hostile is not None:
        hostile.join(30)
    if down_until is not None:
        time.sleep(max(0.0, down_until - time.monotonic()))
        proc = start()
    # drain: every observation acked
    end = time.monotonic() + 120
    while time.monotonic() < end and any(c.unacked for c in clients):
        for c in clients:
            c.step()
        time.sleep(0.01)
    wall = time.monotonic() - t_start
    proc.send_signal(signal.SIGTERM)
    code = proc.wait(60)
    if sink is not None:
        sink.send_signal(signal.SIGTERM)
        sink.wait(60)

    ok = True
    con = sqlite3.connect(db)
    integrity = con.execute("PRAGMA integrity_check").fetchone()[0]
    print(
        f"soak: {len(robots)} robots x {args.sim_minutes:g} simulated min ({n_ticks} ticks), "
        f"{args.kills} SIGKILLs, loss {args.loss:.0%}, {'insecure' if args.insecure else 'TLS + ACL'}"
        f"{'; hostile floods a second server (control)' if args.hostile_sink else ''}; "
        f"wall {wall:.0f} s; server exit {code}"
    )
    lat_on, lat_off = [], []  # every acked observation, by the window it was produced in
    clean_on, clean_off = [], []  # without the guard ticks after a window switch or a kill
    guard = int(args.guard_s / TICK_S)
    kill_guard = int(args.kill_guard_s / TICK_S)

    def guarded(tick: int) -> bool:
        if tick % window < guard:
            return True
        return any(0 <= tick - k < kill_guard for k in kill_ticks)

    for c in clients:
        w = watches[c.robot_id]
        stored = [
            r[0]
            for r in con.execute("SELECT seq FROM observations WHERE robot_id=? ORDER BY seq", (c.robot_id,))
        ]
        dup = len(stored) - len(set(stored))
        missing = set(w.acked) - set(stored)
        produced = c.next_seq
        print(
            f"  {c.robot_id}: produced {produced}, acked {len(w.acked)}, stored {len(stored)}, "
            f"acked-but-missing {len(missing)}, duplicates {dup}, unacked at end {c.unacked}, "
            f"dropped {c.stats.dropped}"
        )
        ok &= not missing and dup == 0 and stored == list(range(produced)) and c.unacked == 0
        for s, t_ack in w.acked.items():
            t0 = w.first_sent.get(s)
            if t0 is None:
                continue
            tick = tick_of.get((c.robot_id, s), 0)
            on_w = (tick // window) % 2 == 1
            (lat_on if on_w else lat_off).append(t_ack - t0)
            if not guarded(tick):
                (clean_on if on_w else clean_off).append(t_ack - t0)
    hostile_rows = con.execute("SELECT COUNT(*) FROM observations WHERE robot_id='hostile_0'").fetchone()[0]
    con.close()
    med_on, med_off = statistics.median(lat_on), statistics.median(lat_off)
    ratio_all = med_on / med_off
    c_on, c_off = statistics.median(clean_on), statistics.median(clean_off)
    ratio = c_on / c_off
    rate = sent_n0 / sent_on_s if sent_on_s > 0 else 0.0
    refused = _server_counts(log)
    other = {k: v for k, v in refused["errors"].items() if k not in ("forbidden", "robot_mismatch")}
    print(
        f"  hostile peer: {sent.value} messages, {rate:.0f} msg/s while active; "
        f"{hostile_rows} of its rows stored"
    )
    print(
        "  refused/dropped by the server (summed over its lives; a SIGKILLed life's last <= 5 s are "
        f"not logged): forbidden {refused['errors'].get('forbidden', 0)}, "
        f"robot_mismatch {refused['errors'].get('robot_mismatch', 0)}, "
        f"other error codes {other}, "
        f"dropped over budget {refused['dropped']}; error replies not sent {refused['unreplied']}; "
        f"puts that reached the server (all peers, until its last statistics line) {refused['received']}"
    )
    for who, (n, wait, busy) in sorted(refused["waits"].items()):
        print(
            f"  server queue wait of {who}: {n} msgs, mean {1000 * wait:.2f} ms, "
            f"handling {1000 * busy:.2f} ms/msg"
        )
    print(
        f"  legit ack latency median (all acked): {1000 * med_off:.1f} ms without the hostile peer "
        f"({len(lat_off)}), {1000 * med_on:.1f} ms with it ({len(lat_on)}): ratio {ratio_all:.2f}"
    )
    print(
        f"  legit ack latency median (without the first {args.guard_s:g} s of each window and "
        f"{args.kill_guard_s:g} s after a kill): {1000 * c_off:.1f} ms without ({len(clean_off)}), "
        f"{1000 * c_on:.1f} ms with ({len(clean_on)}): ratio {ratio:.2f} (limit {args.latency_limit:g})"
    )
    (s_off, h_off, r_off), (s_on, h_on, r_on) = cpu.rates(False), cpu.rates(True)
    print(
        f"  CPU s per wall s without / with the hostile peer: server {s_off:.2f} / {s_on:.2f}, "
        f"hostile peer {h_off:.2f} / {h_on:.2f}, robots (this process) {r_off:.2f} / {r_on:.2f}; "
        f"machine load average {load0[0]:.1f} at the start, {load1[0]:.1f} at the end (2 cores here)"
    )
    for on_w in (False, True):
        wall = cpu.acc[on_w][0]
        top = sorted(cpu.threads[on_w].items(), key=lambda kv: -kv[1])[:6]
        print(
            f"  server CPU by thread {'with' if on_w else 'without'} the hostile peer (s per wall s): "
            + ", ".join(f"{k} {v / wall:.3f}" for k, v in top)
        )
    third = max(1, len(rss) // 3)
    first, last = max(r for _, r in rss[:third]), max(r for _, r in rss[-third:])
    print(
        f"  server RSS: max {max(r for _, r in rss):.0f} MB; first third max {first:.0f} MB, "
        f"last third {last:.0f} MB"
    )
    print(f"  PRAGMA integrity_check: {integrity}")
    ok &= integrity == "ok" and (hostile is None or rate >= min(1000.0, args.hostile_rate) * 0.9)
    ok &= args.latency_limit <= 0 or (ratio <= args.latency_limit and ratio_all <= args.latency_limit)
    # growth over the run (long runs; a short one is still warming up when the hostile peer starts),
    # and an absolute cap either way
    ok &= (last <= 1.5 * first + 20 or args.sim_minutes < 10) and max(r for _, r in rss) <= 1024
    dropped = [ln for ln in log.read_text().splitlines() if "stopped:" in ln]
    if dropped:
        print("  " + dropped[-1][:400])
    print("soak: OK" if ok else "soak: FAILED")
    print(f"  (files in {work})")
    return 0 if ok else 1


if __name__ == "__main__":
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    sys.exit(main())
