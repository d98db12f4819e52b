"""Why the ground robot steers as it does on its goal-driving ticks: one earthquake mission, every
control tick while its goal is a victim, with the localizer's state, the held state, the goal's state
and its ATRV-Jr visits, the plan, and the straight distance to the goal (EKF pose).

    python docs/results/plan_continuity/goal_ticks.py SEED TIME_LIMIT OUT.json ['{"ground.x": value}']
    python docs/results/plan_continuity/goal_ticks.py --summary OUT.json [OUT2.json ...]

The optional JSON is the ground policy's config changes (as ``ground_policy_config`` in an eval
config). ``--summary`` prints the split by source and reason (``bearing/held=None``: the localizer
named no state for ``state_hold`` observations; ``…/goal_vis=none``: the goal's state id is not in the
robot's current map), lost spells and plan lengths toward goals more than 30 m away.
"""

from __future__ import annotations

import collections
import json
import sys

import numpy as np


def record(seed: int, time_limit: float, out: str, changes: dict) -> None:
    from coopsim.eval.runs import policy_config
    from coopsim.mission import MissionOptions, run_mission

    rows: list[dict] = []
    prev: collections.Counter = collections.Counter()

    def on_tick(run) -> None:
        nonlocal prev
        r = run.robots.get("atrvjr_0")
        role = getattr(getattr(r, "policy", None), "role", None)
        if role is None or not hasattr(role, "steer_counts"):
            return
        diff = role.steer_counts - prev
        prev = collections.Counter(role.steer_counts)
        g = role.goal
        if g is None or g.explore:
            return
        mapc = r.policy.mapc
        m, gs = mapc.map, g.state_id
        vis = None
        if m is not None and gs is not None and gs in m:
            vis = (m.state(gs).annotations.get("visits") or {}).get("atrv_jr", 0)
        nav = role.navigator
        est = mapc.estimate
        rows.append(
            {
                "t": run.t,
                "src": next(iter(diff), None),
                "held": role._held,
                "cur": mapc.current_state(),
                "lost": None if est is None else bool(est.lost),
                "goal_state": gs,
                "goal_vis": vis,
                "seq": list(nav.sequence) if nav is not None else [],
                "d": float(np.linalg.norm(g.xy - np.asarray(r.tracker.ekf.state[:2]))),
                "n_states": None if m is None else m.n_states,
            }
        )

    # as a `coopsim eval` variant with ground_policy_config: the blimp keeps its default config
    kw = {"config": policy_config("topological", changes)} if changes else None
    opts = MissionOptions(
        seed=seed,
        time_limit_s=time_limit,
        on_tick=on_tick,
        ground_policy="topological",
        ground_policy_kwargs=kw,
    )
    res = run_mission("scenarios/earthquake.toml", opts)
    metrics = {k: v for k, v in res.metrics.items() if isinstance(v, (int, float, str))}
    with open(out, "w", encoding="utf-8") as fh:
        json.dump({"seed": seed, "changes": changes, "metrics": metrics, "rows": rows}, fh)


def summary(path: str) -> None:
    with open(path, encoding="utf-8") as fh:
        d = json.load(fh)
    m, rows = d["metrics"], d["rows"]
    print(
        f"== {path} seed {d['seed']} changes {d['changes']}: reached {m.get('victims_reached')}, "
        f"SPL {m.get('spl_mean', float('nan')):.3f}, plan_steer_share {m.get('plan_steer_share'):.3f}, "
        f"plan_len_far_mean {m.get('plan_len_far_mean'):.2f}, goal ticks {len(rows)}"
    )
    c: collections.Counter = collections.Counter()
    for r in rows:
        key = r["src"]
        if key in ("bearing", "link_transit"):
            key += "/held=None" if r["held"] is None else "/other"
        if key in ("frontier_plan", "frontier_heading", "explore", "bearing/other"):
            key += "/goal_vis=" + ("none" if r["goal_vis"] is None else ("0" if not r["goal_vis"] else ">0"))
        c[key] += 1
    for k, v in sorted(c.items(), key=lambda x: -x[1]):
        print(f"  {k:36s} {v:5d}  {v / len(rows):.3f}")
    spells, run_len, prev_t = [], 0, None
    for r in rows:
        contiguous = prev_t is not None and r["t"] - prev_t < 0.2
        if r["held"] is None:
            run_len = run_len + 1 if contiguous else 1
        elif run_len:
            spells.append(run_len / 8)
            run_len = 0
        prev_t = r["t"]
    if run_len:
        spells.append(run_len / 8)
    long = [s for s in spells if s > 10]
    print(
        f"  lost spells (held state None): {len(spells)}, {sum(spells):.0f} s in all, "
        f"{len(long)} longer than 10 s ({sum(long):.0f} s)"
    )
    gone = sum(r["goal_vis"] is None for r in rows)
    print(f"  goal ticks whose goal state id is not in the robot's map: {gone}")
    far = [r for r in rows if r["d"] > 30]
    lens = collections.Counter(len(r["seq"]) for r in far)
    print(f"  goal ticks > 30 m from the goal: {len(far)}; their plan's states: {dict(sorted(lens.items()))}")
    print(
        f"  map states over the goal ticks: min {min(r['n_states'] or 0 for r in rows)}, "
        f"max {max(r['n_states'] or 0 for r in rows)}"
    )


if __name__ == "__main__":
    a = sys.argv[1:]
    if a and a[0] == "--summary":
        for p in a[1:]:
            summary(p)
    elif len(a) in (3, 4):
        record(int(a[0]), float(a[1]), a[2], json.loads(a[3]) if len(a) == 4 else {})
    else:
        sys.stderr.write(__doc__)
        sys.exit(2)
