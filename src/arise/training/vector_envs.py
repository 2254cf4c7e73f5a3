"""The on-policy loop's envs: a Gymnasium vector env (autoreset SAME_STEP) of n_envs sub-envs, each wrapped in an
EpisodeRecorder that keeps, inside the sub-env (so in its own process with vector_env async):

- its episodes' returns, lengths, falls and body metrics (bodies.py), handed over after each rollout;
- what replays its episode in progress: the env's generator before the episode's reset (or the reset's seed) and
  the actions since, so that a resumed run rebuilds each env's state exactly without pickling a simulator;
- a guard against the NaN/inf a simulator may emit: such a step ends the episode as a time
  limit would, at the last finite observation, with reward 0, and is counted;
- the env's info, which it reads there: the loop gets only the vector env's own (final_obs).

In SAME_STEP mode an episode's last step returns the next episode's first observation and its own last one in
info["final_obs"]: every step of a rollout is a transition of one episode, never one from a last state to a first.
"""

from __future__ import annotations

import functools
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv, VectorEnv

from arise.config import RunConfig
from arise.envs.bodies import BodyProbe, EpisodeTracker, make_probe
from arise.envs.registry import make_env, nonfinite_field


class EpisodeRecorder(gym.Wrapper):
    """One sub-env: its finished episodes, the replay of its episode in progress, the non-finite guard."""

    def __init__(self, env: gym.Env, index: int) -> None:
        super().__init__(env)
        self.index = index  # its place in the vector env: replay() picks its own record
        self.tracker = EpisodeTracker(make_probe(env))
        self.finished: list[dict[str, float]] = []
        self.start: dict[str, Any] = {"seed": None, "rng": None}
        self.actions: list[np.ndarray] = []
        self.obs: np.ndarray | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        # an unseeded reset draws from the env's generator: its state before the draw replays it
        rng = None if seed is not None else self.env.np_random.bit_generator.state
        self.obs, info = self.env.reset(seed=seed, options=options)
        self.start, self.actions = {"seed": seed, "rng": rng}, []
        self.episode_return, self.length, self.nonfinite = 0.0, 0, 0
        self.tracker.start()
        return self.obs, info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.actions.append(np.array(action, dtype=np.float32))
        obs, reward, terminated, truncated, info = self.env.step(action)
        if nonfinite_field(obs, reward) is not None:  # the episode ends at its last finite state
            obs, reward, terminated, truncated, self.nonfinite = self.obs, 0.0, False, True, 1
        else:
            self.tracker.step(info)
        self.episode_return += float(reward)
        self.length += 1
        self.obs = obs
        if terminated or truncated:
            self.finished.append({"episode_reward": self.episode_return, "episode_length": self.length,
                                  "fell": float(terminated), "nonfinite": self.nonfinite, **self.tracker.finish()})
        # the info stays here, read by the tracker: the vector env would batch its every key at every step (~20 us)
        return obs, reward, terminated, truncated, {}

    def take_finished(self) -> list[dict[str, float]]:
        """The episodes finished since the last call, in order."""
        finished, self.finished = self.finished, []
        return finished

    def replay_record(self) -> dict[str, Any]:
        """What replays the episode in progress (a checkpoint holds it: tensors, not arrays, for weights_only)."""
        actions = np.stack(self.actions) if self.actions else np.zeros((0, *self.action_space.shape), np.float32)
        return {**self.start, "actions": torch.from_numpy(actions)}

    def replay(self, records: list[dict[str, Any]]) -> np.ndarray:
        """Replay this env's record of `records` (one per env): the reset, then the actions; returns the
        observation it arrives at."""
        record = records[self.index]
        if record["seed"] is None:
            self.env.np_random.bit_generator.state = record["rng"]  # in place: aliases of the generator follow
        self.reset(seed=record["seed"])
        for action in record["actions"].numpy():
            self.step(action)
        return self.obs


def body_probe(env_name: str) -> BodyProbe | None:
    """The body's probe, which names its metrics (the run's log columns), from an env of its own, closed."""
    env = make_env(env_name)
    try:
        return make_probe(env)
    finally:
        env.close()


def _recorded(env_name: str, index: int) -> gym.Env:
    return EpisodeRecorder(make_env(env_name), index)


def vector_env(config: RunConfig) -> VectorEnv:
    """n_envs recorded envs, sync or async, autoreset SAME_STEP; seeded by the caller's first reset."""
    makers = [functools.partial(_recorded, config.env, index) for index in range(config.n_envs)]
    # copy=False: the loop reads each step's observations before the next step overwrites them
    if config.vector_env == "async":
        return AsyncVectorEnv(makers, autoreset_mode=AutoresetMode.SAME_STEP, copy=False)
    return SyncVectorEnv(makers, autoreset_mode=AutoresetMode.SAME_STEP, copy=False)
