"""Figure and table for docs/mission.md: the ATRV-Jr alone vs the ATRV-Jr + blimp team on earthquake.toml.

Run: ``python docs/mission_figures.py [--seeds 0 1] [--out docs]`` (one full mission per team and seed,
about 2-5 minutes each on 2 cores). Writes ``mission_team_vs_ground.png`` (victims found over time) and
``mission_team_vs_ground.md`` (the numbers).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from coopsim.eval.metrics import score_victims  # noqa: E402
from coopsim.mission import MissionOptions, run_mission  # noqa: E402
from coopsim.scenario import load  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TEAMS = {"ground + blimp": None, "ground alone": ("ground",)}
KEYS = (
    "victims_found",
    "time_to_first_s",
    "n_states",
    "map_ari",
    "debris_links_ground_mean",
    "debris_links_air_mean",
    "path_length_ground_m",
    "wall_s",
)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--out", type=Path, default=ROOT / "docs")
    args = ap.parse_args(argv)
    sc = load(ROOT / "scenarios" / "earthquake.toml")
    victims = np.array([v.position for v in sc.victims])
    rows = []
    fig, ax = plt.subplots(figsize=(8, 4.5))
    styles = {"ground + blimp": "tab:purple", "ground alone": "tab:blue"}
    for seed in args.seeds:
        for label, team in TEAMS.items():
            res = run_mission(sc, MissionOptions(seed=seed, team=team))
            m = res.metrics
            rows.append((label, seed, m))
            s = score_victims([r[:3] for r in res.reports], victims, sc.mission.found_radius_m)
            t = np.r_[0.0, np.repeat(s.found_times, 2), m["sim_time_s"]]
            n = np.r_[0, 0, np.repeat(np.arange(1, s.n_found + 1), 2)][: len(t)]
            ax.plot(
                t,
                n,
                color=styles[label],
                alpha=0.85,
                label=f"{label}, seed {seed}",
                ls=("-", "--", ":", "-.")[args.seeds.index(seed) % 4],
            )
            print(label, seed, {k: m[k] for k in KEYS}, file=sys.stderr)
    ax.set(
        xlabel="sim time (s)",
        ylabel="victims found (of 7)",
        title="earthquake.toml: team vs ground robot alone",
    )
    ax.legend()
    fig.tight_layout()
    args.out.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out / "mission_team_vs_ground.png", dpi=100)
    lines = ["| team | seed | " + " | ".join(KEYS) + " |", "|---|---|" + "---|" * len(KEYS)]
    for label, seed, m in rows:
        vals = [f"{m[k]:.3g}" if isinstance(m[k], float) else str(m[k]) for k in KEYS]
        lines.append(f"| {label} | {seed} | " + " | ".join(vals) + " |")
    (args.out / "mission_team_vs_ground.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
