"""Metrics and the report of a finished mission (docs/mission.md): ``report.json``, ``report.md`` and
the plots (trajectories with victims found/missed, number of states over time, localization, per-kind
transition matrices).

The metric names are the evaluation table's columns (:data:`coopsim.eval.metrics.METRICS`) plus a few
mission-only ones (``wall_s``, per-robot path lengths, the debris-crossing links). Ground truth is read
here, for scoring only: victims found (anyone's reports), victims reached by the ground robots and SPL
(:mod:`coopsim.eval.rescue`), the ground policy's steering and planning statistics
(:func:`coopsim.eval.metrics.steering_metrics`), map and link measures.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from coopsim.eval.metrics import (
    link_difference,
    path_length,
    score_victims,
    steering_metrics,
)

__all__ = ["collect_metrics", "debris_links", "rescue_score", "write_report"]


def _segment_hits_rect(p: np.ndarray, q: np.ndarray, center: Any, size: Any, yaw: float, n: int = 64) -> bool:
    c, s = math.cos(yaw), math.sin(yaw)
    pts = p[None, :] + np.linspace(0.0, 1.0, n)[:, None] * (q - p)[None, :]
    d = pts - np.asarray(center, dtype=float)[None, :]
    lx, ly = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]
    return bool(np.any((np.abs(lx) <= size[0] / 2) & (np.abs(ly) <= size[1] / 2)))


def _dist_to_rect(p: np.ndarray, center: Any, size: Any, yaw: float) -> float:
    c, s = math.cos(yaw), math.sin(yaw)
    d = np.asarray(p, dtype=float) - np.asarray(center, dtype=float)
    lx, ly = c * d[0] + s * d[1], -s * d[0] + c * d[1]
    return float(math.hypot(max(abs(lx) - size[0] / 2, 0.0), max(abs(ly) - size[1] / 2, 0.0)))


def debris_links(
    topo_map: Any,
    scenario: Any,
    max_dist_m: float = 30.0,
    near_m: float = 15.0,
    open_link: float = 0.02,
    near_zero: float = 0.01,
) -> dict[str, Any]:
    """Links a_ij (i ≠ j) between states on opposite sides of ground-blocking debris — the segment between
    the two state positions crosses a debris footprint, both positions are within ``near_m`` of it and
    at most ``max_dist_m`` apart — per robot kind: their number, mean and max a_ij, the summed expected
    transition counts, and the pairs (state ids); and, over the pairs the blimp's links open
    (a_ij ≥ ``open_link``), how many the ATRV-Jr's links leave near zero (< ``near_zero``)."""
    from coopsim.agents.topological import state_positions

    pos = state_positions(topo_map, scenario)
    ids = topo_map.state_ids
    pairs = []
    for i in range(len(ids)):
        for j in range(len(ids)):
            if i == j or not (np.all(np.isfinite(pos[i])) and np.all(np.isfinite(pos[j]))):
                continue
            if np.linalg.norm(pos[i] - pos[j]) > max_dist_m:
                continue
            for d in scenario.debris:
                if not d.blocks_ground:
                    continue
                yaw = math.radians(d.yaw_deg)
                near = max(
                    _dist_to_rect(pos[i], d.center, d.size, yaw), _dist_to_rect(pos[j], d.center, d.size, yaw)
                )
                if near <= near_m and _segment_hits_rect(pos[i], pos[j], d.center, d.size, yaw):
                    pairs.append((i, j))
                    break
    out: dict[str, Any] = {"n_pairs": len(pairs), "pairs": [(ids[i], ids[j]) for i, j in pairs]}
    for kind in ("atrv_jr", "blimp"):
        key = f"kind:{kind}"
        if key not in topo_map.links:
            continue
        A = topo_map.links[key].A
        vals = np.array([A[i, j] for i, j in pairs]) if pairs else np.zeros(0)
        # exit probabilities a_ij / (1 - a_ii): where the robot goes when it leaves state i, free of how
        # long it dwells there (the blimp's rows are dominated by self-transitions)
        ex = np.array([A[i, j] / max(1.0 - A[i, i], 1e-12) for i, j in pairs]) if pairs else np.zeros(0)
        out[kind] = {
            "mean": float(vals.mean()) if len(vals) else float("nan"),
            "max": float(vals.max()) if len(vals) else float("nan"),
            "exit_mean": float(ex.mean()) if len(ex) else float("nan"),
            "counts": float(sum(topo_map.links[key].counts[i, j] for i, j in pairs)),
        }
    if "atrv_jr" in out and "blimp" in out:
        # the pairs the blimp's links open (a_ij >= open_link): is the ATRV-Jr's a_ij there near zero?
        Ag, Aa = topo_map.links["kind:atrv_jr"].A, topo_map.links["kind:blimp"].A
        air = [(i, j) for i, j in pairs if Aa[i, j] >= open_link]
        out["air_open"] = len(air)
        out["air_open_ground_near_zero"] = int(sum(Ag[i, j] < near_zero for i, j in air))
        out["air_open_ground_mean"] = float(np.mean([Ag[i, j] for i, j in air])) if air else float("nan")
        out["air_open_air_mean"] = float(np.mean([Aa[i, j] for i, j in air])) if air else float("nan")
    return out


#: a ``goal = "map"`` mission succeeds when its map has at least this many states (more than one place)
MAP_SUCCESS_STATES = 2


def mission_success(run: Any, score: Any, n_states: int) -> int:
    """1 if the scenario's ``mission.goal`` was met: ``find_victims`` every victim found; ``map`` a
    final map of at least :data:`MAP_SUCCESS_STATES` states; ``reach_place`` a ground robot inside the
    ``goal_place`` polygon at the end (true position; the place is read here, for scoring only)."""
    from coopsim.scenario.checks import point_in_polygon

    mission = run.sc.mission
    if mission.goal == "find_victims":
        return int(score.n_victims > 0 and score.n_found == score.n_victims)
    if mission.goal == "map":
        return int(n_states >= MAP_SUCCESS_STATES)
    poly = next((p.polygon for p in run.sc.places if p.name == mission.goal_place), None)
    ends = [run.truth_xy[a][-1] for a in run.names if run.kinds[a] != "blimp" and run.truth_xy[a]]
    return int(poly is not None and any(point_in_polygon(xy, poly) for xy in ends))


def _ground(run: Any) -> list[str]:
    return [a for a in run.names if run.kinds[a] == "atrv_jr"]


def rescue_score(run: Any) -> Any:
    """The rescue score of a run (:func:`coopsim.eval.rescue.score_rescue`), or None without victims or
    ground robots. Each ground robot's goal log is its policy's ``goal_log`` (None: it keeps none)."""
    from coopsim.eval.rescue import score_rescue

    grid, tracker = getattr(run, "rescue_grid", None), getattr(run, "rescue", None)
    if grid is None or tracker is None:
        return None
    cached = getattr(run, "_rescue_score", None)
    if cached is not None and cached[0] == (len(run.truth_t), len(run.reports)):
        return cached[1]
    sc = run.sc
    victims = np.array([v.position for v in sc.victims], dtype=float).reshape(-1, 2)
    score = score_victims([r[:3] for r in run.reports], victims, sc.mission.found_radius_m)
    ground = _ground(run)
    out = score_rescue(
        grid,
        np.asarray(run.truth_t, dtype=float),
        {a: np.asarray(run.truth_xy[a], dtype=float).reshape(-1, 2) for a in ground},
        {a: getattr(run.robots[a].policy, "goal_log", None) for a in ground},
        dict(zip(score.found, score.found_times, strict=True)),
        sc.mission.found_radius_m,
        reachable=tracker.reachable,
    )
    run._rescue_score = ((len(run.truth_t), len(run.reports)), out)  # write_report asks again
    return out


def collect_metrics(run: Any) -> dict[str, Any]:
    """The flat metrics dict of a finished mission."""
    sc = run.sc
    victims = np.array([v.position for v in sc.victims], dtype=float).reshape(-1, 2)
    score = score_victims([r[:3] for r in run.reports], victims, sc.mission.found_radius_m)
    ground_policy = run.opts.ground_policy or run.opts.policy
    m: dict[str, Any] = {
        "scenario": sc.name,
        "seed": int(run.opts.seed),
        "policy": run.opts.policy,
        "ground_policy": ground_policy,
        "team": ",".join(run.names),
        "victims_total": score.n_victims,
        "victims_found": score.n_found,
        "victims_found_frac": score.n_found / score.n_victims if score.n_victims else float("nan"),
        "false_reports": score.n_false,
        "duplicate_reports": score.n_duplicates,
        "time_to_first_s": score.time_to_first,
        "time_to_all_s": score.time_to_all,
        "time_to_half_s": score.time_to((score.n_victims + 1) // 2) if score.n_victims else float("nan"),
        "time_to_last_s": score.found_times[-1] if score.found_times else float("nan"),
        "success": 0,  # per goal, below (mission_success)
        "collisions": int(run.collisions),
    }
    ground = air = 0.0
    for a in run.names:
        L = path_length(np.asarray(run.truth_xy[a])) if run.truth_xy[a] else 0.0
        m[f"path_length_{a}_m"] = L
        if run.kinds[a] == "blimp":
            air += L
        else:
            ground += L
    m["path_length_ground_m"], m["path_length_air_m"] = ground, air
    for a in run.names:
        tr, es = np.asarray(run.truth_xy[a]), np.asarray(run.est_xy[a])
        n = min(len(tr), len(es))
        m[f"pose_error_{a}_m"] = float(np.mean(np.hypot(*(tr[:n] - es[:n]).T))) if n else float("nan")
    # victims found per robot (first finder)
    for a in run.names:
        own = [r[:3] for r in run.reports if r[3] == a]
        m[f"victims_found_{a}"] = score_victims(own, victims, sc.mission.found_radius_m).n_found if own else 0
    final = run.server.map if run.server is not None else run._current_map()
    # map purity per kind, cross-kind share, localization beside its nulls (coopsim.eval.map_measures)
    from coopsim.eval.map_measures import map_measures

    m.update(map_measures(run))
    m["n_states"] = int(final.n_states) if final is not None else 0
    failure = getattr(run, "failure_reason", None)
    m["success"] = 0 if failure else mission_success(run, score, m["n_states"])
    m["ended"] = str(getattr(run, "ended", "time_limit"))
    m["failure_reason"] = failure or ""
    m["flips"] = int(getattr(run, "flips", 0))
    # the rescue task: victims reached by the ground robots, SPL (NaN / absent without ground robots)
    rs = rescue_score(run)
    if rs is not None:
        m.update(rs.metrics())
    # the ground policy's steering and planning statistics, where it keeps them
    pols = [run.robots[a].policy for a in _ground(run) if a in run.robots]
    m.update(
        steering_metrics(
            [c for p in pols if (c := getattr(p, "steer_counts", None)) is not None],
            [c for p in pols if (c := getattr(p, "goal_ticks", None)) is not None],
            [c for p in pols if (c := getattr(p, "plan_log", None)) is not None],
        )
    )
    # the allocation trace (mission._trace_goals): ticks with one victim chased by two ground robots
    m["goal_conflict_ticks"] = int(getattr(run, "goal_conflict_ticks", 0))
    m["victim_goal_changes"] = sum(1 for row in getattr(run, "goal_trace", []) if math.isfinite(row[3]))
    alloc = getattr(run.server, "allocator", None) if run.server is not None else None
    m["allocation_solves"] = int(alloc.n_solves) if alloc is not None else 0
    m["map_updates"] = int(run.server.stats.map_updates) if run.server is not None else 0
    m["map_last_update_s"] = float(run.n_states_t[-1][0]) if run.n_states_t else float("nan")
    m["link_diff_mean"] = m["links_air_only"] = float("nan")
    m["debris_link_pairs"] = m["debris_air_open"] = m["debris_air_open_ground_near_zero"] = 0
    m["debris_air_open_ground_mean"] = m["debris_air_open_air_mean"] = float("nan")
    m["debris_exit_ground_mean"] = m["debris_exit_air_mean"] = float("nan")
    m["debris_links_ground_mean"] = m["debris_links_air_mean"] = float("nan")
    m["debris_links_ground_max"] = m["debris_links_air_max"] = float("nan")
    if final is not None and "kind:atrv_jr" in final.links and "kind:blimp" in final.links:
        ld = link_difference(final.links["kind:atrv_jr"].A, final.links["kind:blimp"].A)
        m["link_diff_mean"] = ld["mean_abs_diff"]
        m["links_air_only"] = ld["open_b_blocked_a"]
        dl = debris_links(final, sc)
        m["debris_link_pairs"] = dl["n_pairs"]
        m["debris_exit_ground_mean"] = dl["atrv_jr"]["exit_mean"]
        m["debris_exit_air_mean"] = dl["blimp"]["exit_mean"]
        m["debris_air_open"] = dl["air_open"]
        m["debris_air_open_ground_near_zero"] = dl["air_open_ground_near_zero"]
        m["debris_air_open_ground_mean"] = dl["air_open_ground_mean"]
        m["debris_air_open_air_mean"] = dl["air_open_air_mean"]
        m["debris_links_ground_mean"], m["debris_links_ground_max"] = (
            dl["atrv_jr"]["mean"],
            dl["atrv_jr"]["max"],
        )
        m["debris_links_air_mean"], m["debris_links_air_max"] = dl["blimp"]["mean"], dl["blimp"]["max"]
    comms = run.radio.comms
    m["comms_delivered"] = int(run.radio.uplink_delivered)
    m["comms_lost"] = int(comms.stats.lost) if comms is not None else 0
    m["comms_relayed"] = int(comms.stats.relayed) if comms is not None else 0
    resent = acked = dropped = 0
    for r in run.robots.values():
        client = getattr(r.policy, "client", None)
        if client is not None:
            resent += int(client.stats.resent)
            acked += int(client.stats.acked)
            dropped += int(getattr(client.stats, "dropped", 0))
    m["comms_resent"] = resent
    m["comms_dropped"] = dropped
    # a server in another process (--server): what it acked is what it durably stored for this run
    m["observations_stored"] = int(run.server.store.count_observations()) if run.server is not None else acked
    m["server_latency_s"] = float(np.mean(run.map_latencies)) if run.map_latencies else float("nan")
    m["sim_time_s"] = float(run.t)
    m["wall_s"] = float(run.wall_s)
    m["real_time_factor"] = float(run.t / run.wall_s) if run.wall_s > 0 else float("nan")
    return m


# --------------------------------------------------------------------------------------------- report


#: at most this many points of a trajectory or a localization series go into a plot (a 2-hour run has
#: 57 600 ticks a robot; Agg draws a long polyline in time linear in its points: 25 s for 57 600)
PLOT_POINTS = 4000


def _thin(a: np.ndarray, n: int = PLOT_POINTS) -> np.ndarray:
    """Every k-th row of ``a`` (and its last one) so that at most about ``n`` rows remain."""
    if len(a) <= n:
        return a
    k = -(-len(a) // n)
    return np.concatenate([a[::k], a[-1:]])


def _jsonable(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.floating,)):
        return _jsonable(float(v))
    return v


def write_report(run: Any, metrics: dict[str, Any], out_dir: Path) -> Path:
    """Write report.json, report.md and the PNG plots into ``out_dir``; returns the report.json path."""
    from matplotlib.figure import Figure  # no pyplot: no global figure state, 0.1 s less to import
    from matplotlib.ticker import FuncFormatter, MaxNLocator

    from coopsim.agents.topological import state_positions
    from coopsim.record import site_plan
    from coopsim.review import draw_links, draw_site_plan

    out_dir.mkdir(parents=True, exist_ok=True)
    sc = run.sc
    victims = np.array([v.position for v in sc.victims], dtype=float).reshape(-1, 2)
    score = score_victims([r[:3] for r in run.reports], victims, sc.mission.found_radius_m)
    found_t = dict(zip(score.found, score.found_times, strict=True))
    pngs = []
    # trajectories with victims found / missed
    # fixed margins, no tight_layout / bbox_inches="tight": each measures every text extent with an extra
    # draw, 0.6 of the report's 1.0 s of plotting (docs/mission.md "Long missions")
    fig = Figure(figsize=(10, 8))
    ax = fig.subplots()
    fig.subplots_adjust(left=0.07, right=0.80, bottom=0.06, top=0.94)
    draw_site_plan(ax, site_plan(sc))
    final = run.server.map if run.server is not None else run._current_map()
    if final is not None and final.n_states:
        sp = state_positions(final, sc)
        xy = {
            int(i): (float(p[0]), float(p[1]))
            for i, p in zip(final.state_ids, sp, strict=True)
            if np.all(np.isfinite(p))
        }
        links = {
            k: (np.asarray(final.state_ids), final.links[f"kind:{k}"].A, None)
            for k in ("atrv_jr", "blimp")
            if f"kind:{k}" in final.links
        }
        draw_links(ax, xy, links)
    colors = {"atrv_jr": "tab:blue", "blimp": "tab:purple"}
    for a in run.names:
        tr = _thin(np.asarray(run.truth_xy[a]))
        if len(tr):
            ax.plot(tr[:, 0], tr[:, 1], color=colors.get(run.kinds[a], "k"), lw=1.2, label=f"{a} (truth)")
    for k, v in enumerate(sc.victims):
        ok = k in found_t
        ax.plot(
            *v.position,
            "o",
            ms=11,
            mfc="none" if v.covered else ("g" if ok else "r"),
            mec="g" if ok else "r",
            mew=2,
        )
        ax.annotate(
            f"{v.name}" + (f" {found_t[k]:.0f}s" if ok else " missed"),
            v.position,
            fontsize=7,
            xytext=(5, 5),
            textcoords="offset points",
        )
    for who in sorted({r[3] for r in run.reports}):  # one artist per robot (a long run reports often)
        xy = np.array([(x, y) for _, x, y, w in run.reports if w == who])
        ax.plot(xy[:, 0], xy[:, 1], "x", color=colors.get(run.kinds.get(who, ""), "k"), ms=7, ls="none")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7)
    ax.set_title(
        f"{sc.name} seed {run.opts.seed}: {score.n_found}/{score.n_victims} victims found "
        f"(filled: found, red: missed, hollow: covered; x: reports)",
        fontsize=10,
    )
    fig.savefig(out_dir / "trajectories.png", dpi=100)
    pngs.append("trajectories.png")
    # number of states over time (figure 5.9) and localization
    fig = Figure(figsize=(10, 6))
    ax = fig.subplots(2, 1, sharex=True)
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.09, top=0.94, hspace=0.25)
    if run.n_states_t:
        ns = np.asarray(run.n_states_t)
        ax[0].step(ns[:, 0], ns[:, 1], where="post")
    ax[0].set(ylabel="states", title="number of map states over time (figure 5.9)")
    for a in run.names:
        loc = _thin(np.asarray(run.localization[a])) if run.localization[a] else np.zeros((0, 4))
        if len(loc):
            ax[1].plot(loc[:, 0], loc[:, 1], ".", ms=2, label=a)
    ax[1].set(xlabel="sim time (s)", ylabel="most probable state", title="localization (argmax α_t)")
    ax[1].yaxis.set_major_locator(MaxNLocator(integer=True))  # state ids, as in links.png and the recording
    ax[1].yaxis.set_major_formatter(FuncFormatter(lambda v, _pos: f"s{int(v)}"))
    if ax[1].get_legend_handles_labels()[0]:  # no localization yet: no legend (matplotlib warns)
        ax[1].legend(fontsize=7)
    fig.savefig(out_dir / "states.png", dpi=100)
    pngs.append("states.png")
    # transition matrices per kind
    if final is not None and final.n_states:
        kinds = [k for k in ("atrv_jr", "blimp") if f"kind:{k}" in final.links]
        if kinds:
            fig = Figure(figsize=(5.5 * len(kinds), 5))
            ax = fig.subplots(1, len(kinds), squeeze=False)
            fig.subplots_adjust(left=0.08, right=0.96, bottom=0.12, top=0.93, wspace=0.3)
            for i, k in enumerate(kinds):
                im = ax[0, i].imshow(final.links[f"kind:{k}"].A, vmin=0, vmax=1, cmap="viridis")
                ax[0, i].set(title=f"A^({k}) (final map)", xlabel="to state", ylabel="from state")
                labels = [f"s{sid}" for sid in final.state_ids]  # the state ids used everywhere
                step = max(1, len(labels) // 30)
                ticks = range(0, len(labels), step)
                ax[0, i].set_xticks(ticks, labels[::step], fontsize=6, rotation=90)
                ax[0, i].set_yticks(ticks, labels[::step], fontsize=6)
                fig.colorbar(im, ax=ax[0, i], fraction=0.046)
            fig.savefig(out_dir / "links.png", dpi=100)
            pngs.append("links.png")
    rs = rescue_score(run)
    victims_rows = []
    for k, v in enumerate(sc.victims):
        first = next(
            (
                r
                for r in sorted(run.reports)
                if np.hypot(r[1] - v.position[0], r[2] - v.position[1]) <= sc.mission.found_radius_m
            ),
            None,
        )
        victims_rows.append(
            {
                "name": v.name,
                "position": list(v.position),
                "covered": bool(v.covered),
                "found": k in found_t,
                "time_s": found_t.get(k),
                "by": first[3] if first and k in found_t else None,
            }
        )
        if rs is not None:
            r = rs.victims[k]
            victims_rows[-1].update(
                {
                    "reachable": r.reachable,
                    "reached": r.reached,
                    "reached_time_s": r.reached_t if r.reached else None,
                    "reached_by": r.reached_by,
                    "goal_time_s": _jsonable(r.goal_t),
                    "shortest_m": _jsonable(r.shortest_m),
                    "driven_m": _jsonable(r.driven_m),
                    "spl": r.spl,
                }
            )
    report = {
        "scenario": sc.name,
        "seed": int(run.opts.seed),
        "policy": run.opts.policy,
        "ground_policy": metrics.get("ground_policy", run.opts.policy),
        "robots": {a: run.kinds[a] for a in run.names},
        "ended": metrics.get("ended"),
        "failure_reason": metrics.get("failure_reason") or None,
        "metrics": {k: _jsonable(v) for k, v in metrics.items()},
        "victims": victims_rows,
        "reports": [{"t": t, "x": x, "y": y, "robot": who} for t, x, y, who in run.reports],
        "events": [{"t": t, "kind": k, "text": s} for t, k, s in run.events()],
        "goal_trace": [
            {"t": t, "robot": a, "victim": v, "x": _jsonable(x), "y": _jsonable(y)}
            for t, a, v, x, y in getattr(run, "goal_trace", [])
        ],
        "plots": pngs,
        "recording": str(run.opts.record) if run.opts.record is not None else None,
        "interrupted": bool(getattr(run, "interrupted", False)),
    }
    path = out_dir / "report.json"
    path.write_text(json.dumps(report, indent=1, default=str))
    md = [
        f"# coopsim run: {sc.name}, seed {run.opts.seed}, policy {run.opts.policy}",
        "",
        f"Robots: {', '.join(f'{a} ({run.kinds[a]})' for a in run.names)}. "
        f"Sim time {metrics['sim_time_s']:.0f} s in {metrics['wall_s']:.0f} s wall "
        f"(real-time factor {metrics['real_time_factor']:.1f}).",
        "",
        f"**Victims found: {metrics['victims_found']} / {metrics['victims_total']}**"
        f" (first at {metrics['time_to_first_s']:.0f} s).",
        "",
    ]
    if metrics.get("failure_reason"):
        md[1:1] = ["", f"**FAILURE: {metrics['failure_reason']}** (success 0)."]
    ground_policy = metrics.get("ground_policy", run.opts.policy)
    if ground_policy != run.opts.policy:
        md.append(f"Ground robots: policy {ground_policy}.")
        md.append("")
    md.append(f"Ended: {metrics.get('ended')}.")
    md.append("")
    if rs is not None:
        md += [
            f"**Victims reached by the ground robot: {metrics['victims_reached']} / "
            f"{metrics['victims_reachable']} ground-reachable**, mean SPL {metrics['spl_mean']:.2f} "
            f"({metrics['victims_no_goal']} reachable victims never taken as a goal).",
            "",
        ]

    def cell(x: Any, fmt: str = "{:.0f}") -> str:
        return "" if x is None else fmt.format(x)

    head = "| victim | position | covered | found | time (s) | by |"
    if rs is not None:
        head += " reachable | reached (s) | by | goal at (s) | shortest (m) | driven (m) | SPL |"
    md += [head, "|" + "---|" * (head.count("|") - 1)]
    for row in victims_rows:
        line = (
            f"| {row['name']} | ({row['position'][0]:.0f}, {row['position'][1]:.0f}) | "
            f"{'yes' if row['covered'] else 'no'} | {'yes' if row['found'] else '**no**'} | "
            f"{'' if row['time_s'] is None else round(row['time_s'])} | {row['by'] or ''} |"
        )
        if rs is not None:
            line += (
                f" {'yes' if row['reachable'] else 'no'} | {cell(row['reached_time_s'])} | "
                f"{row['reached_by'] or ''} | {cell(row['goal_time_s'])} | "
                f"{cell(row['shortest_m'], '{:.1f}')} | {cell(row['driven_m'], '{:.1f}')} | "
                f"{row['spl']:.2f} |"
            )
        md.append(line)
    md += ["", "| metric | value |", "|---|---|"]
    for k, v in metrics.items():
        md.append(f"| {k} | {v:.4g} |" if isinstance(v, float) else f"| {k} | {v} |")
    md += [""] + [f"![{p}]({p})" for p in pngs] + [""]
    (out_dir / "report.md").write_text("\n".join(md))
    return path
