"""``coopsim serve``: run the mapping server as its own process over the network (Zenoh) transport.

Robots and server authenticate with ``--credentials FILE`` (TLS certificate of the server, robot
passwords, a per-robot access-control list; :mod:`coopsim.server.auth`); ``--insecure`` keeps the open
mode for local work, with a warning. One of the two is required.

Exit codes: 0 after a clean shutdown (SIGINT or SIGTERM), 2 on a user error (bad address, unwritable
or foreign database, no feature names, bad credentials) and when the store fails while serving (disk
full, db deleted, replaced or read-only: nothing unstored was acked), 1 on an unexpected failure.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import threading
from pathlib import Path

from coopsim.errors import CoopsimError

log = logging.getLogger("coopsim.serve")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "serve",
        help="run the mapping server (Zenoh network transport, SQLite store)",
        description=(
            "Run the mapping server in this process: robots connect over Zenoh (peer mode, no router) "
            "to --listen; observations and maps are stored in --db, so a restart resumes where it "
            "stopped. The feature space comes from --features / --feature-names / --scenario, from "
            "--map, or from an existing --db."
        ),
    )
    p.add_argument(
        "--listen",
        action="append",
        required=True,
        metavar="ADDRESS",
        help="Zenoh endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    p.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ADDRESS",
        help="also connect to this peer endpoint (repeatable)",
    )
    p.add_argument("--db", required=True, metavar="FILE", help="SQLite store (created if missing)")
    p.add_argument(
        "--features", metavar="FILE", help="global feature names: a JSON list or one name per line"
    )
    p.add_argument("--feature-names", metavar="A,B,...", help="global feature names, comma separated")
    p.add_argument(
        "--scenario",
        metavar="FILE",
        help="global feature names of this scenario's robot kinds (what `coopsim run` uses)",
    )
    p.add_argument("--map", metavar="FILE", help="warm start from this map file (if the db has no map)")
    p.add_argument("--prefix", default="coopsim", help="Zenoh key prefix (default: coopsim)")
    auth = p.add_mutually_exclusive_group()
    auth.add_argument(
        "--credentials",
        metavar="FILE",
        help="TOML naming the server's TLS certificate and key and the robots' users file "
        "(robot_id:password lines); listen on tls/HOST:PORT (docs/protocol.md, identity and access)",
    )
    auth.add_argument(
        "--insecure",
        action="store_true",
        help="no authentication: anyone who reaches the port may speak for any robot (local work only)",
    )
    p.add_argument(
        "--peer-rate",
        type=float,
        default=100.0,
        metavar="N",
        help="tokens per second a robot may spend (a message costs one per started 4 KiB; burst 10 s; "
        "default 100, 0 = no limit)",
    )
    p.add_argument(
        "--peer-time-share",
        type=float,
        default=0.2,
        metavar="F",
        help="share of the server's handling time one robot may use (default 0.2; 0 = no budget)",
    )
    p.add_argument(
        "--max-robots", type=int, default=256, metavar="N", help="robots registered at most (default 256)"
    )
    p.add_argument(
        "--map-period",
        type=float,
        default=5.0,
        metavar="S",
        help="sim seconds between map updates (default 5)",
    )
    p.add_argument(
        "--map-every", type=int, default=400, metavar="N", help="or every N new observations (default 400)"
    )
    p.add_argument(
        "--min-observations",
        type=int,
        default=30,
        metavar="N",
        help="observations before the first map (default 30)",
    )
    p.add_argument(
        "--buffer",
        type=int,
        default=2000,
        metavar="N",
        help="bounded buffer of recent observations for mapping (default 2000)",
    )
    p.add_argument(
        "--synchronous",
        choices=("FULL", "NORMAL"),
        default="FULL",
        help="SQLite synchronous mode (default FULL)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the map builder")
    p.add_argument(
        "--blas-threads",
        type=int,
        metavar="N",
        help="BLAS threads for the map fit (default: $OPENBLAS_NUM_THREADS, else 1; the EM's matrices "
        "are small, and threaded BLAS next to the transport threads slowed the fit 5-10x here)",
    )
    p.add_argument(
        "--stats-every",
        type=float,
        default=10.0,
        metavar="S",
        help="log ingest statistics every S wall seconds (default 10, 0 = only at shutdown)",
    )
    p.set_defaults(func=run)


def _feature_names(args: argparse.Namespace, initial_map: object | None) -> tuple[str, ...]:
    from coopsim.server.store import Store

    given = [
        o
        for o, v in (
            ("--features", args.features),
            ("--feature-names", args.feature_names),
            ("--scenario", getattr(args, "scenario", None)),
        )
        if v
    ]
    if len(given) > 1:
        raise CoopsimError(
            f"give one of --features, --feature-names, --scenario, not both {' and '.join(given)}"
        )
    names: tuple[str, ...] | None = None
    if getattr(args, "scenario", None):
        from coopsim.agents.topological import global_feature_names
        from coopsim.scenario import load

        names = global_feature_names(load(args.scenario))
    elif args.features:
        path = Path(args.features)
        try:
            text = path.read_text()
        except OSError as exc:
            raise CoopsimError(f"--features {path}: cannot read ({exc.strerror})") from None
        if text.lstrip().startswith("["):
            try:
                data = json.loads(text)
            except json.JSONDecodeError as exc:
                raise CoopsimError(f"--features {path}: not a JSON list ({exc})") from None
            if not isinstance(data, list) or not all(isinstance(n, str) for n in data):
                raise CoopsimError(f"--features {path}: expected a JSON list of strings")
            names = tuple(data)
        else:
            names = tuple(
                line.strip() for line in text.splitlines() if line.strip() and not line.startswith("#")
            )
    elif args.feature_names:
        names = tuple(n.strip() for n in args.feature_names.split(",") if n.strip())
    elif initial_map is not None:
        names = tuple(initial_map.feature_names)  # type: ignore[attr-defined]
    stored = Store.stored_feature_names(args.db)
    if names is None:
        names = stored
    if not names:
        raise CoopsimError(
            "no feature names: give --features FILE, --feature-names or --scenario "
            f"(the db {args.db} does not exist yet)"
        )
    if len(set(names)) != len(names):
        raise CoopsimError("feature names must be unique")
    return names


_BLAS_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def _limit_blas_threads(n: int | None) -> None:
    """Set the BLAS thread count before numpy is loaded (it reads the environment once, at import)."""
    if n is not None and n < 1:
        raise CoopsimError(f"--blas-threads must be >= 1, got {n}")
    for var in _BLAS_ENV:
        if n is not None:
            os.environ[var] = str(n)
        else:
            os.environ.setdefault(var, os.environ.get("OPENBLAS_NUM_THREADS", "1"))
    if "numpy" in sys.modules:
        log.debug("numpy already loaded: BLAS thread settings may not apply")


def _allocation(args: argparse.Namespace) -> object | None:
    """The victim allocation of ``--scenario``'s ``mission.allocation`` (docs/mission.md, "Large
    teams"); None without a scenario or with ``allocation = "none"``."""
    if not getattr(args, "scenario", None):
        return None
    from coopsim.scenario import load
    from coopsim.server.allocation import AllocationConfig

    return AllocationConfig() if load(args.scenario).mission.allocation == "hungarian" else None


def run(args: argparse.Namespace) -> int:
    _limit_blas_threads(args.blas_threads)
    from coopsim.server.server import MappingServer, ServerConfig
    from coopsim.server.zenoh_transport import ZenohServerEndpoint, parse_address
    from coopsim.topo.map import TopologicalMap

    listen = [e for a in args.listen for e in parse_address(a)]
    connect = [e for a in args.connect for e in parse_address(a)]
    db = Path(args.db)
    if db.exists() and db.is_dir():
        raise CoopsimError(f"--db {db}: is a folder, expected a file")
    from coopsim.server.auth import load_credentials

    if not args.credentials and not args.insecure:
        raise CoopsimError(
            "give --credentials FILE (the server's TLS certificate and the robots' passwords) or "
            "--insecure for open local work (docs/protocol.md, identity and access)"
        )
    credentials = load_credentials(args.credentials) if args.credentials else None
    if credentials is None:
        log.warning(
            "INSECURE: --insecure: no authentication; anyone who can reach %s may speak for any robot, "
            "register fake ones and read the map. Use --credentials for anything but local work.",
            ", ".join(listen),
        )
    initial_map = TopologicalMap.load(args.map) if args.map else None
    names = _feature_names(args, initial_map)
    peer_rate = args.peer_rate
    config = ServerConfig(
        map_period_s=args.map_period,
        map_every=args.map_every,
        min_observations=args.min_observations,
        buffer_size=args.buffer,
        synchronous=args.synchronous,
        random_state=args.seed,
        background_mapping=True,
        peer_rate=peer_rate,
        peer_burst=max(1, int(10 * peer_rate)),
        max_robots=args.max_robots,
        peer_time_share=args.peer_time_share,
        allocation=_allocation(args),
    )
    # open the network endpoint first: a bad or busy address must not leave a new empty db behind
    endpoint = ZenohServerEndpoint(listen, connect, prefix=args.prefix, credentials=credentials)
    created = not db.exists()
    try:
        server = MappingServer(names, config, db_path=db, initial_map=initial_map)
    except BaseException:
        endpoint.close()
        if created:
            for leftover in (db, db.with_name(db.name + "-wal"), db.with_name(db.name + "-shm")):
                leftover.unlink(missing_ok=True)
        raise
    stop = threading.Event()

    def _on_signal(signum: int, _frame: object) -> None:
        log.info("received %s, shutting down", signal.Signals(signum).name)
        stop.set()

    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        log.info(
            "listening on %s (prefix %s), db %s, %d feature dims, %d observations stored, map v%d",
            ", ".join(listen),
            args.prefix,
            db,
            len(names),
            server.store.count_observations(),
            server.map_version,
        )
        server.serve(endpoint, stop.is_set, poll_s=0.05, report_every_s=args.stats_every)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        endpoint.close()
        server.close()
    st = server.stats
    log.info(
        "stopped: %d new observations, %d duplicates, %d map updates, errors %s, dropped %s, "
        "sightings merged %d dropped %d",
        st.observations_new,
        st.observations_duplicate,
        st.map_updates,
        dict(st.errors) or "none",
        dict(st.dropped) or "none",
        st.sightings_merged,
        st.sightings_dropped,
    )
    return 0
