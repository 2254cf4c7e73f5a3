"""Observation normalisation with running statistics, wrapped around any algorithm.

The replay memory keeps raw observations; they are normalised with the current statistics when
acted on and when sampled, so old transitions never carry stale statistics. The statistics travel
in the agent's state_dict, so checkpoints evaluate correctly.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from arise.algos.contract import Algorithm
from arise.algos.running_stats import RunningMeanStd
from arise.replay import Batch

if TYPE_CHECKING:
    from arise.fast.env_process import EnvProcess

class NormalizedObservations:
    """An Algorithm that sees normalised observations; `observe` feeds the statistics."""

    def __init__(self, agent: Algorithm, obs_dim: int) -> None:
        self.agent = agent
        self.stats = RunningMeanStd(obs_dim)

    def observe(self, obs: np.ndarray) -> None:
        self.stats.update(obs)

    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        return self.agent.act(self.stats.normalize(obs), explore)

    def update(self, batch: Batch) -> dict[str, float]:
        return self.agent.update(batch._replace(obs=self.stats.normalize(batch.obs),
                                                next_obs=self.stats.normalize(batch.next_obs)))

    def reset_noise(self) -> None:
        self.agent.reset_noise()

    def begin_epoch(self, epoch: int) -> None:
        self.agent.begin_epoch(epoch)

    def schedule(self) -> dict[str, float]:
        return self.agent.schedule()

    def offload(self, worker: EnvProcess) -> None:
        pass  # the targets read normalised states, whose statistics live in this process

    def prefetch(self, batch: Batch) -> None:
        pass

    @property
    def td_errors(self) -> np.ndarray | None:
        return self.agent.td_errors

    def state_dict(self) -> dict[str, Any]:
        return {**self.agent.state_dict(), "obs_normalizer": self.stats.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.agent.load_state_dict(state)
        self.stats.load_state_dict(state["obs_normalizer"])

    def __getattr__(self, name: str) -> Any:  # the wrapped agent's own attributes (noise_scale, optimisers)
        return getattr(self.agent, name)
