"""RLlib's and TorchRL's own environment checks on every shipped scenario, with coopsim.wrappers.

    pip install -e '.[rl]'
    python examples/check_trainers.py [--scenarios earthquake indoor_lab]

For each scenario and each observation mode (``flat`` raw readings, ``features`` thesis features) it
runs RLlib's ``check_multiagent_environments`` on ``ParallelPettingZooEnv(rl_env(...))`` and TorchRL's
``check_env_specs`` on ``PettingZooWrapper(rl_env(...))`` (unpadded: both take per-agent spaces), with
8 x 8 camera images. Prints one line per check and exits 1 if any failed.

TorchRL's check is a script, not a CI test: TorchRL needs torch (~2 GB with its CUDA libraries from
PyPI), which is in the ``rl`` extra only. RLlib's check also runs in CI
(``tests/test_env_rl.py::test_rllib_check_multiagent_environments``, the ``ray`` extra).
"""

from __future__ import annotations

import argparse
import logging
import sys
import traceback
import warnings

from coopsim.resources import shipped_scenarios
from coopsim.wrappers import rl_env


def rllib_check(name: str, mode: str) -> None:
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv
    from ray.rllib.utils.pre_checks.env import check_multiagent_environments

    env = ParallelPettingZooEnv(rl_env(name, observation=mode, pad=False, seed=0, camera_size=(8, 8)))
    check_multiagent_environments(env)
    env.close()


def torchrl_check(name: str, mode: str) -> None:
    from torchrl.envs import PettingZooWrapper
    from torchrl.envs.utils import check_env_specs

    env = PettingZooWrapper(
        rl_env(name, observation=mode, pad=False, seed=0, camera_size=(8, 8)), use_mask=True
    )
    check_env_specs(env, seed=0)
    env.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", nargs="*", default=[s.stem for s in shipped_scenarios()])
    args = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)
    warnings.filterwarnings("ignore", message="PettingZoo in TorchRL is tested")
    failed = 0
    for name in args.scenarios:
        for mode in ("flat", "features"):
            for label, check in (
                ("RLlib check_multiagent_environments", rllib_check),
                ("TorchRL check_env_specs", torchrl_check),
            ):
                try:
                    check(name, mode)
                    print(f"{name:12s} {mode:8s} {label}: ok", flush=True)
                except Exception:  # noqa: BLE001 - report every failure, then exit 1
                    failed += 1
                    print(f"{name:12s} {mode:8s} {label}: FAILED\n{traceback.format_exc()}", flush=True)
    print(f"{failed} failed")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
