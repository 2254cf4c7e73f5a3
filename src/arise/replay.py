"""Replay memory: a preallocated numpy ring buffer with its own seeded Generator.

`terminated` (a fall: no bootstrap) and `truncated` (a time limit: bootstrap) are kept apart, so a
time-limit end still bootstraps. The report's optional range normalisation maps a value x with range r
to (x + r/2) / r, i.e. [-r/2, r/2] onto [0, 1].

With n_step > 1 a sampled transition becomes an n-step one (Sutton & Barto §7.1; Rainbow, D4PG):
r_t + g r_t+1 + ... + g^(k-1) r_t+k-1, s_t+k to bootstrap from and g^k as its discount, with k = n
unless the episode ends first or the memory's newest transition is reached (then k < n). No off-policy
correction, as in those methods: the memory's older actions make the target a little biased.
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
    truncated: np.ndarray    # [B] float32, 1.0 where it ended by a time limit (or mark_episode_end)
    weights: np.ndarray | None = None  # [B] importance-sampling weights (prioritised replay only)
    indices: np.ndarray | None = None  # [B] memory slots, to update their priorities
    discounts: np.ndarray | None = None  # [B] gamma^k of k-step returns (n_step > 1); None: gamma


class TensorBatch(NamedTuple):
    """A Batch's arrays as tensors for an update; the optional ones stay None."""
    obs: torch.Tensor
    actions: torch.Tensor
    rewards: torch.Tensor
    next_obs: torch.Tensor
    terminated: torch.Tensor
    weights: torch.Tensor | None
    discounts: torch.Tensor | None


def as_tensors(batch: Batch, device: torch.device) -> TensorBatch:
    """The arrays an update reads, on `device` (on the CPU they share the arrays' memory: no copy)."""
    on_cpu = device.type == "cpu"

    def tensor(array: np.ndarray | None) -> torch.Tensor | None:
        if array is None:
            return None
        return torch.from_numpy(array) if on_cpu else torch.from_numpy(array).to(device)

    return TensorBatch(*(tensor(x) for x in batch[:5]), tensor(batch.weights), tensor(batch.discounts))


def memory_bytes(capacity: int, obs_dim: int, act_dim: int, prioritized: bool, components: int = 0) -> int:
    """What a full replay memory of `capacity` transitions holds: float32 obs, next obs, action,
    reward, two flags and the reward's components per transition, and with prioritised replay a
    float64 sum tree of twice the next power of two leaves."""
    per_transition = 4 * (2 * obs_dim + act_dim + 3 + components)
    tree = 16 * (1 << max(capacity - 1, 0).bit_length()) if prioritized else 0
    return capacity * per_transition + tree


class ReplayBuffer:
    def __init__(self, capacity: int, obs_dim: int, act_dim: int, seed: int, n_step: int = 1,
                 gamma: float = 0.99, components: int = 0) -> None:
        self.capacity, self.n_step, self.gamma = capacity, n_step, gamma
        self.obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.actions = np.zeros((capacity, act_dim), dtype=np.float32)
        self.rewards = np.zeros(capacity, dtype=np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.terminated = np.zeros(capacity, dtype=np.float32)
        self.truncated = np.zeros(capacity, dtype=np.float32)
        # each step's reward components (bodies.BodyProbe), so that a resume that changes reward_weights
        # weighs the stored rewards anew (reweigh); NaN where a memory saved without them was loaded
        self.components = np.zeros((capacity, components), dtype=np.float32)
        self.rng = np.random.default_rng(seed)
        self.position = 0  # next slot to write
        self.size = 0

    def __len__(self) -> int:
        return self.size

    def remember(self, state: np.ndarray, action: np.ndarray, reward: float, next_state: np.ndarray,
                 terminated: bool, truncated: bool = False, state_range: float | None = None,
                 action_range: float | None = None, components: tuple[float, ...] = ()) -> None:
        """Store one transition, overwriting the oldest once full (the report's `remember`)."""
        i = self.position
        self.components[i] = components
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
        return self.gather(self.rng.integers(0, self.size, size=batch_size))

    def gather(self, idx: np.ndarray) -> Batch:
        """The transitions in slots idx: one-step, or n-step ones where n_step > 1."""
        if self.n_step == 1:
            return Batch(self.obs[idx], self.actions[idx], self.rewards[idx], self.next_obs[idx],
                         self.terminated[idx], self.truncated[idx])
        newest = (self.position - 1) % self.capacity
        last, rewards, steps = idx.copy(), self.rewards[idx].astype(np.float64), np.ones(len(idx))
        going_on = self._continues(idx, newest)
        for k in range(1, self.n_step):
            if not going_on.any():
                break
            following = (last[going_on] + 1) % self.capacity
            last[going_on] = following
            rewards[going_on] += self.gamma ** k * self.rewards[following]
            steps[going_on] += 1
            going_on[going_on] = self._continues(following, newest)
        return Batch(self.obs[idx], self.actions[idx], rewards.astype(np.float32), self.next_obs[last],
                     self.terminated[last], self.truncated[last],
                     discounts=(self.gamma ** steps).astype(np.float32))

    def _continues(self, slots: np.ndarray, newest: int) -> np.ndarray:
        """Whether the transition after each slot is the next step of the same episode."""
        return (self.terminated[slots] == 0) & (self.truncated[slots] == 0) & (slots != newest)

    def mark_episode_end(self) -> None:
        """The newest transition ends its episode though no time limit or fall said so (an epoch's
        reset, an abandoned episode, a resume that starts its episode again): n-step returns must
        not run on into the next one. The mark is the truncated flag (nothing else reads it)."""
        newest = (self.position - 1) % self.capacity
        if self.size and not (self.terminated[newest] or self.truncated[newest]):
            self.truncated[newest] = 1.0

    ARRAYS = ("obs", "actions", "rewards", "next_obs", "terminated", "truncated")

    def reweigh(self, change: np.ndarray) -> int:
        """Add `change` . components to every stored reward whose changed components are known; returns how many."""
        changed = np.flatnonzero(change)
        known = np.flatnonzero(~np.isnan(self.components[: self.size, changed]).any(axis=1))
        self.rewards[known] += self.components[known][:, changed] @ change[changed]
        return len(known)

    def state_dict(self) -> dict[str, Any]:
        """Tensors (not numpy arrays) so that checkpoints load with torch's weights_only=True. They are
        views of the memory (a 1M-transition copy costs seconds): save them before it changes."""
        n = self.size
        arrays = (*self.ARRAYS, "components")  # components apart: load_state_dict takes memories saved without them
        state: dict[str, Any] = {name: torch.from_numpy(getattr(self, name)[:n]) for name in arrays}
        return {**state, "position": self.position, "size": n, "rng": self.rng.bit_generator.state}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        n = state["size"]
        if n > self.capacity:
            raise ValueError(f"saved memory holds {n} transitions, more than capacity {self.capacity}")
        for name in self.ARRAYS:
            getattr(self, name)[:n] = np.asarray(state[name])
        # memories saved before components (or the later ones, as upright) were kept: unknown, so a change of their
        # weights leaves them be
        saved = np.asarray(state["components"]) if "components" in state else np.zeros((n, 0))
        if saved.ndim != 2 or saved.shape[1] > self.components.shape[1]:
            raise ValueError(f"saved components {saved.shape} for {self.components.shape[1]} a transition")
        self.components[:n, :saved.shape[1]] = saved
        self.components[:n, saved.shape[1]:] = np.nan
        self.position, self.size = state["position"] % self.capacity, n
        self.rng.bit_generator.state = state["rng"]


class SumTree:
    """A binary tree whose leaves hold priorities and whose inner nodes hold sums of their children:
    O(log n) updates and O(log n) prefix-sum searches (Schaul et al. 2016, appendix B.2.1)."""

    def __init__(self, capacity: int) -> None:
        self.leaves = max(2, 1 << (capacity - 1).bit_length())  # a power of two >= capacity
        self.nodes = np.zeros(2 * self.leaves, dtype=np.float64)  # node 1 is the root; leaves from self.leaves

    @property
    def total(self) -> float:
        return float(self.nodes[1])

    def priorities(self, indices: np.ndarray) -> np.ndarray:
        return self.nodes[self.leaves + indices]

    def update(self, indices: np.ndarray, priorities: np.ndarray) -> None:
        """Set leaf priorities, then refresh the sums on each path to the root (duplicates allowed)."""
        nodes = self.leaves + np.asarray(indices)
        self.nodes[nodes] = priorities
        while nodes[0] > 1:  # every leaf has the same depth, so the paths climb level by level
            nodes = np.unique(nodes // 2)
            self.nodes[nodes] = self.nodes[2 * nodes] + self.nodes[2 * nodes + 1]

    def set_one(self, index: int, priority: float) -> None:
        """The same for one leaf, without numpy's per-call overhead (once per env step)."""
        node = self.leaves + index
        self.nodes[node] = priority
        while node > 1:
            node //= 2
            self.nodes[node] = self.nodes[2 * node] + self.nodes[2 * node + 1]

    def find(self, prefix_sums: np.ndarray) -> np.ndarray:
        """For each value v in [0, total), the leaf i with sum(p[:i]) <= v < sum(p[:i+1])."""
        nodes = np.ones(len(prefix_sums), dtype=np.int64)
        values = np.asarray(prefix_sums, dtype=np.float64).copy()
        while nodes[0] < self.leaves:  # all paths have the same depth
            left = 2 * nodes
            go_right = values >= self.nodes[left]
            values -= np.where(go_right, self.nodes[left], 0.0)
            nodes = left + go_right
        return nodes - self.leaves


class PrioritizedReplayBuffer(ReplayBuffer):
    """Proportional prioritised replay (Schaul et al. 2016): P(i) = p_i^alpha / sum_k p_k^alpha,
    importance weights w_i = (N P(i))^-beta / max_j w_j, new transitions at the highest priority."""

    def __init__(self, capacity: int, obs_dim: int, act_dim: int, seed: int, alpha: float, epsilon: float,
                 n_step: int = 1, gamma: float = 0.99, components: int = 0) -> None:
        super().__init__(capacity, obs_dim, act_dim, seed, n_step, gamma, components)
        self.alpha, self.epsilon = alpha, epsilon
        self.tree = SumTree(capacity)
        self.max_priority = 1.0
        self.beta = 1.0

    def remember(self, state: np.ndarray, action: np.ndarray, reward: float, next_state: np.ndarray,
                 terminated: bool, truncated: bool = False, state_range: float | None = None,
                 action_range: float | None = None, components: tuple[float, ...] = ()) -> None:
        index = self.position
        super().remember(state, action, reward, next_state, terminated, truncated, state_range, action_range,
                         components)
        self.tree.set_one(index, self.max_priority)

    def samples(self, batch_size: int) -> Batch:
        """Stratified: one draw from each of batch_size equal slices of the priority mass."""
        if batch_size > self.size:
            raise ValueError(f"cannot sample {batch_size} transitions from a memory of {self.size}")
        edges = (np.arange(batch_size) + self.rng.random(batch_size)) * (self.tree.total / batch_size)
        idx = np.minimum(self.tree.find(np.minimum(edges, np.nextafter(self.tree.total, 0))), self.size - 1)
        probabilities = self.tree.priorities(idx) / self.tree.total
        weights = (self.size * probabilities) ** -self.beta
        return self.gather(idx)._replace(weights=(weights / weights.max()).astype(np.float32), indices=idx)

    def update_priorities(self, indices: np.ndarray, td_errors: np.ndarray) -> None:
        priorities = (np.abs(td_errors) + self.epsilon) ** self.alpha
        self.tree.update(indices, priorities)
        self.max_priority = max(self.max_priority, float(priorities.max()))

    def state_dict(self) -> dict[str, Any]:
        return {**super().state_dict(), "tree": torch.from_numpy(self.tree.nodes.copy()),
                "max_priority": self.max_priority, "beta": self.beta}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self.tree.nodes[:] = np.asarray(state["tree"])
        self.max_priority, self.beta = state["max_priority"], state["beta"]
