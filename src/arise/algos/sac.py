"""Soft Actor-Critic with automatic entropy tuning (Haarnoja et al. 2018, "SAC: algorithms and
applications", Algorithm 1), with the paper's defaults.

Per update, with a batch (s, a, r, s', terminated) and alpha = exp(log_alpha):
    a' ~ pi(.|s'),  y = r + gamma * (1 - terminated) * (min(Q1', Q2')(s', a') - alpha * log pi(a'|s'))   eq. 3
    L_Q  = mean (y - Q1(s, a))^2 + mean (y - Q2(s, a))^2                                                  eq. 5
    a~ ~ pi(.|s) (reparameterised),  L_pi = mean (alpha * log pi(a~|s) - min(Q1, Q2)(s, a~))             eq. 7
    L_alpha = -mean log_alpha * (log pi(a~|s) + target_entropy)                                           eq. 18
    theta' <- tau * theta + (1 - tau) * theta'                                                            critics only
(eq. 5 without its 1/2, as CleanRL; eq. 18 on log alpha, as the authors' code and Stable-Baselines3: the same
fixed point). With prioritised replay each squared error is scaled by its importance weight; with n-step
returns r is the discounted sum of n rewards and gamma becomes gamma^n per transition (replay.py).
Exploration is the policy's own sampling; act(explore=False) returns tanh(mean).

With symmetry_loss w (Yu, Turk & Liu 2018, on a body with a left-right mirror M of states and actions, mirror.py),
L_pi gains
    w * mean_i |mu(s_i) - M mu(M s_i)|^2        (mu: the pre-tanh mean; tanh commutes with M)
so that the policy's deterministic walk steps with its left leg as it does with its right.

reference_steps below is the reference, in plain autograd. By default the same steps run by hand
(fast/sac_update.py: both critics in one fused pass, bfloat16 hidden layers with `precision: bf16`);
tests/test_manual.py and tests/test_symmetry_loss.py check that they agree.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from arise.algos.base import OffPolicyBase
from arise.algos.losses import bootstrapped_target, twin_critic_loss
from arise.algos.nets import SquashedGaussianActor, TwinQCritic, load_state_dicts, no_weight_grads, state_dicts
from arise.algos.noise import schedule_learning_rates, schedule_metrics
from arise.config import RunConfig
from arise.envs.mirror import mirror_for
from arise.envs.registry import resolve
from arise.fast.flat import FlatAdam, flat_adam, polyak_update, target_copy
from arise.fast.sac_update import SACByHand
from arise.replay import Batch, as_tensors

Mirror = tuple[Callable[[torch.Tensor], torch.Tensor], Callable[[torch.Tensor], torch.Tensor]]  # (states, actions)

# networks and optimisers saved by name
PARTS = ("actor", "critic", "critic_target", "actor_optimizer", "critic_optimizer", "alpha_optimizer")

if TYPE_CHECKING:
    from arise.fast.env_process import EnvProcess


def actor_loss(log_prob: torch.Tensor, q_policy: torch.Tensor, alpha: torch.Tensor) -> torch.Tensor:
    """L_pi = mean (alpha * log pi(a~|s) - min(Q1, Q2)(s, a~)) (eq. 7), q_policy both critics' [2, B]."""
    return (alpha * log_prob - q_policy.amin(0)).mean()


def alpha_loss(log_alpha: torch.Tensor, log_prob: torch.Tensor, target_entropy: float) -> torch.Tensor:
    """L_alpha = -mean log_alpha * (log pi(a~|s) + target_entropy) (eq. 18): alpha falls while the
    policy's entropy -log pi is above the target, and rises while it is below."""
    return -(log_alpha * (log_prob.detach() + target_entropy)).mean()


def asymmetry(actor: SquashedGaussianActor, obs: torch.Tensor, mirror: Mirror) -> torch.Tensor:
    """mean_i |mu(s_i) - M mu(M s_i)|^2, mu the pre-tanh mean (Yu, Turk & Liu 2018)."""
    mirror_obs, mirror_actions = mirror
    return (actor(obs)[0] - mirror_actions(actor(mirror_obs(obs))[0])).square().sum(1).mean()


class EntropyRegularised(OffPolicyBase):
    """What SAC, TQC and CrossQ share around their updates: acting by their squashed Gaussian policy (a sample
    exploring, tanh of its mean otherwise), no noise process, no observation statistics of their own, no work for
    the env's child process, and the temperature alpha = exp(log_alpha)."""

    actor: SquashedGaussianActor
    actor_optimizer: FlatAdam
    critic_optimizer: FlatAdam
    log_alpha: torch.Tensor

    def init_temperature(self, config: RunConfig, act_dim: int, betas: tuple[float, float] = (0.9, 0.999)) -> None:
        """log_alpha from initial_alpha, its own Adam, and the target entropy (-dim(A) unless the config gives one)."""
        self.log_alpha = torch.tensor([math.log(config.initial_alpha)], device=self.device, requires_grad=True)
        self.alpha_optimizer = FlatAdam([self.log_alpha], self.log_alpha, lr=config.alpha_learning_rate, betas=betas)
        self.target_entropy = -float(act_dim) if config.target_entropy is None else config.target_entropy

    @torch.inference_mode()
    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        state = torch.as_tensor(obs, dtype=torch.float32, device=self.device).unsqueeze(0)
        action = self.actor.sample(state)[0] if explore else self.actor.deterministic(state)
        return action[0].cpu().numpy()

    def reset_noise(self) -> None:
        pass  # exploration is the policy's own sampling

    def observe(self, obs: np.ndarray) -> None:
        pass  # no observation statistics (obs_normalization wraps the agent in NormalizedObservations)

    def schedule(self) -> dict[str, float]:
        return schedule_metrics(float("nan"), self.actor_optimizer, self.critic_optimizer)  # no noise process

    def offload(self, worker: EnvProcess) -> None:
        pass  # the targets sample the policy being updated, from this process's generator

    def prefetch(self, batch: Batch) -> None:
        pass

    @property
    def alpha(self) -> torch.Tensor:
        return self.log_alpha.detach().exp()


class SAC(EntropyRegularised):
    def __init__(self, config: RunConfig, obs_dim: int, act_dim: int, seed: int) -> None:
        super().__init__(config, obs_dim, act_dim)
        init = torch.Generator().manual_seed(seed)
        self.actor = SquashedGaussianActor(obs_dim, act_dim, config.actor_layers, init).to(self.device)
        self.critic = TwinQCritic(obs_dim, act_dim, config.critic_layers, init).to(self.device)
        self.critic_target = target_copy(self.critic)
        self.actor_optimizer = flat_adam(self.actor, config.actor_learning_rate)
        self.critic_optimizer = flat_adam(self.critic, config.critic_learning_rate, config.critic_weight_decay)
        self.init_temperature(config, act_dim)
        mirror = mirror_for(resolve(config.env), "symmetry_loss 0") if config.symmetry_loss > 0 else None
        self.mirror = None if mirror is None else (mirror.obs.on(self.device), mirror.actions.on(self.device))
        # The update by hand (None: the reference runs, as tests/test_manual.py has it).
        self.fast: SACByHand | None = SACByHand(self.actor, self.critic, self.critic_target, self.actor_optimizer,
                                                 self.critic_optimizer, self.alpha_optimizer, config.low_precision)
        self.begin_epoch(0)

    def begin_epoch(self, epoch: int) -> None:
        c = self.config
        self.epoch = epoch
        schedule_learning_rates(epoch, c, self.actor_optimizer, self.critic_optimizer)

    @torch.no_grad()
    def td_target(self, rewards: torch.Tensor, next_obs: torch.Tensor, terminated: torch.Tensor,
                  discounts: torch.Tensor | None = None) -> torch.Tensor:
        """y = r + gamma * (1 - terminated) * (min(Q1', Q2')(s', a') - alpha * log pi(a'|s')), a' ~ pi(.|s')
        (eq. 3); `discounts` replaces gamma per transition for n-step returns."""
        if self.fast is not None:
            next_action, next_log_prob = self.fast.sample(next_obs)
            next_q = self.fast.target_q(next_obs, next_action)
        else:
            next_action, next_log_prob = self.actor.sample(next_obs)
            next_q = torch.stack(self.critic_target(next_obs, next_action))
        soft_value = next_q.amin(0) - self.alpha * next_log_prob
        return bootstrapped_target(rewards, self.config.gamma if discounts is None else discounts, terminated,
                                   soft_value)

    def update(self, batch: Batch) -> dict[str, float]:
        """One step of each loss above, then the critics' soft update."""
        obs, actions, rewards, next_obs, terminated, weights, discounts = as_tensors(batch, self.device)
        alpha = self.alpha
        target = self.td_target(rewards, next_obs, terminated, discounts)
        if self.fast is not None:
            q, q_policy, log_prob, symmetry_error = self.fast.steps(
                obs, actions, target, weights, alpha, self.target_entropy, self.mirror, self.config.symmetry_loss)
        else:
            q, q_policy, log_prob, symmetry_error = self.reference_steps(obs, actions, target, weights, alpha)
        self.td_errors = (q[0] - target).abs().numpy(force=True)  # for prioritised replay

        polyak_update(self.critic, self.critic_target, self.config.tau)
        stats = {"critic_loss": twin_critic_loss(q, target, weights),
                 "actor_loss": actor_loss(log_prob, q_policy, alpha),  # without the symmetry loss
                 "q_mean": q[0].mean(), "alpha": self.alpha[0], "entropy": -log_prob.mean()}
        if symmetry_error is not None:
            stats["symmetry_error"] = symmetry_error
        return dict(zip(stats, torch.stack(list(stats.values())).tolist(), strict=True))

    def reference_steps(self, obs: torch.Tensor, actions: torch.Tensor, target: torch.Tensor,
                        weights: torch.Tensor | None, alpha: torch.Tensor
                        ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """One Adam step on L_Q, then on L_pi (+ the symmetry loss) with the critics fixed, then on
        L_alpha, by autograd; returns (Q [2, B], Q(s, a~) [2, B], log pi(a~|s), the asymmetry or None)."""
        action, log_prob = self.actor.sample(obs)  # eq. 7's a~, drawn before the critics move, as the fast path
        q = torch.stack(self.critic(obs, actions))
        self.critic_optimizer.step(twin_critic_loss(q, target, weights))  # eq. 5

        with no_weight_grads(self.critic):
            q_policy = torch.stack(self.critic(obs, action))
            loss, symmetry_error = actor_loss(log_prob, q_policy, alpha), None  # eq. 7
            if self.mirror is not None:
                symmetry_error = asymmetry(self.actor, obs, self.mirror)
                loss = loss + self.config.symmetry_loss * symmetry_error
            self.actor_optimizer.step(loss)
        self.alpha_optimizer.step(alpha_loss(self.log_alpha, log_prob, self.target_entropy))  # eq. 18
        return (q.detach(), q_policy.detach(), log_prob.detach(),
                None if symmetry_error is None else symmetry_error.detach())

    def state_dict(self) -> dict[str, Any]:
        return {**state_dicts(self, PARTS), "log_alpha": self.log_alpha.detach().clone(), "epoch": self.epoch}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        load_state_dicts(self, state, PARTS)
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        self.begin_epoch(state["epoch"])
