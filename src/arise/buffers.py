"""Replay memory: a preallocated numpy ring buffer with its own seeded Generator.

`terminated` (a fall: no bootstrap) and `truncated` (a time limit: bootstrap) are kept apart, so a
time-limit end still bootstraps. The report's optional range normalisation maps a value x with
range r to (x + r/2) / r, i.e. [-r/2, r/2] onto [0, 1].
"""

from __future__ import annotations

from typing import Any, NamedTuple, TypeVar

import numpy as np
import torch

ArrayT = TypeVar("ArrayT")


def range_normalize(x: ArrayT, value_range: float | None) -> ArrayT:
    """The report's normalisation (§3.2.2), for arrays and tensors; identity when value_range is None."""
    return x if value_range is None else (x + value_range / 2) / value_range


class Batch(NamedTuple):
    obs: np.ndarray          # [B, obs_dim] float32
    actions: np.ndarray      # [B, act_dim] float32
    rewards: np.ndarray      # [B] float32
    next_obs: np.ndarray     # [B, obs_dim] float32
    terminated: np.ndarray   # [B] float32, 1.0 where the episode ended by a fall
    truncated: np.ndarray    # [B] float32, 1.0 where it ended by a time limit


class ReplayBuffer:
    def __init__(self, capacity: int, obs_dim: int, act_dim: int, seed: int) -> None:
        self.capacity = capacity
        self.obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.actions = np.zeros((capacity, act_dim), dtype=np.float32)
        self.rewards = np.zeros(capacity, dtype=np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.terminated = np.zeros(capacity, dtype=np.float32)
        self.truncated = np.zeros(capacity, dtype=np.float32)
        self.rng = np.random.default_rng(seed)
        self.position = 0  # next slot to write
        self.size = 0

    def __len__(self) -> int:
        return self.size

    def remember(self, state: np.ndarray, action: np.ndarray, reward: float, next_state: np.ndarray,
                 terminated: bool, truncated: bool = False, state_range: float | None = None,
                 action_range: float | None = None) -> None:
        """Store one transition, overwriting the oldest once full (the report's `remember`)."""
        i = self.position
        self.obs[i] = range_normalize(state, state_range)
        self.actions[i] = range_normalize(action, action_range)
        self.rewards[i] = reward
        self.next_obs[i] = range_normalize(next_state, state_range)
        self.terminated[i] = terminated
        self.truncated[i] = truncated
        self.position = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def samples(self, batch_size: int) -> Batch:
        """Uniformly random transitions (with replacement), breaking temporal correlation."""
        if batch_size > self.size:
            raise ValueError(f"cannot sample {batch_size} transitions from a memory of {self.size}")
        idx = self.rng.integers(0, self.size, size=batch_size)
        return Batch(self.obs[idx], self.actions[idx], self.rewards[idx], self.next_obs[idx],
                     self.terminated[idx], self.truncated[idx])

    ARRAYS = ("obs", "actions", "rewards", "next_obs", "terminated", "truncated")

    def state_dict(self) -> dict[str, Any]:
        """Tensors (not numpy arrays) so that checkpoints load with torch's weights_only=True."""
        n = self.size
        state: dict[str, Any] = {name: torch.from_numpy(getattr(self, name)[:n].copy()) for name in self.ARRAYS}
        return {**state, "position": self.position, "size": n, "rng": self.rng.bit_generator.state}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        n = state["size"]
        if n > self.capacity:
            raise ValueError(f"saved memory holds {n} transitions, more than capacity {self.capacity}")
        for name in self.ARRAYS:
            getattr(self, name)[:n] = np.asarray(state[name])
        self.position, self.size = state["position"] % self.capacity, n
        self.rng.bit_generator.state = state["rng"]
