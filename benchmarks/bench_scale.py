"""Scale benchmarks (issue 14): team size (env cost per tick) and map size (topological core).

    python benchmarks/bench_scale.py [--only teams|maps] [--teams 1,2,4,8,16,32,64] [--steps 48]
                                     [--states 5000] [--quick] [--kind-rates atrv_jr.camera=1,...]
                                     [--camera-size 80x60] [--physics-hz 120] [--no-baselines]
                                     [--sections]

**Teams.** Scenarios with N robots are built programmatically from ``scenarios/earthquake.toml``:
its robots (an ATRV-Jr and a blimp, with every sensor at its scenario settings and default rates)
are repeated N/2 times each at start points spread over the site (drawn from a seeded generator,
redrawn until the scenario's own checks accept them). The env is stepped with constant actions and
the CPU time per tick (this process, ``time.process_time``; the best of three rounds of ``--steps``
ticks, as the other processes of a shared machine inflate CPU time too) is printed with the real-time factor
(control period / CPU time per tick) and the ratio to the 2-robot team, for the current settings
(render culling of ``coopsim.world.sensors``, ``coopsim.world.world.SOLVER_ITERATIONS``) and two
baselines in the same process: 50 solver iterations (PyBullet's default, the physics before issue
14), and 50 iterations without culling (``--no-baselines``: the current settings only).
``--kind-rates``, ``--camera-size`` (every camera of the team) and ``--physics-hz`` change the team's
scenario: what-ifs that show what the default settings cost (they are not the defaults).

**Maps.** A map of N states (default 5 000) in 8 feature dimensions, the states on a 2-D grid
embedded in feature space, each linked to its grid neighbours (<= 9 non-zero a_ij per row, <= 20
required), built state by state with ``TopologicalMap.add_state``. Printed with the baseline of the
previous code in the same process:

* building: ``add_state`` x N (incremental), vs the old per-add cost ((3.4) matrix of all states at
  every add, measured up to ``--dense-n`` states and extrapolated by its N^3 law);
* ``Localizer.update`` per step (sparse CSR steps; the best of three passes over 197 steps) vs the
  same localizer on dense steps (one pass over 40 steps: ~1.5 s a step);
* ``Navigator.plan`` (variable Delta, L = 16) over the sparse planning matrix vs the dense DP on the
  same planning matrix;
* ``recognisability()`` (pruned, cached per version) time and peak memory (tracemalloc) vs the
  dense N x N computation at ``--dense-n`` states (the dense one needs O(N^2) memory).
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import math
import time
import tracemalloc

import numpy as np

from coopsim.topo import Links, Localizer, LocalizerConfig, Navigator, NavigatorConfig, TopologicalMap
from coopsim.topo import localization as loc
from coopsim.topo import navigation as nav
from coopsim.topo.map import initial_transition_matrix

D_FEATURES = 8
OLD_ITERATIONS = 50  # constraint-solver iterations before issue 14 (PyBullet's default)


# ------------------------------------------------------------------------------------------- maps


def grid_states(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, int]:
    """(means (n, D), covariances (n, D, D), grid width): a 2-D grid of places embedded in D dims."""
    w = int(math.ceil(math.sqrt(n)))
    ij = np.array([(k // w, k % w) for k in range(n)], dtype=float)
    E = rng.normal(size=(2, D_FEATURES))
    E /= np.linalg.norm(E, axis=1, keepdims=True)
    means = 3.0 * ij @ E + rng.normal(0.0, 0.3, (n, D_FEATURES))
    Q = rng.normal(size=(n, D_FEATURES, D_FEATURES)) * 0.3
    covs = np.einsum("nij,nkj->nik", Q, Q) + 0.5 * np.eye(D_FEATURES)
    return means, covs, w


def grid_links(n: int, w: int, rng: np.random.Generator) -> Links:
    """Links to the 8 grid neighbours and the state itself (<= 9 per row), counts on them."""
    rows, cols = [], []
    for k in range(n):
        i, j = divmod(k, w)
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                a, b = i + di, j + dj
                if 0 <= a and 0 <= b < w and a * w + b < n:
                    rows.append(k)
                    cols.append(a * w + b)
    counts = np.zeros((n, n))
    counts[rows, cols] = rng.uniform(1.0, 5.0, len(rows))
    A = counts / counts.sum(axis=1, keepdims=True)
    theta = np.full((n, n), np.nan)
    theta[rows, cols] = rng.uniform(-math.pi, math.pi, len(rows))
    np.fill_diagonal(theta, np.nan)
    tc = np.where(np.isfinite(theta), 3.0, 0.0)
    return Links(A=A, theta=theta, theta_count=tc, counts=counts)


def build_map(means: np.ndarray, covs: np.ndarray) -> tuple[TopologicalMap, float]:
    m = TopologicalMap([f"f{k}" for k in range(D_FEATURES)])
    c0 = time.process_time()
    for mu, R in zip(means, covs, strict=True):
        m.add_state(mu, R)
    return m, time.process_time() - c0


def old_build_cost(means: np.ndarray, covs: np.ndarray) -> float:
    """The previous add_state: the (3.4) matrix of all states recomputed at every add."""
    m = TopologicalMap([f"f{k}" for k in range(D_FEATURES)])
    c0 = time.process_time()
    for mu, R in zip(means, covs, strict=True):
        m.add_state(mu, R)
        initial_transition_matrix(m.state_means(), m.init_links.c)
    return time.process_time() - c0


def per_call(fn, repeats: int) -> tuple[float, object]:  # noqa: ANN001
    """Best CPU time of one call over ``repeats`` and the last result."""
    best, out = math.inf, None
    for _ in range(repeats):
        c0 = time.process_time()
        out = fn()
        best = min(best, time.process_time() - c0)
    return best, out


def bench_maps(n: int, dense_n: int, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    means, covs, w = grid_states(n, rng)
    print(f"\nMaps: {n} states, {D_FEATURES} features, grid links (<= 9 per state)")
    m, t_build = build_map(means, covs)
    t_old = old_build_cost(means[:dense_n], covs[:dense_n])
    t_old_n = t_old * (n / dense_n) ** 3
    print(
        f"  build state by state   {t_build:8.2f} s   (target <= 10 s)   old add_state at {dense_n}: "
        f"{t_old:.2f} s -> ~{t_old_n:.0f} s at {n} (N^3), ratio ~{t_old_n / t_build:.0f}x"
    )
    links = grid_links(n, w, rng)
    m.set_links("atrvjr_0", links)
    m.set_links("kind:atrv_jr", links)

    # recognisability: pruned at n (time, peak memory), dense at dense_n
    small, _ = build_map(means[:dense_n], covs[:dense_n])
    t_pr, r_pr = per_call(small._recognisability_pruned, 3)  # (loads the compiled kernels too)
    m._cache_version = -1  # forget the cached factors and value: time the first call of a version
    c0 = time.process_time()
    rec = m.recognisability()
    t_rec = time.process_time() - c0
    c0 = time.process_time()
    m.recognisability()
    t_hit = time.process_time() - c0
    m._cache_version = -1
    tracemalloc.start()  # a second, traced run for the peak memory (tracing slows it down)
    m.recognisability()
    peak = tracemalloc.get_traced_memory()[1] / 1e6
    tracemalloc.stop()
    t_dn, r_dn = per_call(small.recognisability_dense, 3)
    tracemalloc.start()
    small.recognisability_dense()
    peak_dn = tracemalloc.get_traced_memory()[1] / 1e6
    tracemalloc.stop()
    print(
        f"  recognisability        {t_rec * 1e3:8.1f} ms, peak {peak:6.1f} MB (targets 200 ms, 200 MB); "
        f"cached {t_hit * 1e6:.0f} us; min {rec.min():.3g}"
    )
    print(
        f"    at {dense_n}: pruned {t_pr * 1e3:.1f} ms vs dense {t_dn * 1e3:.1f} ms, {peak_dn:.0f} MB "
        f"(ratio {t_dn / t_pr:.1f}x), max |diff| {np.abs(r_pr - r_dn).max():.2e}; "
        f"dense at {n} ~{t_dn * (n / dense_n) ** 2:.1f} s, ~{peak_dn * (n / dense_n) ** 2 / 1e3:.1f} GB"
    )

    # localizer: sparse steps vs dense steps on the same map
    X = means[rng.integers(0, n, 200)] + rng.normal(0.0, 0.3, (200, D_FEATURES))
    cfg = LocalizerConfig(T=16)
    times = {}
    posts = {}
    for label, min_n in (("sparse", loc.SPARSE_MIN_N), ("dense", n + 1)):
        saved = loc.SPARSE_MIN_N
        loc.SPARSE_MIN_N = min_n
        try:
            L = Localizer(m, "atrvjr_0", "atrv_jr", cfg)
            for x in X[:3]:  # warm up: the per-version caches and the compiled step (loaded on first use)
                L.update(x)
            steps = 40 if label == "dense" else len(X) - 3
            c0 = time.process_time()
            for x in X[3 : steps + 3]:
                est = L.update(x)
            times[label] = (time.process_time() - c0) / steps
            posts[label] = (est.t, L.filtered())
            if label == "sparse":  # the best of three passes over the same steps (a fresh localizer
                # each, warmed up the same way): the shared machine's load inflates CPU time too
                for _ in range(2):
                    L = Localizer(m, "atrvjr_0", "atrv_jr", cfg)
                    for x in X[:3]:
                        L.update(x)
                    c0 = time.process_time()
                    for x in X[3 : steps + 3]:
                        L.update(x)
                    times[label] = min(times[label], (time.process_time() - c0) / steps)
        finally:
            loc.SPARSE_MIN_N = saved
    # the same steps compared: rerun sparse over the dense run's steps
    L = Localizer(m, "atrvjr_0", "atrv_jr", cfg)
    for x in X[: posts["dense"][0] + 1]:
        L.update(x)
    diff = np.abs(L.filtered() - posts["dense"][1]).max()
    print(
        f"  Localizer.update       {times['sparse'] * 1e3:8.3f} ms/step (target 1 ms)   dense "
        f"{times['dense'] * 1e3:.2f} ms/step, ratio {times['dense'] / times['sparse']:.1f}x, "
        f"max |posterior diff| {diff:.1e}"
    )

    # planner: Navigator.plan over the sparse planning matrix vs the dense DP
    navi = Navigator(m, "atrvjr_0", "atrv_jr", NavigatorConfig(L=16))
    ids = m.state_ids
    # goals 5-10 grid steps away (a variable-Delta plan with L = 16 reaches them)
    starts = rng.integers(0, n - 11 * w, 6)
    pairs = [(ids[int(a)], ids[int(a + rng.integers(5, 11) * w + rng.integers(0, 4))]) for a in starts]
    navi.plan(*pairs[0])  # builds the per-version model (O(N^2) on dense link storage, once)
    c0 = time.process_time()
    plans = [navi.plan(a, b) for a, b in pairs]
    t_plan = (time.process_time() - c0) / len(pairs)
    model = navi._model()
    A_dense = nav.planning_matrix(model.A, navi._plan_mask(model))
    a, b = pairs[0]
    c0 = time.process_time()
    dense_seq, dense_p = nav.best_sequence_variable(A_dense, model.w, model.index[a], model.index[b], 16)
    t_dense = time.process_time() - c0
    same = [model.ids[k] for k in nav.collapse(dense_seq)] == plans[0][0]
    rel = abs(dense_p - plans[0][1]) / max(dense_p, 1e-300)
    print(
        f"  Navigator.plan (L=16)  {t_plan * 1e3:8.1f} ms (target 50 ms)   dense DP {t_dense * 1e3:.0f} ms, "
        f"ratio {t_dense / t_plan:.0f}x; same plan: {same}, rel. prob diff {rel:.1e}; "
        f"plan lengths {[len(p) for p, _ in plans]}"
    )


# ------------------------------------------------------------------------------------------ teams


def team_scenario(base_dict: dict, n: int, seed: int = 0):  # noqa: ANN201 - Scenario
    """``base_dict``'s robots repeated to ``n`` (alternating kinds) at start points spread over the site."""
    from coopsim.scenario.io import ScenarioError, from_dict

    rng = np.random.default_rng(seed)
    d = copy.deepcopy(base_dict)
    kinds = d["robots"]
    W, H = d["site"]["size"]
    robots = []
    for k in range(n):
        r = copy.deepcopy(kinds[k % len(kinds)])
        r["name"] = f"{r.get('name', r['kind'])}{k}"
        robots.append(r)
    # one robot at a time: redraw its start until the scenario's own checks accept the team so far
    for k in range(n):
        for _ in range(500):
            robots[k]["start"]["x"] = float(rng.uniform(4.0, W - 4.0))
            robots[k]["start"]["y"] = float(rng.uniform(4.0, H - 4.0))
            d["robots"] = robots[: k + 1]
            try:
                sc = from_dict(d, source=f"earthquake x{n}")
                break
            except ScenarioError:
                continue
        else:
            raise RuntimeError(f"no valid start point for robot {k} of {n}")
    return sc


def env_cost(sc, steps: int, sections: dict[str, float] | None = None) -> tuple[float, float]:  # noqa: ANN001
    """(CPU s per tick, control period s) of the env with constant actions: the best of three rounds
    of ``steps`` ticks; with ``sections``, one round, and the CPU s per tick of its parts are added to
    it (:func:`_timed_sections`)."""
    from coopsim.env import parallel_env

    acts = {"atrvjr": np.array([0.6, 0.1, 0.0], np.float32), "blimp": np.array([0.3, 0.3, 0.18], np.float32)}
    env = parallel_env(sc, seed=0)
    try:
        env.reset()
        a = {x: acts[x.split("_")[0]] for x in env.agents}
        env.step(a)
        with _timed_sections(sections) as acc:
            c0 = time.process_time()
            for _ in range(steps):
                env.step(a)
            total = time.process_time() - c0
        if sections is not None:
            for k, v in acc.items():
                sections[k] = v / steps
            return total / steps, env.world.dt_control
        # the other processes of a shared machine inflate CPU time too (caches, SMT): the best of
        # three rounds of ``steps`` ticks
        best = total
        for _ in range(2):
            c0 = time.process_time()
            for _ in range(steps):
                env.step(a)
            best = min(best, time.process_time() - c0)
        return best / steps, env.world.dt_control
    finally:
        env.close()


SECTIONS = (
    ("physics", "coopsim.world.world", "World", "step"),
    ("  stepSimulation", "pybullet", None, "stepSimulation"),
    ("cameras", "coopsim.world.sensors", "Camera", "_measure"),
    ("  render", "coopsim.world.sensors", None, "_render"),
    ("laser", "coopsim.world.sensors", "Laser", "_measure"),
    ("sonar", "coopsim.world.sensors", "SonarRing", "_measure"),
    ("all sensors", "coopsim.world.sensors", "SensorSuite", "step"),
)


@contextlib.contextmanager
def _timed_sections(sections: dict | None):  # noqa: ANN202
    """Wrap the functions of :data:`SECTIONS` with CPU-time accumulators while the block runs (the
    wrappers cost ~1 us a call); yields label -> CPU s. ``stepSimulation`` is timed as the world calls
    it (``coopsim.world.world.p``)."""
    import importlib

    acc: dict[str, float] = {}
    if sections is None:
        yield acc
        return
    saved = []
    for label, mod, cls, name in SECTIONS:
        owner = (
            importlib.import_module("coopsim.world.world").p
            if mod == "pybullet"
            else importlib.import_module(mod)
        )
        if cls is not None:
            owner = getattr(owner, cls)
        fn = getattr(owner, name)
        acc[label] = 0.0

        def timed(*args, _fn=fn, _label=label, **kw):  # noqa: ANN002, ANN003, ANN202
            c0 = time.process_time()
            try:
                return _fn(*args, **kw)
            finally:
                acc[_label] += time.process_time() - c0

        saved.append((owner, name, fn))
        setattr(owner, name, timed)
    try:
        yield acc
    finally:
        for owner, name, fn in reversed(saved):
            setattr(owner, name, fn)


def bench_teams(
    sizes: list[int],
    steps: int,
    kind_rates: str = "",
    sections: bool = False,
    camera_size: str = "",
    physics_hz: float | None = None,
    baselines: bool = True,
) -> None:
    from coopsim.resources import scenario_path
    from coopsim.scenario import load
    from coopsim.scenario.io import to_dict
    from coopsim.world import sensors as S
    from coopsim.world import world as W

    base = to_dict(load(scenario_path("earthquake")))
    iters = W.SOLVER_ITERATIONS
    rates = "all sensors at default rates"
    what_if = []
    if camera_size:  # every camera of the team at W x H
        cw, ch = (int(v) for v in camera_size.lower().split("x"))
        for r in base["robots"]:
            for key in ("camera", "down_camera"):
                if key in r.get("sensors", {}):
                    r["sensors"][key].update(width=cw, height=ch)
        what_if.append(f"every camera {cw}x{ch}")
    if physics_hz:
        base["mission"]["physics_hz"] = float(physics_hz)
        what_if.append(f"physics {physics_hz:g} Hz")
    if kind_rates:  # e.g. "atrv_jr.camera=1,blimp.down_camera=0.5": [kind_sensors.<kind>.<sensor>] rate_hz
        ks = base.setdefault("kind_sensors", {})
        for item in kind_rates.split(","):
            where, hz = item.split("=")
            kind, sensor = where.split(".")
            ks.setdefault(kind, {}).setdefault(sensor, {})["rate_hz"] = float(hz)
        rates = f"kind rates {kind_rates}, other sensors at default rates"
    if what_if:
        rates += "; what-if: " + ", ".join(what_if)
    print(f"\nTeams: earthquake site, N robots (half ATRV-Jr, half blimp), {rates}")
    print(
        f"now: render culling, {iters} solver iterations"
        + (
            f"; baselines in this process: {OLD_ITERATIONS} iterations (the previous physics), and "
            f"{OLD_ITERATIONS} iterations without culling"
            if baselines
            else ""
        )
    )
    head = f"{'N':>4}{'ms/tick':>9}{'RTF':>7}{'/2-robot':>9}"
    if baselines:
        head += f"{'50-it ms':>10}{'RTF':>7}{'/2-robot':>9}{'no-cull ms':>12}{'RTF':>7}{'/2-robot':>9}"
    print(head)
    variants: tuple[tuple[bool, int], ...] = ((True, iters),)
    if baselines:
        variants += ((True, OLD_ITERATIONS), (False, OLD_ITERATIONS))
    ref: dict[tuple, float] = {}
    try:
        for n in sizes:
            sc = team_scenario(base, n)
            line = f"{n:>4}"
            for v in variants:
                S.RENDER_CULLING, W.SOLVER_ITERATIONS = v
                c, dt = env_cost(sc, steps)
                if n == 2:
                    ref[v] = c
                q = c / ref[v] if v in ref else math.nan
                w = 9 if v == variants[0] else (10 if v == variants[1] else 12)
                line += f"{c * 1e3:>{w}.1f}{dt / c:>7.2f}{q:>9.2f}"
            print(line, flush=True)
        if sections:  # where the time goes, current settings, a separate timed run per team
            print(
                f"\nCPU ms per tick by section (current settings; wrappers add ~1 us a call), {steps} ticks:"
            )
            rows = {}
            for n in sizes:
                parts: dict[str, float] = {}
                S.RENDER_CULLING, W.SOLVER_ITERATIONS = variants[0]
                c, _ = env_cost(team_scenario(base, n), steps, parts)
                rows[n] = (c, parts)
            print(f"{'section':<18}" + "".join(f"{f'N={n}':>10}" for n in sizes))
            print(f"{'total':<18}" + "".join(f"{rows[n][0] * 1e3:>10.1f}" for n in sizes))
            for label, *_ in SECTIONS:
                print(f"{label:<18}" + "".join(f"{rows[n][1][label] * 1e3:>10.1f}" for n in sizes))
            rest = [rows[n][0] - rows[n][1]["physics"] - rows[n][1]["all sensors"] for n in sizes]
            print(f"{'env (rest)':<18}" + "".join(f"{r * 1e3:>10.1f}" for r in rest))
    finally:
        S.RENDER_CULLING, W.SOLVER_ITERATIONS = True, iters
    print("targets: 16 robots <= 5x the 2-robot cost and >= 6x real time; 64 robots >= 1.5x real time")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--only", choices=["teams", "maps"])
    ap.add_argument("--teams", default="1,2,4,8,16,32,64")
    ap.add_argument("--steps", type=int, default=48)
    ap.add_argument("--states", type=int, default=5000)
    ap.add_argument("--dense-n", type=int, default=800)
    ap.add_argument("--quick", action="store_true", help="teams 2,16 and 1000 states")
    ap.add_argument("--sections", action="store_true", help="teams: CPU time per tick by section")
    ap.add_argument("--camera-size", default="", help="teams what-if: every camera WxH, e.g. 80x60")
    ap.add_argument("--physics-hz", type=float, default=None, help="teams what-if: the physics rate (Hz)")
    ap.add_argument("--no-baselines", action="store_true", help="teams: the current settings only")
    ap.add_argument(
        "--kind-rates",
        default="",
        help="per-kind sensor rates for the teams, e.g. atrv_jr.camera=1,blimp.down_camera=0.5 (Hz)",
    )
    a = ap.parse_args()
    if a.quick:
        a.teams, a.states, a.steps, a.dense_n = "2,16", 1000, 16, 400
    if a.only in (None, "maps"):
        bench_maps(a.states, min(a.dense_n, a.states))
    if a.only in (None, "teams"):
        bench_teams(
            [int(v) for v in a.teams.split(",")],
            a.steps,
            a.kind_rates,
            a.sections,
            a.camera_size,
            a.physics_hz,
            not a.no_baselines,
        )


if __name__ == "__main__":
    main()
