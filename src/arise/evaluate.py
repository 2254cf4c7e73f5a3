"""Deterministic evaluation episodes, always in an env of their own (never the training env)."""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from arise import checkpoint
from arise.algos import Algorithm, make_algorithm
from arise.config import RunConfig, validate

EVAL_SEED_OFFSET = 10_000  # evaluation episodes use their own seeds, the same at every evaluation


@dataclass(frozen=True)
class Episode:
    reward: float
    length: int
    terminated: bool  # ended by a fall rather than a time limit


@dataclass(frozen=True)
class Evaluation:
    episodes: list[Episode]

    @property
    def returns(self) -> np.ndarray:
        return np.array([e.reward for e in self.episodes])

    @property
    def mean(self) -> float:
        return float(self.returns.mean())

    @property
    def std(self) -> float:
        return float(self.returns.std())

    @property
    def mean_length(self) -> float:
        return float(np.mean([e.length for e in self.episodes]))

    def summary(self) -> str:
        return (f"return {self.mean:.1f} ± {self.std:.1f} over {len(self.episodes)} episodes "
                f"(length {self.mean_length:.0f}, falls {sum(e.terminated for e in self.episodes)})")


def run_episode(agent: Algorithm, env: gym.Env, seed: int, explore: bool = False) -> Episode:
    obs, _ = env.reset(seed=seed)
    agent.reset_noise()
    total, length = 0.0, 0
    while True:
        obs, reward, terminated, truncated, _ = env.step(agent.act(obs, explore=explore))
        total += float(reward)
        length += 1
        if terminated or truncated:
            return Episode(total, length, bool(terminated))


def evaluate(agent: Algorithm, env: gym.Env, episodes: int, seed: int) -> Evaluation:
    return Evaluation([run_episode(agent, env, seed + EVAL_SEED_OFFSET + i) for i in range(episodes)])


def load_agent(path: str, which: str = "latest.pt") -> tuple[RunConfig, Algorithm]:
    """The config and agent stored in a checkpoint (file or run directory), on the CPU."""
    payload = checkpoint.load(path, which)
    config = validate({**payload["config"], "device": "cpu", "load_weights": False, "weights_path": None,
                       "train": True}, source=f"config stored in {path}")
    agent = make_algorithm(config, payload["obs_dim"], payload["act_dim"], config.seed)
    agent.load_state_dict(payload["agent"])
    return config, agent
