"""CrossQ (Bhatt, Palenicek et al. 2024, "CrossQ: Batch Normalization in Deep Reinforcement Learning for Greater
Sample Efficiency and Simplicity"): SAC without target networks, with batch renormalisation in both nets.

Per update, with a batch (s, a, r, s', terminated), alpha = exp(log_alpha) and a' ~ pi(.|s') (the actor's
normalisers on their running statistics):
    [Q(s, a); Q(s', a')] = Q([s; s'], [a; a'])          one pass over the joined batch, normalisers in training mode,
                                                       so that their batch statistics are those of both halves
    y   = r + gamma * (1 - terminated) * (min(Q1, Q2)(s', a') - alpha * log pi(a'|s'))    held constant
    L_Q = mean (y - Q1(s, a))^2 + mean (y - Q2(s, a))^2                                  SAC's eq. 5
and every policy_delay-th update (the paper's 3), with the critics' normalisers on their running statistics,
    a~ ~ pi(.|s),  L_pi = mean (alpha * log pi(a~|s) - min(Q1, Q2)(s, a~)),  L_alpha as SAC's eq. 18.
The joined pass is the point: without target networks, s' and a' reach the critics' normalisers as often as s and
a, so neither half is out of their distribution (the paper's section 4). Adam runs with beta1 0.5 as the paper's
(Table 4); its learning rates, widths and policy_delay come from the config (presets: crossq/<body>).
Acting runs the actor with its normalisers on their running statistics, in float32. The updates run in plain
autograd; with `precision: bf16` their hidden layers multiply in bfloat16 (nets.Bf16Linear), the normalisers, output
layers, losses and weights staying float32.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

import torch
from torch import nn

from arise.algos.losses import bootstrapped_target, twin_critic_loss
from arise.algos.nets import (
    Bf16Linear,
    SquashedGaussianActor,
    TwinQCritic,
    bf16_products,
    load_state_dicts,
    no_weight_grads,
    state_dicts,
)
from arise.algos.noise import schedule_learning_rates
from arise.algos.sac import EntropyRegularised, actor_loss, alpha_loss
from arise.config import RunConfig
from arise.fast.flat import flat_adam
from arise.replay import Batch, as_tensors

ADAM_BETAS = (0.5, 0.999)  # the paper's Table 4, for every network and alpha
PARTS = ("actor", "critic", "actor_optimizer", "critic_optimizer", "alpha_optimizer")


@contextlib.contextmanager
def batch_statistics(net: nn.Module) -> Iterator[None]:
    """The net's normalisers on (and learning) their batch's statistics meanwhile (training mode); outside such a
    pass the nets stay in eval mode, their normalisers on the running statistics."""
    net.train()
    try:
        yield
    finally:
        net.eval()


class CrossQ(EntropyRegularised):
    def __init__(self, config: RunConfig, obs_dim: int, act_dim: int, seed: int) -> None:
        super().__init__(config, obs_dim, act_dim)
        init = torch.Generator().manual_seed(seed)
        self.actor = SquashedGaussianActor(obs_dim, act_dim, config.actor_layers, init, renorm=True).to(self.device)
        self.critic = TwinQCritic(obs_dim, act_dim, config.critic_layers, init, renorm=True).to(self.device)
        self.actor.eval()  # but in the passes that learn statistics (batch_statistics)
        self.critic.eval()
        self.bf16_layers = [layer for net in (self.actor, self.critic) for layer in net.modules()
                            if isinstance(layer, Bf16Linear)] if config.low_precision else []
        self.actor_optimizer = flat_adam(self.actor, config.actor_learning_rate, betas=ADAM_BETAS)
        self.critic_optimizer = flat_adam(self.critic, config.critic_learning_rate, config.critic_weight_decay,
                                          betas=ADAM_BETAS)
        self.init_temperature(config, act_dim, ADAM_BETAS)
        self.updates = 0
        self.last_actor_stats: dict[str, float] = {}  # of the last actor step (none before the first)
        self.begin_epoch(0)

    def begin_epoch(self, epoch: int) -> None:
        self.epoch = epoch
        schedule_learning_rates(epoch, self.config, self.actor_optimizer, self.critic_optimizer)

    def update(self, batch: Batch) -> dict[str, float]:
        """One step of L_Q on the joined pass; every policy_delay-th update, one of L_pi and L_alpha."""
        with bf16_products(self.bf16_layers):
            return self._update(batch)

    def _update(self, batch: Batch) -> dict[str, float]:
        obs, actions, rewards, next_obs, terminated, weights, discounts = as_tensors(batch, self.device)
        alpha, size = self.alpha, len(obs)
        with torch.no_grad():
            next_action, next_log_prob = self.actor.sample(next_obs)
        with batch_statistics(self.critic):
            q_both = torch.stack(self.critic(torch.cat([obs, next_obs]), torch.cat([actions, next_action])))
        q, next_q = q_both[:, :size], q_both[:, size:].detach()
        target = bootstrapped_target(rewards, self.config.gamma if discounts is None else discounts, terminated,
                                     next_q.amin(0) - alpha * next_log_prob)
        critic_loss = twin_critic_loss(q, target, weights)
        self.critic_optimizer.step(critic_loss)
        self.td_errors = (q[0] - target).abs().detach().numpy(force=True)

        self.updates += 1
        if self.updates % self.config.policy_delay == 0:
            self.last_actor_stats = self._actor_step(obs, alpha)
        stats = {"critic_loss": critic_loss.detach(), "q_mean": q[0].detach().mean(), "alpha": self.alpha[0]}
        return {**dict(zip(stats, torch.stack(list(stats.values())).tolist(), strict=True)), **self.last_actor_stats}

    def _actor_step(self, obs: torch.Tensor, alpha: torch.Tensor) -> dict[str, float]:
        """One Adam step on L_pi with the critics fixed (their normalisers on running statistics), then on L_alpha."""
        with batch_statistics(self.actor):
            action, log_prob = self.actor.sample(obs)
        with no_weight_grads(self.critic):
            loss = actor_loss(log_prob, torch.stack(self.critic(obs, action)), alpha)
            self.actor_optimizer.step(loss)
        self.alpha_optimizer.step(alpha_loss(self.log_alpha, log_prob, self.target_entropy))
        return {"actor_loss": float(loss.detach()), "entropy": float(-log_prob.detach().mean())}

    def state_dict(self) -> dict[str, Any]:
        return {**state_dicts(self, PARTS), "log_alpha": self.log_alpha.detach().clone(), "epoch": self.epoch,
                "updates": self.updates, "last_actor_stats": dict(self.last_actor_stats)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        load_state_dicts(self, state, PARTS)
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        self.updates, self.last_actor_stats = int(state["updates"]), dict(state["last_actor_stats"])
        self.begin_epoch(state["epoch"])
