"""Twin Delayed DDPG (Fujimoto et al. 2018, Algorithm 1), with the paper's defaults.

Per update, with a batch (s, a, r, s', terminated):
    a~  = clip(mu'(s') + clip(N(0, target_noise), -c, c), -1, 1)      target policy smoothing (eq. 15)
    y   = r + gamma * (1 - terminated) * min(Q1'(s', a~), Q2'(s', a~)) clipped double Q (eq. 10)
    L_Q = mean (y - Q1(s, a))^2 + mean (y - Q2(s, a))^2
every `policy_delay` updates:
    L_mu = -mean Q1(s, mu(s))                                          deterministic policy gradient
    theta' <- tau * theta + (1 - tau) * theta'                         actor and both critics
Exploration: mu(s) + N(0, sigma) in the [-1, 1] action space, clipped.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from arise.bf16 import in_configured_precision
from arise.buffers import Batch
from arise.config import RunConfig
from arise.nets import (
    DeterministicActor,
    TwinQCritic,
    flat_adam,
    load_state_dicts,
    no_weight_grads,
    polyak_update,
    state_dicts,
    target_copy,
    weighted_mse,
)
from arise.noise import schedule_learning_rates, scheduled_noise_scale

# networks and optimisers saved by name
PARTS = ("actor", "critic", "actor_target", "critic_target", "actor_optimizer", "critic_optimizer")


class TD3:
    def __init__(self, config: RunConfig, obs_dim: int, act_dim: int, seed: int) -> None:
        self.config = config
        self.act_dim = act_dim
        self.device = torch.device(config.torch_device)
        init = torch.Generator().manual_seed(seed)
        self.actor = DeterministicActor(obs_dim, act_dim, config.actor_layers, False, 0.0, init,
                                        config.final_layer_init).to(self.device)
        self.critic = TwinQCritic(obs_dim, act_dim, config.critic_layers, init).to(self.device)
        self.actor_target = target_copy(self.actor)
        self.critic_target = target_copy(self.critic)
        self.actor_optimizer = flat_adam(self.actor, config.actor_learning_rate)
        self.critic_optimizer = flat_adam(self.critic, config.critic_learning_rate, config.critic_weight_decay)
        self.rng = np.random.default_rng(seed + 1)
        self.updates = 0
        self.last_actor_loss = 0.0
        self.begin_epoch(0)

    def begin_epoch(self, epoch: int) -> None:
        c = self.config
        self.epoch = epoch
        self.noise_scale = scheduled_noise_scale(epoch, c)
        schedule_learning_rates(epoch, c, self.actor_optimizer, self.critic_optimizer)

    @torch.inference_mode()
    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        state = torch.as_tensor(obs, dtype=torch.float32, device=self.device)
        action = self.actor(state.unsqueeze(0))[0].cpu().numpy()
        if explore and self.noise_scale > 0:  # sigma relative to the action range, as DDPG's
            noise = self.noise_scale * 2.0 * self.config.sigma * self.rng.standard_normal(self.act_dim)
            action = np.clip(action + noise, -1.0, 1.0).astype(np.float32)
        return action

    def reset_noise(self) -> None:
        pass  # Gaussian exploration has no state

    def td_target(self, rewards: torch.Tensor, next_obs: torch.Tensor, terminated: torch.Tensor) -> torch.Tensor:
        c = self.config
        with torch.no_grad():
            next_action = self.actor_target(next_obs)
            smoothing = (torch.randn_like(next_action) * c.target_noise).clamp(-c.target_noise_clip,
                                                                               c.target_noise_clip)
            next_action = (next_action + smoothing).clamp(-1.0, 1.0)
            next_q = torch.minimum(*self.critic_target(next_obs, next_action))
            return rewards + c.gamma * (1.0 - terminated) * next_q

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
        self.updates += 1
        if self.updates % self.config.policy_delay == 0:
            with no_weight_grads(self.critic):  # eq. 4: for the actor's weights only
                actor_loss = -self.critic.q1(obs, self.actor(obs)).mean()
                self.actor_optimizer.step(actor_loss)
            self.last_actor_loss = actor_loss.item()
            polyak_update(self.critic, self.critic_target, self.config.tau)
            polyak_update(self.actor, self.actor_target, self.config.tau)
        critic_value, q_mean = torch.stack([critic_loss.detach(), q1.detach().mean()]).tolist()
        return {"critic_loss": critic_value, "actor_loss": self.last_actor_loss, "q_mean": q_mean}

    def state_dict(self) -> dict[str, Any]:
        return {**state_dicts(self, PARTS), "rng": self.rng.bit_generator.state, "epoch": self.epoch,
                "updates": self.updates, "last_actor_loss": self.last_actor_loss}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        load_state_dicts(self, state, PARTS)
        self.rng.bit_generator.state = state["rng"]
        self.updates, self.last_actor_loss = state["updates"], state["last_actor_loss"]
        self.begin_epoch(state["epoch"])
