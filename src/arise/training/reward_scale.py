"""Reward scaling for the on-policy loop (normalize_reward), as Stable-Baselines3's VecNormalize does it: each env's
discounted return R <- gamma * R + r feeds a running variance, and rewards are divided by its std (not centred:
a shifted reward would change what a fall costs), clipped to +-10. A return restarts where its episode ends. The
statistics and the running returns are saved with each checkpoint, so a resumed run scales as before."""

from __future__ import annotations

from typing import Any

import numpy as np

from arise.algos.running_stats import CLIP, EPSILON, RunningMeanStd


class ReturnScaler:
    def __init__(self, n_envs: int, gamma: float) -> None:
        self.gamma = gamma
        self.returns = np.zeros(n_envs)
        self.stats = RunningMeanStd(1)

    def __call__(self, rewards: np.ndarray, ended: np.ndarray) -> np.ndarray:
        """The scaled rewards of one step of every env; `ended` marks the envs whose episode ended at it."""
        self.returns = self.returns * self.gamma + rewards
        for value in self.returns:
            self.stats.update(np.array([value]))
        scaled = np.clip(rewards / np.sqrt(self.stats.var[0] + EPSILON), -CLIP, CLIP)
        self.returns[ended] = 0.0
        return scaled

    def state_dict(self) -> dict[str, Any]:
        return {"returns": self.returns.tolist(), "stats": self.stats.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if len(state["returns"]) != len(self.returns):
            raise ValueError(f"{len(state['returns'])} envs' returns for {len(self.returns)} envs")
        self.returns = np.array(state["returns"], dtype=np.float64)
        self.stats.load_state_dict(state["stats"])
