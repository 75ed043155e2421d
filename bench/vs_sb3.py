"""Training steps/s: Stable-Baselines3's PyTorch DQN through our Gymnasium adapter vs our DQN.

Both train one DQN agent on the same environment (one drone, 2 users, 2 pilots,
n = 3, so the paper's 1936-state one-hot input) with the paper's network (one
hidden ReLU layer of 500) and Table II hyperparameters: Adam at 1e-4, replay
memory 1000, minibatch 10, γ = 0.99, one gradient step per environment step,
target copy every 60 episodes. Differences that do not change the work per
step: SB3 uses the Huber loss, clips gradients at norm 10 and decays ε linearly.

SB3 steps the environment on the host through :class:`jaxuav.wrappers.GymnasiumEnv`
(one jitted call per step); ours runs whole episodes inside one compiled scan.
Each side runs in its own subprocess and the parent prints steps/s and the ratio
measured in the same run.

    pip install torch==2.13.0 stable-baselines3 && pip install -e ".[gymnasium]"
    python bench/vs_sb3.py --sb3-steps 3000 --episode-length 200
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def env_config(episode_length: int):
    import jaxuav

    return jaxuav.EnvConfig(num_uavs=1, episode_length=episode_length)


def measure_sb3(steps: int, episode_length: int) -> dict:
    import torch
    from stable_baselines3 import DQN

    from jaxuav.wrappers import GymnasiumEnv

    env = GymnasiumEnv(env_config(episode_length))
    model = DQN(
        "MlpPolicy",
        env,
        learning_rate=1e-4,
        buffer_size=1000,
        learning_starts=10,
        batch_size=10,
        gamma=0.99,
        train_freq=1,
        gradient_steps=1,
        target_update_interval=60 * episode_length,
        exploration_initial_eps=0.9,
        exploration_final_eps=0.001,
        exploration_fraction=1.0,
        policy_kwargs={"net_arch": [500]},
        seed=0,
        verbose=0,
    )
    model.learn(total_timesteps=200)  # warm-up: jit of the env, torch kernels
    start = time.perf_counter()
    model.learn(total_timesteps=steps, reset_num_timesteps=False)
    wall = time.perf_counter() - start
    return {"steps_per_s": steps / wall, "wall_s": wall, "torch_threads": torch.get_num_threads()}


def measure_ours(seeds: int, episode_length: int, repeats: int) -> dict:
    from chunk_timing import chunk_times

    from train.config import preset

    cfg = preset(
        "paper",
        num_episodes=1,
        chunk_episodes=1,
        env_overrides={"num_uavs": 1, "episode_length": episode_length},
    )
    times = chunk_times(cfg, seeds, repeats)
    return {"steps_per_s": seeds * episode_length / min(times), "seeds": seeds}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sb3-steps", type=int, default=3000)
    p.add_argument("--episode-length", type=int, default=200)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--child", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child == "sb3":
        print(json.dumps(measure_sb3(args.sb3_steps, args.episode_length)))
        return
    if args.child:
        print(json.dumps(measure_ours(int(args.child), args.episode_length, args.repeats)))
        return
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    report = {"threads": "PJRT_NPROC=1" if env.get("PJRT_NPROC") == "1" else "default"}
    for name, child in (("sb3", "sb3"), ("ours_1_seed", "1"), ("ours_8_seeds", "8")):
        cmd = [sys.executable, __file__, "--child", child, "--sb3-steps", str(args.sb3_steps)]
        cmd += ["--episode-length", str(args.episode_length), "--repeats", str(args.repeats)]
        out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
        report[name] = json.loads(out.stdout.strip().splitlines()[-1])
    sb3 = report["sb3"]["steps_per_s"]
    report["ratio_ours_1_seed_to_sb3"] = report["ours_1_seed"]["steps_per_s"] / sb3
    report["ratio_ours_8_seeds_to_sb3"] = report["ours_8_seeds"]["steps_per_s"] / sb3
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
