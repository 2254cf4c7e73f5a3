"""What every off-policy algorithm sets before building its nets (DDPG, TD3, SAC, TQC, CrossQ)."""

from __future__ import annotations

import numpy as np
import torch

from arise.config import RunConfig


class OffPolicyBase:
    """The run's config, the sizes acted on, the torch device, and the slot for prioritised replay's new
    priorities (Algorithm.td_errors)."""

    def __init__(self, config: RunConfig, obs_dim: int, act_dim: int) -> None:
        self.config = config
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.td_errors: np.ndarray | None = None  # of the last update's batch, for prioritised replay
        self.device = torch.device(config.torch_device)
