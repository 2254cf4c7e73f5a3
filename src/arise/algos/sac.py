"""Soft Actor-Critic with automatic entropy tuning (Haarnoja et al. 2018, "SAC: algorithms and
applications", Algorithm 1), with the paper's defaults.

Per update, with a batch (s, a, r, s', terminated) and alpha = exp(log_alpha):
    a' ~ pi(.|s'),  y = r + gamma * (1 - terminated) * (min(Q1', Q2')(s', a') - alpha * log pi(a'|s'))   eq. 3
    L_Q  = mean (y - Q1(s, a))^2 + mean (y - Q2(s, a))^2                                                  eq. 5
    a~ ~ pi(.|s) (reparameterised),  L_pi = mean (alpha * log pi(a~|s) - min(Q1, Q2)(s, a~))             eq. 7
    L_alpha = -mean log_alpha * (log pi(a~|s) + target_entropy)                                           eq. 18
    theta' <- tau * theta + (1 - tau) * theta'                                                            critics only
Exploration is the policy's own sampling; act(explore=False) returns tanh(mean).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from arise.bf16 import in_configured_precision
from arise.buffers import Batch
from arise.config import RunConfig
from arise.nets import (
    FlatAdam,
    SquashedGaussianActor,
    TwinQCritic,
    flat_adam,
    load_state_dicts,
    no_weight_grads,
    polyak_update,
    state_dicts,
    target_copy,
    weighted_mse,
)
from arise.noise import schedule_learning_rates

# networks and optimisers saved by name
PARTS = ("actor", "critic", "critic_target", "actor_optimizer", "critic_optimizer", "alpha_optimizer")


class SAC:
    def __init__(self, config: RunConfig, obs_dim: int, act_dim: int, seed: int) -> None:
        self.config = config
        self.device = torch.device(config.torch_device)
        init = torch.Generator().manual_seed(seed)
        self.actor = SquashedGaussianActor(obs_dim, act_dim, config.actor_layers, init).to(self.device)
        self.critic = TwinQCritic(obs_dim, act_dim, config.critic_layers, init).to(self.device)
        self.critic_target = target_copy(self.critic)
        self.actor_optimizer = flat_adam(self.actor, config.actor_learning_rate)
        self.critic_optimizer = flat_adam(self.critic, config.critic_learning_rate, config.critic_weight_decay)
        self.log_alpha = torch.tensor([math.log(config.initial_alpha)], device=self.device, requires_grad=True)
        self.alpha_optimizer = FlatAdam([self.log_alpha], self.log_alpha, lr=config.alpha_learning_rate)
        self.target_entropy = -float(act_dim) if config.target_entropy is None else config.target_entropy
        self.begin_epoch(0)

    def begin_epoch(self, epoch: int) -> None:
        c = self.config
        self.epoch = epoch
        schedule_learning_rates(epoch, c, self.actor_optimizer, self.critic_optimizer)

    @torch.inference_mode()
    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        state = torch.as_tensor(obs, dtype=torch.float32, device=self.device).unsqueeze(0)
        action = self.actor.sample(state)[0] if explore else self.actor.deterministic(state)
        return action[0].cpu().numpy()

    def reset_noise(self) -> None:
        pass  # exploration is the policy's own sampling

    @property
    def alpha(self) -> torch.Tensor:
        return self.log_alpha.detach().exp()

    def td_target(self, rewards: torch.Tensor, next_obs: torch.Tensor, terminated: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            next_action, next_log_prob = self.actor.sample(next_obs)
            next_q = torch.minimum(*self.critic_target(next_obs, next_action)) - self.alpha * next_log_prob
            return rewards + self.config.gamma * (1.0 - terminated) * next_q

    @in_configured_precision
    def update(self, batch: Batch) -> dict[str, float]:
        obs, actions, rewards, next_obs, terminated = (torch.from_numpy(x).to(self.device) for x in batch[:5])
        target = self.td_target(rewards, next_obs, terminated)
        q1, q2 = self.critic(obs, actions)
        assert q1.shape == target.shape == (rewards.shape[0],), f"TD shapes {q1.shape} vs {target.shape}"
        weights = None if batch.weights is None else torch.from_numpy(batch.weights).to(self.device)
        critic_loss = weighted_mse(q1, target, weights) + weighted_mse(q2, target, weights)
        self.td_errors = (q1 - target).abs().numpy(force=True)  # for prioritised replay
        self.critic_optimizer.step(critic_loss)

        action, log_prob = self.actor.sample(obs)
        with no_weight_grads(self.critic):  # the critics' weights get no gradient
            actor_loss = (self.alpha * log_prob - torch.minimum(*self.critic(obs, action))).mean()
            self.actor_optimizer.step(actor_loss)
        alpha_loss = -(self.log_alpha * (log_prob.detach() + self.target_entropy)).mean()
        self.alpha_optimizer.step(alpha_loss)

        polyak_update(self.critic, self.critic_target, self.config.tau)
        values = torch.stack([critic_loss.detach(), actor_loss.detach(), q1.detach().mean(), self.alpha[0],
                              -log_prob.detach().mean()]).tolist()
        return dict(zip(("critic_loss", "actor_loss", "q_mean", "alpha", "entropy"), values, strict=True))

    def state_dict(self) -> dict[str, Any]:
        return {**state_dicts(self, PARTS), "log_alpha": self.log_alpha.detach().clone(), "epoch": self.epoch}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        load_state_dicts(self, state, PARTS)
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        self.begin_epoch(state["epoch"])
