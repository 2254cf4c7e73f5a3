"""Truncated Quantile Critics (Kuznetsov, Shvechikov, Grishin & Vetrov 2020, "Controlling Overestimation Bias with
Truncated Mixture of Continuous Distributional Quantile Critics"): SAC whose critics each learn M quantiles of the
return's distribution, their targets pooled and the highest dropped.

Per update, with a batch (s, a, r, s', terminated), alpha = exp(log_alpha), N critics Z_n of M quantiles each at
the fractions q_m = (m + 1/2) / M, and a' ~ pi(.|s'):
    atoms   = sort of all N * M target quantiles Z'_n(s', a')_m, the N * d highest dropped (d a critic)
    y_j     = r + gamma * (1 - terminated) * (atom_j - alpha * log pi(a'|s'))                   held constant
    L_Z     = mean over the batch, n, m and j of  |q_m - 1{y_j < Z_n(s, a)_m}| * huber(y_j - Z_n(s, a)_m)
    a~ ~ pi(.|s),  L_pi = mean (alpha * log pi(a~|s) - mean over n and m of Z_n(s, a~)_m)
    L_alpha as SAC's eq. 18, and the critics' soft update theta' <- tau * theta + (1 - tau) * theta'.
huber(u) = u^2 / 2 for |u| <= 1, |u| - 1/2 beyond (kappa 1): the mean over m, as the authors' code and
sb3-contrib's (a sum would be a constant scale, which Adam ignores). With prioritised replay
each sample's loss is scaled by its importance weight, and its |TD error| is |mean y - mean Z_1(s, a)|.
The updates run in plain autograd; with `precision: bf16` the hidden layers of every net multiply in bfloat16
(nets.Bf16Linear), output layers, losses and weights staying float32. Acting is SAC's, in float32.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from arise.algos.losses import bootstrapped_target
from arise.algos.nets import (
    Bf16Linear,
    SquashedGaussianActor,
    bf16_products,
    fan_in_init,
    load_state_dicts,
    mlp,
    no_weight_grads,
    state_dicts,
)
from arise.algos.noise import schedule_learning_rates
from arise.algos.sac import EntropyRegularised, alpha_loss
from arise.config import RunConfig
from arise.fast.flat import flat_adam, polyak_update, target_copy
from arise.replay import Batch, as_tensors

PARTS = ("actor", "critic", "critic_target", "actor_optimizer", "critic_optimizer", "alpha_optimizer")


class QuantileCritics(nn.Module):
    """N critics, each [s, a] -> M quantiles of the return; forward gives them as one [N, B, M] tensor."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: list[int], critics: int, quantiles: int,
                 generator: torch.Generator | None = None) -> None:
        super().__init__()

        def critic() -> nn.Sequential:
            return nn.Sequential(*mlp(obs_dim + act_dim, hidden), nn.Linear(hidden[-1], quantiles))

        self.critics = nn.ModuleList(critic() for _ in range(critics))
        fan_in_init(self, generator)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        joined = torch.cat([obs, action], dim=-1)
        return torch.stack([critic(joined) for critic in self.critics])


def truncated_atoms(next_quantiles: torch.Tensor, drop_per_critic: int) -> torch.Tensor:
    """All critics' target quantiles [N, B, M] pooled and sorted per sample, the N * d highest dropped: [B, K]."""
    critics, batch, quantiles = next_quantiles.shape
    pooled = next_quantiles.permute(1, 0, 2).reshape(batch, critics * quantiles)
    return pooled.sort(dim=1).values[:, :critics * (quantiles - drop_per_critic)]


class QuantileHuber(torch.autograd.Function):
    """Per critic, sample and quantile, the mean over the target atoms j of |q_m - 1{delta < 0}| huber(delta),
    delta = y_j - z_m: [N, B, M] from quantiles z [N, B, M], atoms y [B, K] (no gradient) and fractions q [M].
    Its gradient, -mean_j |q_m - 1{delta < 0}| clip(delta, -1, 1), is summed over the K atoms in the forward
    pass: autograd would keep and walk back through several [N, B, M, K] tensors instead."""

    @staticmethod
    def forward(ctx: Any, quantiles: torch.Tensor, targets: torch.Tensor, fractions: torch.Tensor) -> torch.Tensor:
        delta = targets[None, :, None, :] - quantiles[..., None]  # [N, B, M, K]
        weight = (fractions[:, None] - (delta < 0).to(delta.dtype)).abs()
        size = delta.abs()
        clipped = size.clamp(max=1.0)
        ctx.save_for_backward(-(weight * delta.clamp(-1.0, 1.0)).mean(3))
        return (weight * clipped * (size - 0.5 * clipped)).mean(3)  # huber: u^2 / 2 to |u| = 1, |u| - 1/2 beyond

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor, None, None]:
        (local,) = ctx.saved_tensors
        return grad * local, None, None


def quantile_huber_loss(quantiles: torch.Tensor, targets: torch.Tensor, weights: torch.Tensor | None) -> torch.Tensor:
    """L_Z above for predicted quantiles [N, B, M] and target atoms [B, K]: the mean over n, m and j of each
    sample's terms, averaged over the batch (weighted by importance where given)."""
    fractions = (torch.arange(quantiles.shape[-1], device=quantiles.device) + 0.5) / quantiles.shape[-1]
    per_sample = QuantileHuber.apply(quantiles, targets.detach(), fractions).mean(2).mean(0)
    return per_sample.mean() if weights is None else (weights * per_sample).mean()


class TQC(EntropyRegularised):
    def __init__(self, config: RunConfig, obs_dim: int, act_dim: int, seed: int) -> None:
        super().__init__(config, obs_dim, act_dim)
        init = torch.Generator().manual_seed(seed)
        self.actor = SquashedGaussianActor(obs_dim, act_dim, config.actor_layers, init).to(self.device)
        self.critic = QuantileCritics(obs_dim, act_dim, config.critic_layers, config.n_critics, config.n_quantiles,
                                      init).to(self.device)
        self.critic_target = target_copy(self.critic)
        self.actor_optimizer = flat_adam(self.actor, config.actor_learning_rate)
        self.critic_optimizer = flat_adam(self.critic, config.critic_learning_rate, config.critic_weight_decay)
        self.init_temperature(config, act_dim)
        self.bf16_layers = [layer for net in (self.actor, self.critic, self.critic_target) for layer in net.modules()
                            if isinstance(layer, Bf16Linear)] if config.low_precision else []
        self.begin_epoch(0)

    def begin_epoch(self, epoch: int) -> None:
        self.epoch = epoch
        schedule_learning_rates(epoch, self.config, self.actor_optimizer, self.critic_optimizer)

    @torch.no_grad()
    def td_target(self, rewards: torch.Tensor, next_obs: torch.Tensor, terminated: torch.Tensor,
                  discounts: torch.Tensor | None = None) -> torch.Tensor:
        """The target atoms y [B, K] above."""
        next_action, next_log_prob = self.actor.sample(next_obs)
        atoms = truncated_atoms(self.critic_target(next_obs, next_action), self.config.top_quantiles_to_drop)
        discount = self.config.gamma if discounts is None else discounts[:, None]
        return bootstrapped_target(rewards[:, None].expand_as(atoms), discount, terminated[:, None].expand_as(atoms),
                                   atoms - self.alpha * next_log_prob[:, None])

    def update(self, batch: Batch) -> dict[str, float]:
        """One step of each loss above, then the critics' soft update."""
        with bf16_products(self.bf16_layers):
            return self._update(batch)

    def _update(self, batch: Batch) -> dict[str, float]:
        obs, actions, rewards, next_obs, terminated, weights, discounts = as_tensors(batch, self.device)
        alpha = self.alpha
        targets = self.td_target(rewards, next_obs, terminated, discounts)
        action, log_prob = self.actor.sample(obs)  # L_pi's a~, drawn before the critics move, as SAC's
        quantiles = self.critic(obs, actions)
        critic_loss = quantile_huber_loss(quantiles, targets, weights)
        self.critic_optimizer.step(critic_loss)
        self.td_errors = (targets.mean(1) - quantiles[0].detach().mean(1)).abs().numpy(force=True)

        with no_weight_grads(self.critic):
            q_policy = self.critic(obs, action).mean(dim=(0, 2))
            loss = (alpha * log_prob - q_policy).mean()
            self.actor_optimizer.step(loss)
        self.alpha_optimizer.step(alpha_loss(self.log_alpha, log_prob, self.target_entropy))
        polyak_update(self.critic, self.critic_target, self.config.tau)
        stats = {"critic_loss": critic_loss.detach(), "actor_loss": loss.detach(),
                 "q_mean": quantiles[0].detach().mean(), "alpha": self.alpha[0], "entropy": -log_prob.detach().mean()}
        return dict(zip(stats, torch.stack(list(stats.values())).tolist(), strict=True))

    def state_dict(self) -> dict[str, Any]:
        return {**state_dicts(self, PARTS), "log_alpha": self.log_alpha.detach().clone(), "epoch": self.epoch}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        load_state_dicts(self, state, PARTS)
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        self.begin_epoch(state["epoch"])
