"""Mapping-server speed: ingest throughput over Zenoh vs in-process, ack round trip, map-update latency.

DESIGN.md §10: "server ingest throughput over the network transport; map-update latency". All runs use
the same synthetic observations (``--robots`` robots, half ground with ``--dims-ground`` dims, half
aerial with ``--dims-air``, 3 places) and a file store (``synchronous=FULL``: each acked batch is
fsync'ed; ``NORMAL``: WAL without an fsync per commit), so the only difference between the variants
is the transport:

* **floor**: ``MappingServer.handle`` on pre-encoded batches in a loop (decode + dedup + SQLite commit),
  no transport and no robot client at all;
* **in-process**: ``RobotClient`` -> :class:`InProcessHub` -> ``MappingServer.pump`` in one thread;
* **zenoh**: ``coopsim serve`` as its own process on a loopback port, robots in this process connected
  with :func:`coopsim.server.connect` (peer mode, BLOCK + RELIABLE, application-level acks).

Throughput = observations acked per wall second (mapping off), median of ``--rounds`` alternating
rounds (the fsync time of this virtual disk drifts by 10x with the other load on the machine), and the
CPU time per observation: this process's for the floor and in-process runs, this process's plus the
``coopsim serve`` process's (read from ``/proc/<pid>/stat``, Linux) for zenoh - CPU time does not
count waiting for fsync or for the other load. Ack round trip = one 1-observation batch sent -> its
Ack received. Map-update latency = the robot sends the batch that makes a map update due -> the robot
holds the new map version (mapping on: dynamic EM on the server's buffer). It is split into the
server's map time (from the start of the fit to the map's publication: EM, link learning, encoding;
``ServerStats.last_map_seconds`` in-process, the server's log line for zenoh - the same measure) and
the rest, which is the transport's share (sending, acks, delivery, decoding): so a difference in fit
speed is not reported as transport latency. CPU times are printed beside (in-process also the EM's
own CPU time, ``MapBuilder.update`` in its thread). Prints ratios vs the floor and zenoh/in-process.

    python benchmarks/bench_server.py [--n 3000] [--batch 4 32 256] [--robots 2] [--rounds 3] [--quick]
"""

from __future__ import annotations

import os

# the same BLAS setting as `coopsim serve` (1 thread unless the environment says otherwise), set before
# numpy loads, so the in-process and served map fits are comparable
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, os.environ.get("OPENBLAS_NUM_THREADS", "1"))

import argparse  # noqa: E402
import re  # noqa: E402
import signal  # noqa: E402
import socket  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections.abc import Callable  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

from coopsim.server import InProcessHub, MappingServer, RobotClient, ServerConfig, connect  # noqa: E402
from coopsim.server import messages as M  # noqa: E402


def process_cpu(pid: int) -> float:
    """CPU time (user + system, s) of another process so far, from /proc (Linux)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _names(dims_ground: int, dims_air: int) -> tuple[tuple[str, ...], tuple[str, ...], tuple[str, ...]]:
    ground = tuple(f"laser.f{k}" for k in range(dims_ground - 2)) + ("gps.x", "gps.y")
    air = ("gps.x", "gps.y") + tuple(f"down_cam.f{k}" for k in range(dims_air - 2))
    allnames = ground + tuple(n for n in air if n not in ground)
    return allnames, ground, air


class Workload:
    """Observations of several robots walking through 3 places (blocks of 40 steps)."""

    def __init__(self, n_per_robot: int, robots: int, dims_ground: int, dims_air: int, seed: int = 0) -> None:
        self.names, ground, air = _names(dims_ground, dims_air)
        rng = np.random.default_rng(seed)
        centres = rng.normal(scale=4.0, size=(3, len(self.names)))
        self.robots = []
        for r in range(robots):
            kind, names = ("atrv_jr", ground) if r % 2 == 0 else ("blimp", air)
            rid = f"{'atrvjr' if kind == 'atrv_jr' else 'blimp'}_{r // 2}"
            cols = [self.names.index(n) for n in names]
            place = (np.arange(n_per_robot) // 40) % 3
            X = centres[place][:, cols] + rng.normal(scale=0.3, size=(n_per_robot, len(cols)))
            self.robots.append((rid, kind, names, X))
        self.n_per_robot = n_per_robot

    @property
    def total(self) -> int:
        return self.n_per_robot * len(self.robots)

    def clients(self, endpoint_of, batch: int, resend_after_s: float = 1e9) -> list[RobotClient]:
        return [
            RobotClient(endpoint_of(rid), rid, kind, names, resend_after_s=resend_after_s, max_batch=batch)
            for rid, kind, names, _ in self.robots
        ]

    def fill(self, clients: list[RobotClient], start: int = 0, stop: int | None = None) -> None:
        stop = self.n_per_robot if stop is None else stop
        for c, (_, _, _, X) in zip(clients, self.robots, strict=True):
            for i in range(start, stop):
                c.add_observation(0.125 * i, X[i], heading=0.0)


def _config(mapping: bool, map_every: int = 400, sync: str = "FULL") -> ServerConfig:
    if mapping:
        return ServerConfig(min_observations=60, map_every=map_every, map_period_s=1e9, synchronous=sync)
    return ServerConfig(min_observations=10**9, map_every=10**9, map_period_s=1e9, synchronous=sync)


# ----------------------------------------------------------------------------------------------- floor


def bench_floor(w: Workload, batch: int, db: Path, sync: str) -> tuple[float, float]:
    """(observations / wall s, CPU s / observation)."""
    srv = MappingServer(w.names, _config(False, sync=sync), db_path=db)
    msgs = []
    for rid, kind, names, X in w.robots:
        srv.handle(M.encode(M.Hello(rid, kind, names)), rid)
        for k in range(0, w.n_per_robot, batch):
            idx = np.arange(k, min(k + batch, w.n_per_robot))
            msgs.append((rid, M.encode(M.make_batch(rid, kind, names, idx, 0.125 * idx, X[idx]))))
    order = sorted(range(len(msgs)), key=lambda j: (j % (len(msgs) // len(w.robots) or 1), j))
    t0, c0 = time.perf_counter(), time.process_time()
    for j in order:
        rid, data = msgs[j]
        srv.handle(data, rid)
    dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    assert srv.store.count_observations() == w.total
    srv.close()
    return w.total / dt, cpu / w.total


# ------------------------------------------------------------------------------------------ in-process


def bench_inproc(w: Workload, batch: int, db: Path, sync: str) -> tuple[float, float]:
    hub = InProcessHub()
    srv = MappingServer(w.names, _config(False, sync=sync), db_path=db)
    ep = hub.server_endpoint()
    clients = w.clients(hub.client_endpoint, batch)
    t0, c0 = time.perf_counter(), time.process_time()
    w.fill(clients)
    while any(c.unacked for c in clients):
        for c in clients:
            c.step()
        srv.pump(ep)
    dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    assert srv.store.count_observations() == w.total
    srv.close()
    return w.total / dt, cpu / w.total


def _median_round_trip(c: Any, X: np.ndarray, n: int, until_acked: Callable[[], None]) -> float:
    """Median time (s) from sending one observation to its ack; ``until_acked`` waits for it."""
    times = []
    for i in range(n):
        c.add_observation(0.125 * i, X[i % len(X)])
        t0 = time.perf_counter()
        c.flush()
        until_acked()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def inproc_round_trip(w: Workload, db: Path, n: int = 200) -> float:
    hub = InProcessHub()
    srv = MappingServer(w.names, _config(False), db_path=db)
    ep = hub.server_endpoint()
    (c,) = w.clients(hub.client_endpoint, 1)[:1]
    c.step()
    srv.pump(ep)
    c.step()

    def until_acked() -> None:
        srv.pump(ep)
        c.poll()
        assert c.unacked == 0

    median = _median_round_trip(c, w.robots[0][3], n, until_acked)
    srv.close()
    return median


def inproc_map_latency(w: Workload, db: Path, map_every: int) -> tuple[float, float, float, float]:
    """(latency wall s, CPU s, server map time wall s, EM fit CPU s): send the batch that makes an
    update due -> the robot holds the new map."""
    hub = InProcessHub()
    srv = MappingServer(w.names, _config(True, map_every), db_path=db)
    fit_cpu = [0.0]
    update = srv.builder.update

    def timed_update(*a: Any) -> Any:
        c = time.thread_time()  # the fit may run in the server's mapping thread
        try:
            return update(*a)
        finally:
            fit_cpu[0] += time.thread_time() - c

    srv.builder.update = timed_update
    ep = hub.server_endpoint()
    clients = w.clients(hub.client_endpoint, 10_000)
    half = w.n_per_robot // 2
    w.fill(clients, 0, half)
    while any(c.unacked for c in clients) or clients[0].map_version < 0:
        for c in clients:
            c.step()
        srv.pump(ep)
    v = clients[0].map_version
    w.fill(clients, half, half + map_every)
    fit_cpu[0] = 0.0
    t0, c0 = time.perf_counter(), time.process_time()
    while clients[0].map_version <= v:
        for c in clients:
            c.step()
        srv.pump(ep)
    dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    map_s = srv.stats.last_map_seconds
    srv.close()
    return dt, cpu, map_s, fit_cpu[0]


# ----------------------------------------------------------------------------------------------- zenoh


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class ServeProcess:
    """``coopsim serve`` on a free loopback port with a fresh db."""

    def __init__(
        self, names: tuple[str, ...], db: Path, mapping: bool, map_every: int = 400, sync: str = "FULL"
    ) -> None:
        self.address = f"tcp/127.0.0.1:{_free_port()}"
        self.log = db.with_suffix(".log")
        args = ["--min-observations", "60", "--map-every", str(map_every), "--map-period", "1e9"]
        if not mapping:
            args = ["--min-observations", str(10**9), "--map-every", str(10**9), "--map-period", "1e9"]
        cmd = [
            sys.executable,
            "-m",
            "coopsim.cli",
            "serve",
            "--insecure",
            "--listen",
            self.address,
            "--db",
            str(db),
        ]
        cmd += ["--feature-names", ",".join(names), "--stats-every", "0", "--synchronous", sync, *args]
        with open(self.log, "wb") as f:
            self.proc = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT)

    def fit_seconds(self) -> dict[int, float]:
        """Map version -> seconds the server spent building it (from its log)."""
        found = re.findall(r"map v(\d+): .* \(([0-9.]+) s\)", self.log.read_text())
        return {int(v): float(x) for v, x in found}

    def stop(self) -> None:
        self.proc.send_signal(signal.SIGTERM)
        self.proc.wait(30)


def _zenoh_clients(w: Workload, srv: ServeProcess, batch: int) -> list[RobotClient]:
    clients = w.clients(lambda rid: connect(srv.address, rid), batch)
    for c in clients:
        if not c.endpoint.wait_for_server(30):
            raise RuntimeError(f"server at {srv.address} did not come up (see {srv.log})")
    # hello/welcome before timing
    end = time.monotonic() + 30
    while not all(c.welcomed for c in clients) and time.monotonic() < end:
        for c in clients:
            c.step(timeout=0.01)
    return clients


def bench_zenoh(w: Workload, batch: int, db: Path, sync: str) -> tuple[float, float]:
    srv = ServeProcess(w.names, db, mapping=False, sync=sync)
    clients = _zenoh_clients(w, srv, batch)
    t0, c0, s0 = time.perf_counter(), time.process_time(), process_cpu(srv.proc.pid)
    w.fill(clients)
    for c in clients:
        c.flush()
    while any(c.unacked for c in clients):
        for c in clients:
            c.poll(timeout=0.001)
    dt = time.perf_counter() - t0
    cpu = time.process_time() - c0 + process_cpu(srv.proc.pid) - s0
    resent = sum(c.stats.resent for c in clients)
    for c in clients:
        c.close()
    srv.stop()
    assert resent == 0
    return w.total / dt, cpu / w.total


def zenoh_round_trip(w: Workload, db: Path, n: int = 200) -> float:
    srv = ServeProcess(w.names, db, mapping=False)
    clients = _zenoh_clients(w, srv, 1)
    c = clients[0]

    def until_acked() -> None:
        while c.unacked:
            c.poll(timeout=0.0005)

    median = _median_round_trip(c, w.robots[0][3], n, until_acked)
    for c in clients:
        c.close()
    srv.stop()
    return median


def zenoh_map_latency(w: Workload, db: Path, map_every: int) -> tuple[float, float, float]:
    """(latency wall s, CPU s of both processes, server map time wall s from its log)."""
    srv = ServeProcess(w.names, db, mapping=True, map_every=map_every)
    clients = _zenoh_clients(w, srv, 10_000)
    half = w.n_per_robot // 2
    w.fill(clients, 0, half)
    end = time.monotonic() + 120
    while (any(c.unacked for c in clients) or clients[0].map_version < 0) and time.monotonic() < end:
        for c in clients:
            c.step(timeout=0.01)
    v = clients[0].map_version
    w.fill(clients, half, half + map_every)
    t0, c0, s0 = time.perf_counter(), time.process_time(), process_cpu(srv.proc.pid)
    while clients[0].map_version <= v and time.monotonic() < end:
        clients[0].step(timeout=0.005)  # blocks on the inbox: no busy loop competing with the EM
        for c in clients[1:]:
            c.step()
    dt = time.perf_counter() - t0
    cpu = time.process_time() - c0 + process_cpu(srv.proc.pid) - s0
    got = clients[0].map_version
    for c in clients:
        c.close()
    srv.stop()
    return dt, cpu, srv.fit_seconds().get(got, float("nan"))


# ------------------------------------------------------------------------------------------------ main


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=3000, help="observations per robot (throughput)")
    ap.add_argument("--batch", type=int, nargs="+", default=[4, 32, 256], help="observations per batch")
    ap.add_argument("--robots", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=3, help="alternating rounds per cell (median reported)")
    ap.add_argument("--dims-ground", type=int, default=24)
    ap.add_argument("--dims-air", type=int, default=16)
    ap.add_argument("--map-every", type=int, default=400)
    ap.add_argument(
        "--synchronous", nargs="+", default=["FULL", "NORMAL"], help="SQLite modes for the throughput table"
    )
    ap.add_argument("--quick", action="store_true", help="small sizes (smoke run)")
    args = ap.parse_args()
    if args.quick:
        args.n, args.batch, args.rounds = 600, [16], 1
    w = Workload(args.n, args.robots, args.dims_ground, args.dims_air)
    wl = Workload(max(args.n, 2 * args.map_every + 200), args.robots, args.dims_ground, args.dims_air)
    print(
        f"{w.total} observations from {args.robots} robots ({len(w.names)} global dims), mapping off; "
        "FULL = fsync per acked batch, NORMAL = WAL without fsync per commit (safe against a server crash)"
    )
    with tempfile.TemporaryDirectory() as tmp:
        tmpd = Path(tmp)
        k = iter(range(1000))
        print(
            f"{'sync':>6} {'batch':>6} {'floor obs/s':>12} {'inproc obs/s':>13} {'zenoh obs/s':>12} "
            f"{'inproc/floor':>13} {'zenoh/floor':>12} {'zenoh/inproc':>13}   "
            "CPU us/obs floor / inproc / zenoh "
            "(ratios to floor)"
        )
        for sync in args.synchronous:
            for b in args.batch:
                runs: dict[str, list[tuple[float, float]]] = {"floor": [], "inproc": [], "zenoh": []}
                for _ in range(args.rounds):  # alternate: the disk's fsync time drifts with other load
                    runs["floor"].append(bench_floor(w, b, tmpd / f"{next(k)}.db", sync))
                    runs["inproc"].append(bench_inproc(w, b, tmpd / f"{next(k)}.db", sync))
                    runs["zenoh"].append(bench_zenoh(w, b, tmpd / f"{next(k)}.db", sync))
                fl, ip, zn = (statistics.median(r[0] for r in runs[v]) for v in ("floor", "inproc", "zenoh"))
                cf, ci, cz = (
                    1e6 * statistics.median(r[1] for r in runs[v]) for v in ("floor", "inproc", "zenoh")
                )
                ratios = f"{ip / fl:>13.2f} {zn / fl:>12.2f} {zn / ip:>13.2f}"
                cpu = f"{cf:7.1f} / {ci:7.1f} / {cz:7.1f}  (x{ci / cf:.2f}, x{cz / cf:.2f})"
                print(f"{sync:>6} {b:>6} {fl:>12.0f} {ip:>13.0f} {zn:>12.0f} {ratios}   {cpu}", flush=True)
        rt_i = inproc_round_trip(w, tmpd / f"{next(k)}.db")
        rt_z = zenoh_round_trip(w, tmpd / f"{next(k)}.db")
        print(
            f"ack round trip (1 observation, median): in-process {1e3 * rt_i:.2f} ms, "
            f"zenoh {1e3 * rt_z:.2f} ms (x{rt_z / rt_i:.1f})"
        )
        li, ci, mi, fi = inproc_map_latency(wl, tmpd / f"{next(k)}.db", args.map_every)
        lz, cz, mz = zenoh_map_latency(wl, tmpd / f"{next(k)}.db", args.map_every)
        print(f"map update ({args.map_every} new observations/robot -> robot holds the new map):")
        print(
            f"  in-process: latency {li:.3f} s wall ({ci:.3f} s CPU); server map time {mi:.3f} s "
            f"(EM fit {fi:.3f} s CPU); transport share {li - mi:.3f} s"
        )
        print(
            f"  zenoh:      latency {lz:.3f} s wall ({cz:.3f} s CPU, both processes); server map time "
            f"{mz:.3f} s; transport share {lz - mz:.3f} s"
        )
        print(f"  transport share zenoh - in-process: {(lz - mz) - (li - mi):+.3f} s")


if __name__ == "__main__":
    main()
