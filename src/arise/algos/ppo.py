"""Proximal Policy Optimization with the clipped surrogate (Schulman et al. 2017), Algorithm 1: after each rollout
of N envs x T steps, n_epochs passes over it in shuffled minibatches of batch_size, each one Adam step on

    r(theta)  = pi_theta(a|s) / pi_old(a|s)                                           eq. 6
    L_CLIP    = mean min(r * A, clip(r, 1 - eps, 1 + eps) * A)                         eq. 7
    L_VF      = mean (V(s) - R)^2,   R = A + V_old(s) (GAE's TD(lambda) returns)
    S         = the policy's entropy
    loss      = -L_CLIP + vf_coef * L_VF - ent_coef * S                                 eq. 9, minimised

with A the GAE advantages normalised over the minibatch, and the gradient rescaled to at most max_grad_norm.
As Stable-Baselines3 (whose tuned values RL Zoo gives), and not in the paper: the value loss is the mean squared
error without a 1/2, the values unclipped (SB3's default); policy and value are separate networks, each with
Adam (actor_learning_rate, critic_learning_rate: RL Zoo's one learning_rate is both, and two Adams of one step size
are one Adam over both).

reference_step below is the reference, in plain autograd; by default the same step runs by hand
(fast/onpolicy_update.py), which tests/test_onpolicy.py checks against it.
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F

from arise.algos.onpolicy import (
    ActorCritic,
    ActsByNets,
    Rollout,
    adam,
    explained_variance,
    flat_grads,
    gaussian_entropy,
    gaussian_log_prob,
)
from arise.config import RunConfig
from arise.fast.onpolicy_update import PPOByHand

STATS = ("policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction")


def clipped_surrogate_loss(ratio: torch.Tensor, advantages: torch.Tensor, clip_range: float) -> torch.Tensor:
    """-L_CLIP (eq. 7): the pessimistic bound of the surrogate, minimised."""
    return -torch.min(ratio * advantages, ratio.clamp(1 - clip_range, 1 + clip_range) * advantages).mean()


def normalized(advantages: torch.Tensor) -> torch.Tensor:
    """Zero mean, unit std over the minibatch (one advantage stays as it is: it has no std)."""
    return (advantages - advantages.mean()) / (advantages.std() + 1e-8) if len(advantages) > 1 else advantages


class PPO(ActsByNets):
    def __init__(self, config: RunConfig, obs_dim: int, act_dim: int, seed: int) -> None:
        self.config = config
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.nets = ActorCritic(config, obs_dim, act_dim, seed)
        self.actor_optimizer = adam(self.nets.policy, config.actor_learning_rate)
        self.critic_optimizer = adam(self.nets.value, config.critic_learning_rate)
        # The step by hand (None: the reference runs, as tests/test_onpolicy.py has it)
        self.fast: PPOByHand | None = PPOByHand(self.nets.policy, self.nets.value, self.actor_optimizer,
                                                 self.critic_optimizer)

    def update(self, rollout: Rollout) -> dict[str, float]:
        """n_epochs passes over the rollout in shuffled minibatches (the last of a pass may be smaller)."""
        size = len(rollout.obs)
        minibatch = min(self.config.batch_size, size)
        # the rollout side by side in one tensor: a minibatch is one gather, not six
        columns = torch.cat([part.reshape(size, -1) for part in rollout], 1)
        widths = [part[0].numel() for part in rollout]
        sums, steps = torch.zeros(len(STATS)), 0
        for _ in range(self.config.n_epochs):
            order = torch.randperm(size, generator=self.nets.generator, device=self.nets.device)
            for start in range(0, size, minibatch):
                block = columns[order[start:start + minibatch]]
                parts = block.split(widths, dim=1)
                batch = Rollout(*(piece.reshape(len(block), *part.shape[1:]) for piece, part in
                                  zip(parts, rollout, strict=True)))
                sums += self.step(batch)
                steps += 1
        stats = dict(zip(STATS, (sums / steps).tolist(), strict=True))
        with torch.no_grad():
            return {**stats, "explained_variance": explained_variance(self.nets.value(rollout.obs), rollout.returns),
                    "std": float(self.nets.policy.log_std.exp().mean())}

    def step(self, batch: Rollout) -> torch.Tensor:
        """One Adam step on one minibatch (eq. 9), by hand unless fast is None; its statistics in STATS' order."""
        if self.fast is None:
            return self.reference_step(batch)
        c = self.config
        return self.fast.step(batch.obs, batch.actions, batch.log_probs, normalized(batch.advantages), batch.returns,
                              c.clip_range, c.ent_coef, c.vf_coef, c.max_grad_norm).cpu()

    def reference_step(self, batch: Rollout) -> torch.Tensor:
        """One Adam step on one minibatch (eq. 9) by autograd; returns its statistics in the order of STATS."""
        c = self.config
        mean, log_std = self.nets.policy(batch.obs)
        log_ratio = gaussian_log_prob(mean, log_std, batch.actions) - batch.log_probs
        ratio = log_ratio.exp()
        policy_loss = clipped_surrogate_loss(ratio, normalized(batch.advantages), c.clip_range)
        value_loss = F.mse_loss(self.nets.value(batch.obs), batch.returns)
        entropy = gaussian_entropy(log_std)
        loss = policy_loss + c.vf_coef * value_loss - c.ent_coef * entropy
        policy_grad, value_grad = flat_grads(loss, self.nets.policy, self.nets.value)
        with torch.no_grad():  # rescaled together to a global norm of at most max_grad_norm (torch's clip_grad_norm_)
            norm = torch.cat([policy_grad, value_grad]).norm()
            scale = (c.max_grad_norm / (norm + 1e-6)).clamp(max=1.0)
        self.actor_optimizer.apply_flat(policy_grad.mul_(scale))
        self.critic_optimizer.apply_flat(value_grad.mul_(scale))
        with torch.no_grad():  # the KL estimate (r - 1) - log r, and how often the clip held (logged, not used)
            approx_kl = ((ratio - 1) - log_ratio).mean()
            clip_fraction = ((ratio - 1).abs() > c.clip_range).float().mean()
            return torch.stack([policy_loss, value_loss, entropy, approx_kl, clip_fraction]).detach().cpu()

    def schedule(self) -> dict[str, float]:
        return {"train/actor_lr": self.config.actor_learning_rate, "train/critic_lr": self.config.critic_learning_rate}

    def state_dict(self) -> dict[str, Any]:
        return {**self.nets.state_dict(), "actor_optimizer": self.actor_optimizer.state_dict(),
                "critic_optimizer": self.critic_optimizer.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.nets.load_state_dict(state)
        self.actor_optimizer.load_state_dict(state["actor_optimizer"])
        self.critic_optimizer.load_state_dict(state["critic_optimizer"])
        self.actor_optimizer.lr = self.config.actor_learning_rate  # a resume may change them
        self.critic_optimizer.lr = self.config.critic_learning_rate
