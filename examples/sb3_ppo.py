"""Train a Stable-Baselines3 PPO agent on ``pmoloc/SoftActuator-v0`` and score it as a run.

    pip install -e ".[examples]"          # stable-baselines3 (pinned; torch stays as it is)
    python examples/sb3_ppo.py            # 20 000 steps on actuator A, then one evaluation
    python examples/sb3_ppo.py --timesteps 2048 --actuator B

The environment is the simulator ``run.py`` drives (valve lag, hysteresis, creep, sensor
noise) with its references; the reward is PMOLOC's negative saturating cost. The agent sees
``[angle, pressure, reference]`` and commands a pressure, rescaled to ``[-1, 1]`` (RL agents
expect a symmetric action box). After training it is evaluated on a reference it has not seen
(``reset(seed=seed + 1)``); the episode's last ``info`` carries the tracking error of each
iteration (eq. 12), the same numbers a run's ``tracking_error`` metric holds.

torch runs with one thread: the networks are small, and on a machine whose cores are busy a
second thread per process makes the threads wait for each other instead of working.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import PPO

import pmoloc.integrations.envs  # noqa: F401  (registers pmoloc/SoftActuator-v0)


def train_and_evaluate(timesteps: int, actuator: str = "A", seed: int = 0) -> np.ndarray:
    """Train PPO for ``timesteps`` environment steps; return the evaluation's per-iteration
    tracking errors (deg), one per reference step."""
    torch.set_num_threads(1)
    env = gym.wrappers.RescaleAction(
        gym.make("pmoloc/SoftActuator-v0", actuator=actuator), np.float32(-1), np.float32(1)
    )
    n_steps = min(2048, max(64, timesteps))  # rollout length: at most the whole budget
    agent = PPO("MlpPolicy", env, n_steps=n_steps, batch_size=64, seed=seed, device="cpu")
    agent.learn(total_timesteps=timesteps)
    obs, info = env.reset(seed=seed + 1)
    while "tracking_errors" not in info:  # the episode's last step carries the metrics
        action, _ = agent.predict(obs, deterministic=True)
        obs, _reward, _terminated, _truncated, info = env.step(action)
    return np.asarray(info["tracking_errors"], dtype=float)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--timesteps", type=int, default=20_000, help="training steps (0.1 s each)")
    parser.add_argument("--actuator", default="A", help="A, B or C")
    parser.add_argument("--seed", type=int, default=0, help="seed of the agent and the training")
    args = parser.parse_args(argv)
    errors = train_and_evaluate(args.timesteps, args.actuator, args.seed)
    print("tracking error per iteration (deg):", " ".join(f"{e:.2f}" for e in errors))
    print(f"mean tracking error {errors.mean():.2f} deg over {errors.size} iterations")


if __name__ == "__main__":
    main()
