"""The algorithm contracts: all the training loops know of an algorithm (Algorithm off-policy, OnPolicyAlgorithm
on-policy)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from arise.replay import Batch

if TYPE_CHECKING:
    from arise.algos.onpolicy import Rollout, Sample
    from arise.fast.env_process import EnvProcess


class Algorithm(Protocol):
    """An agent acting in [-1, 1]^act_dim and learning from replayed batches."""

    obs_dim: int  # the sizes it acts on
    act_dim: int
    td_errors: np.ndarray | None  # |TD error| of each transition of the last update's batch (new PER priorities)

    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        """An action in [-1, 1]^act_dim; explore adds the algorithm's exploration."""

    def update(self, batch: Batch) -> dict[str, float]:
        """One gradient step; returns its losses and statistics (logged as train/<name>)."""

    def reset_noise(self) -> None:
        """Called at the start of every episode."""

    def begin_epoch(self, epoch: int) -> None:
        """Called at the start of every epoch: epoch-driven schedules (noise, learning rates)."""

    def observe(self, obs: np.ndarray) -> None:
        """An observation the run met (a reset's or a step's): observation statistics learn from it."""

    def schedule(self) -> dict[str, float]:
        """The scheduled values in force, as metrics: rollout/noise_scale, train/actor_lr, train/critic_lr."""

    def offload(self, worker: EnvProcess) -> None:
        """With env_process, the env's child process, which idles while this one updates: an algorithm may hand it
        work that reads nothing the update changes (DDPG: its TD targets, fast/remote_targets.py); others ignore it."""

    def prefetch(self, batch: Batch) -> None:
        """The next update's batch, sampled before the act and env step it overlaps: offloaded work on it starts."""

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


class OnPolicyAlgorithm(Protocol):
    """An agent acting in [-1, 1]^act_dim and learning from rollouts of its own policy (PPO, TRPO): all the
    on-policy loop (training/rollouts.py) knows of it. Evaluations, policy files and `arise walk` use act,
    reset_noise and the state, as they do an Algorithm's."""

    obs_dim: int
    act_dim: int

    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        """An action in [-1, 1]^act_dim for one observation; explore samples instead of taking the mean."""

    def reset_noise(self) -> None:
        """Called at the start of every evaluation episode: nothing to reset (no noise process)."""

    def observe(self, obs: np.ndarray) -> None:
        """Observations the run met, one row per env: observation statistics learn from them."""

    def explore(self, obs: np.ndarray) -> Sample:
        """Sampled actions, their log-probabilities and the states' values for one observation per env."""

    def values(self, obs: np.ndarray) -> np.ndarray:
        """V of raw observations (where a time limit cut an episode, and after a rollout's last step)."""

    def update(self, rollout: Rollout) -> dict[str, float]:
        """Learn from one rollout; returns its losses and statistics (logged as train/<name>)."""

    def schedule(self) -> dict[str, float]:
        """The learning rates in force, as metrics: train/actor_lr, train/critic_lr."""

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...
