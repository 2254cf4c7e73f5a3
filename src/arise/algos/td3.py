"""Twin Delayed DDPG (Fujimoto et al. 2018, Algorithm 1), with the paper's defaults.

Per update, with a batch (s, a, r, s', terminated):
    a~  = clip(mu'(s') + clip(N(0, target_noise), -c, c), -1, 1)      target policy smoothing (eq. 15)
    y   = r + gamma * (1 - terminated) * min(Q1'(s', a~), Q2'(s', a~)) clipped double Q (eq. 10)
    L_Q = mean (y - Q1(s, a))^2 + mean (y - Q2(s, a))^2                 each critic regressed on y
every `policy_delay` updates (delayed policy updates, section 5.2):
    L_mu = -mean Q1(s, mu(s))                                          deterministic policy gradient
    theta' <- tau * theta + (1 - tau) * theta'                         actor and both critics
With prioritised replay each squared error is scaled by its importance weight; with n-step returns r is
the discounted sum of n rewards and gamma becomes gamma^n per transition (replay.py).
Exploration: mu(s) + N(0, sigma) in the [-1, 1] action space, clipped.

The update below (with reference_critics_step and reference_actor_step) is the reference, in plain
autograd. By default the same update runs by hand (fast/td3_update.py: both critics in one fused pass,
bfloat16 hidden layers with `precision: bf16`); tests/test_manual.py checks that they agree.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from arise.algos.base import OffPolicyBase
from arise.algos.losses import bootstrapped_target, twin_critic_loss
from arise.algos.nets import DeterministicActor, TwinQCritic, load_state_dicts, no_weight_grads, state_dicts
from arise.algos.noise import schedule_learning_rates, schedule_metrics, scheduled_noise_scale
from arise.config import RunConfig
from arise.fast.flat import flat_adam, polyak_update, target_copy
from arise.fast.td3_update import TD3ByHand
from arise.replay import Batch, as_tensors

# networks and optimisers saved by name
PARTS = ("actor", "critic", "actor_target", "critic_target", "actor_optimizer", "critic_optimizer")

if TYPE_CHECKING:
    from arise.fast.env_process import EnvProcess


def actor_loss(q1_policy: torch.Tensor) -> torch.Tensor:
    """-mean Q1(s, mu(s)): its gradient is the deterministic policy gradient through the first critic."""
    return -q1_policy.mean()


class TD3(OffPolicyBase):
    def __init__(self, config: RunConfig, obs_dim: int, act_dim: int, seed: int) -> None:
        super().__init__(config, obs_dim, act_dim)
        init = torch.Generator().manual_seed(seed)
        self.actor = DeterministicActor(obs_dim, act_dim, config.actor_layers, False, 0.0, init,
                                        config.final_layer_init).to(self.device)
        self.critic = TwinQCritic(obs_dim, act_dim, config.critic_layers, init).to(self.device)
        self.actor_target = target_copy(self.actor)
        self.critic_target = target_copy(self.critic)
        self.actor_optimizer = flat_adam(self.actor, config.actor_learning_rate)
        self.critic_optimizer = flat_adam(self.critic, config.critic_learning_rate, config.critic_weight_decay)
        # The update by hand (None: the reference runs, as tests/test_manual.py has it).
        self.fast: TD3ByHand | None = TD3ByHand(self.actor, self.critic, self.actor_target, self.critic_target,
                                                 self.actor_optimizer, self.critic_optimizer, config.low_precision)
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

    def observe(self, obs: np.ndarray) -> None:
        pass  # no observation statistics (obs_normalization wraps the agent in NormalizedObservations)

    def schedule(self) -> dict[str, float]:
        return schedule_metrics(self.noise_scale, self.actor_optimizer, self.critic_optimizer)

    def offload(self, worker: EnvProcess) -> None:
        pass  # its targets' smoothing noise draws from this process's generator: elsewhere, another run

    def prefetch(self, batch: Batch) -> None:
        pass

    @torch.no_grad()
    def td_target(self, rewards: torch.Tensor, next_obs: torch.Tensor, terminated: torch.Tensor,
                  discounts: torch.Tensor | None = None) -> torch.Tensor:
        """y = r + gamma * (1 - terminated) * min(Q1', Q2')(s', a~) with a~ the smoothed target action
        (eqs. 10, 15); `discounts` replaces gamma per transition for n-step returns."""
        c, fast = self.config, self.fast
        next_action = fast.target_action(next_obs) if fast is not None else self.actor_target(next_obs)
        smoothing = (torch.randn_like(next_action) * c.target_noise).clamp(-c.target_noise_clip, c.target_noise_clip)
        next_action = (next_action + smoothing).clamp(-1.0, 1.0)
        if fast is not None:
            next_q = fast.target_q(next_obs, next_action)
        else:
            next_q = torch.stack(self.critic_target(next_obs, next_action))
        return bootstrapped_target(rewards, c.gamma if discounts is None else discounts, terminated, next_q.amin(0))

    def update(self, batch: Batch) -> dict[str, float]:
        """One step of L_Q; every policy_delay-th update, one of L_mu and the soft update."""
        c, fast = self.config, self.fast
        obs, actions, rewards, next_obs, terminated, weights, discounts = as_tensors(batch, self.device)
        target = self.td_target(rewards, next_obs, terminated, discounts)
        critics_step = fast.critics_step if fast is not None else self.reference_critics_step
        q = critics_step(obs, actions, target, weights)
        self.td_errors = (q[0] - target).abs().numpy(force=True)  # for prioritised replay

        self.updates += 1
        if self.updates % c.policy_delay == 0:
            actor_step = fast.actor_step if fast is not None else self.reference_actor_step
            q1_policy = actor_step(obs)
            self.last_actor_loss = actor_loss(q1_policy).item()
            polyak_update(self.critic, self.critic_target, c.tau)
            polyak_update(self.actor, self.actor_target, c.tau)
        critic_value, q_mean = torch.stack([twin_critic_loss(q, target, weights), q[0].mean()]).tolist()
        return {"critic_loss": critic_value, "actor_loss": self.last_actor_loss, "q_mean": q_mean}

    def reference_critics_step(self, obs: torch.Tensor, actions: torch.Tensor, target: torch.Tensor,
                      weights: torch.Tensor | None) -> torch.Tensor:
        """One Adam step on L_Q by autograd; both critics' Q [2, B] before it."""
        q = torch.stack(self.critic(obs, actions))
        self.critic_optimizer.step(twin_critic_loss(q, target, weights))
        return q.detach()

    def reference_actor_step(self, obs: torch.Tensor) -> torch.Tensor:
        """One Adam step on L_mu by autograd, the critics fixed; Q1(s, mu(s))."""
        with no_weight_grads(self.critic):
            q1_policy = self.critic.q1(obs, self.actor(obs))
            self.actor_optimizer.step(actor_loss(q1_policy))
        return q1_policy.detach()

    def state_dict(self) -> dict[str, Any]:
        return {**state_dicts(self, PARTS), "rng": self.rng.bit_generator.state, "epoch": self.epoch,
                "updates": self.updates, "last_actor_loss": self.last_actor_loss}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        load_state_dicts(self, state, PARTS)
        self.rng.bit_generator.state = state["rng"]
        self.updates, self.last_actor_loss = state["updates"], state["last_actor_loss"]
        self.begin_epoch(state["epoch"])
