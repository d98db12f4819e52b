"""Independent PPO (Stable-Baselines3 via SuperSuit) on the ``victim_yard`` task: reach the victim.

The ATRV-Jr of ``scenarios/victim_yard.toml`` starts 11 m from a victim behind a debris pile; the
scenario's ``[reward]`` pays 10 for reaching it (within ``mission.reach_radius_m`` = 1.5 m), 1 per metre
gained towards it (potential-based shaping), -0.01 per tick and -0.1 per tick in contact. The policy
sees the thesis features of its sensors (``coopsim.wrappers.FeaturesObservation``: laser free area,
roll / pitch / yaw and compass heading as (sin, cos), GPS position, odometry speeds; 15 dimensions and
their presence flags), scaled to [0, 1] by their bounds (SuperSuit ``normalize_obs_v0``).

After training, the policy (deterministic) and a uniform random policy each run one episode on every
evaluation seed; the script prints both mean returns with 95 % t-intervals, the reach rates, and saves
the learning curve and the results:

    pip install -e '.[rl]'
    nice -n 10 python examples/train_reach_victim.py --timesteps 60000 --out docs/figures

Why SB3 via SuperSuit rather than RLlib: the task has one agent kind, so independent PPO with a shared
policy is exactly SB3's PPO over SuperSuit's vector env (``pettingzoo_env_to_vec_env_v1`` +
``concat_vec_envs_v1``), which runs in one process and one thread — on a shared 2-core machine that
matters more than RLlib's multi-agent API, whose Ray workers and learner processes cost a core and
~1 GB before the first step. The env also passes RLlib's checks (tests/test_env_rl.py).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import time
from pathlib import Path

import numpy as np

SCENARIO = "victim_yard"
log = logging.getLogger("train_reach_victim")


def make_env(seed: int):
    """The wrapped parallel env (features, flat infos) with observations scaled to [0, 1]."""
    import supersuit as ss

    from coopsim.wrappers import rl_env

    return ss.normalize_obs_v0(rl_env(SCENARIO, observation="features", pad=False, seed=seed))


def make_vec_env(n_envs: int, seed: int):
    import supersuit as ss
    from stable_baselines3.common.vec_env import VecMonitor

    vec = ss.pettingzoo_env_to_vec_env_v1(make_env(seed))
    vec = ss.concat_vec_envs_v1(vec, n_envs, num_cpus=1, base_class="stable_baselines3")
    # SuperSuit's ConcatVecEnv has no seed(): seed the copies (seed, seed + 1, ...) by one reset; the
    # resets SB3 makes later continue each copy's reproducible sequence of episodes
    vec.venv.reset(seed=seed)
    return VecMonitor(vec)


def run_episode(env, policy, seed: int) -> tuple[float, bool]:
    """One episode from ``reset(seed=seed)``; (return, victim reached)."""
    obs, infos = env.reset(seed=seed)
    agent = env.possible_agents[0]
    total, reached = 0.0, False
    while env.agents:
        obs, rew, term, trunc, infos = env.step({agent: policy(obs[agent])})
        total += rew[agent]
        reached = reached or bool(infos[agent]["victims_reached"].any())
    return total, reached


def t_interval(x: np.ndarray) -> tuple[float, float, float]:
    """(mean, low, high): 95 % Student-t interval of the mean."""
    from scipy import stats

    m = float(np.mean(x))
    h = float(stats.t.ppf(0.975, len(x) - 1) * np.std(x, ddof=1) / math.sqrt(len(x)))
    return m, m - h, m + h


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--timesteps", type=int, default=60000)
    ap.add_argument("--envs", type=int, default=4, help="copies of the env in the vector env")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--eval-seeds", type=int, default=10, help="evaluation seeds (1000, 1001, ...)")
    ap.add_argument("--max-minutes", type=float, default=25.0, help="stop training after this wall time")
    ap.add_argument("--out", type=Path, default=Path("docs/figures"))
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.utils import set_random_seed

    torch.set_num_threads(1)  # the machine is shared; one thread is also the fastest for a 64x64 MLP

    class Curve(BaseCallback):
        """Episode returns as they finish (VecMonitor's infos), and the wall-time stop."""

        def __init__(self, t_max: float) -> None:
            super().__init__()
            self.points: list[tuple[int, float, float]] = []
            self.t0 = time.perf_counter()
            self.t_max = t_max

        def _on_step(self) -> bool:
            for info in self.locals["infos"]:
                if "episode" in info:
                    self.points.append(
                        (self.num_timesteps, float(info["episode"]["r"]), time.perf_counter() - self.t0)
                    )
                    if len(self.points) % 100 == 0:
                        recent = np.mean([r for _, r, _ in self.points[-100:]])
                        log.warning(
                            "%d steps, %d episodes, mean return of the last 100: %.2f (%.1f min)",
                            self.num_timesteps,
                            len(self.points),
                            recent,
                            (time.perf_counter() - self.t0) / 60,
                        )
            return time.perf_counter() - self.t0 < self.t_max

    set_random_seed(args.seed)  # python, numpy, torch (PPO(seed=...) would call the vector env's seed())
    vec = make_vec_env(args.envs, args.seed)
    model = PPO(
        "MlpPolicy",
        vec,
        n_steps=128,
        batch_size=128,
        n_epochs=10,
        learning_rate=3e-4,
        gamma=0.99,
        gae_lambda=0.95,
        ent_coef=0.0,
        policy_kwargs={"net_arch": [64, 64]},
        device="cpu",
        verbose=0,
    )
    curve = Curve(60.0 * args.max_minutes)
    t0 = time.perf_counter()
    model.learn(total_timesteps=args.timesteps, callback=curve)
    train_s = time.perf_counter() - t0
    vec.close()

    env = make_env(args.seed)
    space = env.action_space(env.possible_agents[0])
    seeds = [1000 + i for i in range(args.eval_seeds)]
    trained = [run_episode(env, lambda o: model.predict(o, deterministic=True)[0], s) for s in seeds]
    rng = np.random.default_rng(args.seed)
    rand = [
        run_episode(env, lambda o: rng.uniform(space.low, space.high).astype(np.float32), s) for s in seeds
    ]
    env.close()

    tr_r = np.array([r for r, _ in trained])
    rd_r = np.array([r for r, _ in rand])
    tm, tlo, thi = t_interval(tr_r)
    rm, rlo, rhi = t_interval(rd_r)
    res = {
        "scenario": SCENARIO,
        "timesteps": int(model.num_timesteps),
        "train_minutes": train_s / 60.0,
        "eval_seeds": seeds,
        "trained_returns": tr_r.tolist(),
        "random_returns": rd_r.tolist(),
        "trained_mean_ci95": [tm, tlo, thi],
        "random_mean_ci95": [rm, rlo, rhi],
        "trained_reached": int(sum(r for _, r in trained)),
        "random_reached": int(sum(r for _, r in rand)),
        "beats_random": bool(tlo > rhi),
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "train_reach_victim.json").write_text(json.dumps(res, indent=2) + "\n")
    pts = np.array(curve.points) if curve.points else np.zeros((0, 3))
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    if len(pts):
        ax.plot(pts[:, 0], pts[:, 1], ".", ms=2, alpha=0.3, label="episode return")
        k = max(1, len(pts) // 30)
        smooth = np.convolve(pts[:, 1], np.ones(k) / k, mode="valid")
        ax.plot(pts[k - 1 :, 0], smooth, "-", label=f"running mean ({k} episodes)")
    ax.axhspan(rlo, rhi, color="grey", alpha=0.3, label=f"random policy, 95 % CI ({len(seeds)} seeds)")
    ax.axhline(tm, color="C2", ls="--", label=f"trained, eval mean ({len(seeds)} seeds)")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("episode return")
    ax.set_title(f"PPO on {SCENARIO}: {res['timesteps']} steps, {res['train_minutes']:.1f} min")
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(args.out / "train_reach_victim.png", dpi=120)
    print(
        f"trained {res['timesteps']} steps in {res['train_minutes']:.1f} min\n"
        f"trained policy: mean return {tm:.2f} (95% CI {tlo:.2f}..{thi:.2f}), "
        f"reached {res['trained_reached']}/{len(seeds)}\n"
        f"random policy : mean return {rm:.2f} (95% CI {rlo:.2f}..{rhi:.2f}), "
        f"reached {res['random_reached']}/{len(seeds)}\n"
        f"beats random outside the 95% interval: {res['beats_random']}"
    )


if __name__ == "__main__":
    main()
