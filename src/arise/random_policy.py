"""The report's random benchmark (§2.4, fig. 4): how long does a body live on uniform random actions?"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from arise.envs import make_env


@dataclass(frozen=True)
class RandomBenchmark:
    env: str
    episodes: int
    seed: int
    best_time_alive: int
    average_time_alive: float
    average_reward: float
    average_reward_per_action: float
    rewards: list[float]
    lengths: list[int]

    def summary(self) -> str:
        return (f"random policy on {self.env} over {self.episodes} episodes: best time alive "
                f"{self.best_time_alive} steps, average {self.average_time_alive:.2f} steps, average reward "
                f"{self.average_reward:.2f} ({self.average_reward_per_action:.3f} per action)")


def run_random(env_name: str, episodes: int, seed: int) -> RandomBenchmark:
    env = make_env(env_name)
    env.action_space.seed(seed)
    rewards, lengths = [], []
    try:
        for i in range(episodes):
            env.reset(seed=seed + i)
            total, length, done = 0.0, 0, False
            while not done:
                _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
                total += float(reward)
                length += 1
                done = terminated or truncated
            rewards.append(total)
            lengths.append(length)
    finally:
        env.close()
    return RandomBenchmark(env_name, episodes, seed, int(max(lengths)), float(np.mean(lengths)),
                           float(np.mean(rewards)), float(np.sum(rewards) / np.sum(lengths)), rewards, lengths)


def save(result: RandomBenchmark, out_dir: Path) -> Path:
    from arise.plots import random_policy_figure

    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "random.json").write_text(json.dumps(asdict(result), indent=2) + "\n")
    return random_policy_figure(result.rewards, result.lengths, out_dir / "random.png",
                                title=f"Random policy on {result.env}: best time alive {result.best_time_alive} "
                                      f"steps, average {result.average_time_alive:.2f}")
