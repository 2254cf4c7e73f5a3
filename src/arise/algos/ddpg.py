"""Deep Deterministic Policy Gradient (Lillicrap et al. 2015, Algorithm 1), as the capstone report uses it.

Per update, with a minibatch of N transitions (s, a, r, s', terminated) (Algorithm 1, its inner loop):
    y_i  = r_i + gamma * (1 - terminated_i) * Q'(s'_i, mu'(s'_i))     target networks, eval mode (eq. 5)
    L    = 1/N sum_i (y_i - Q(s_i, a_i))^2                            the critic's loss (eq. 4): the MEAN
                                                                     (the report's bug was a sum)
    L_mu = -1/N sum_i Q(s_i, mu(s_i))                                 its gradient is the sampled policy
                                                                     gradient (eq. 6): dQ/da times dmu/dtheta
    theta' <- tau * theta + (1 - tau) * theta'                        the soft update, both networks
With prioritised replay each squared error is scaled by its importance weight; with n-step returns r is
the discounted sum of n rewards and gamma becomes gamma^n per transition (replay.py). Batch norm and
dropout act in train mode in the update, in eval mode in the target networks and when acting.
Exploration: mu(s) + scale(epoch) * range * noise, clipped to [-1, 1] (eq. 7, §3.2.6), or
epsilon-greedy. docs/deviations.md lists every departure from the paper and the report.

The update below (reference_steps) is the reference, differentiated by autograd. By default the same
steps run by hand (fast/ddpg_update.py: no autograd overhead, bfloat16 hidden layers with `precision:
bf16`) wherever they apply: every network but dropout's. tests/test_nets.py checks that they agree.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from arise.algos.base import OffPolicyBase
from arise.algos.losses import bootstrapped_target, weighted_mse
from arise.algos.nets import DeterministicActor, LateActionCritic, load_state_dicts, no_weight_grads, state_dicts
from arise.algos.noise import epsilon_at, make_noise, schedule_learning_rates, schedule_metrics, scheduled_noise_scale
from arise.config import RunConfig
from arise.fast.ddpg_update import DDPGByHand
from arise.fast.flat import flat_adam, polyak_update, target_copy
from arise.fast.remote_targets import RemoteTargets, remote_targets_for
from arise.replay import Batch, as_tensors, range_normalize

if TYPE_CHECKING:
    from arise.fast.env_process import EnvProcess

ACTION_RANGE = 2.0  # actions live in [-1, 1] inside the algorithm


# networks and optimisers saved by name
PARTS = ("actor", "critic", "actor_target", "critic_target", "actor_optimizer", "critic_optimizer")


def critic_loss(q: torch.Tensor, target: torch.Tensor, weights: torch.Tensor | None) -> torch.Tensor:
    """L = 1/N sum_i w_i (y_i - Q(s_i, a_i))^2 (eq. 4; w_i = 1 without prioritised replay)."""
    return weighted_mse(q, target, weights)


def actor_loss(q_policy: torch.Tensor) -> torch.Tensor:
    """-1/N sum_i Q(s_i, mu(s_i)): descending it follows the sampled policy gradient (eq. 6)."""
    return -q_policy.mean()


class DDPG(OffPolicyBase):
    def __init__(self, config: RunConfig, obs_dim: int, act_dim: int, seed: int) -> None:
        super().__init__(config, obs_dim, act_dim)
        self.state_range, self.action_range = config.state_range, config.action_range

        init = torch.Generator().manual_seed(seed)
        self.actor = DeterministicActor(obs_dim, act_dim, config.actor_layers, config.actor_batch_norm,
                                        config.dropout, init, config.final_layer_init).to(self.device)
        self.critic = LateActionCritic(obs_dim, act_dim, config.critic_layers, config.critic_batch_norm,
                                       config.dropout, init, config.final_layer_init).to(self.device)
        self.actor_target = target_copy(self.actor)
        self.critic_target = target_copy(self.critic)
        self.actor_optimizer = flat_adam(self.actor, config.actor_learning_rate)
        self.critic_optimizer = flat_adam(self.critic, config.critic_learning_rate, config.critic_weight_decay)
        # The update by hand wherever it applies (dropout needs autograd's); None: the reference runs.
        self.fast = DDPGByHand(self.actor, self.critic, self.actor_target, self.critic_target, self.actor_optimizer,
                               self.critic_optimizer, config.action_range, config.low_precision
                               ) if DDPGByHand.applies(self.actor, self.critic) else None
        # Batch norm and dropout act differently in train and eval mode; plain MLPs need no switching.
        self._mode_matters = any(isinstance(m, torch.nn.BatchNorm1d | torch.nn.Dropout)
                                 for net in (self.actor, self.critic) for m in net.modules())

        self.rng = np.random.default_rng(seed)
        self.noise = make_noise(config.noise_type, act_dim, sigma=config.sigma, theta=config.theta,
                                dt=config.ou_dt, rng=np.random.default_rng(seed + 1))
        self.epoch = 0
        self.begin_epoch(0)
        # with env_process, the targets of a requested batch come from the env's process (remote_targets.py)
        self.remote_targets: RemoteTargets | None = None

    # --- the Algorithm contract ----------------------------------------------------------------
    def begin_epoch(self, epoch: int) -> None:
        """Set the epoch-driven schedules: noise scale, epsilon, learning rates."""
        c = self.config
        self.epoch = epoch
        self.noise_scale = scheduled_noise_scale(epoch, c)
        self.epsilon = epsilon_at(epoch, c.epsilon, c.epsilon_decay, c.noise_threshold)
        schedule_learning_rates(epoch, c, self.actor_optimizer, self.critic_optimizer)

    @torch.inference_mode()
    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        if explore and self.config.epsilon_greedy and self.rng.random() < self.epsilon:
            return self.rng.uniform(-1.0, 1.0, self.act_dim).astype(np.float32)
        state = torch.as_tensor(range_normalize(obs, self.state_range), dtype=torch.float32,
                                device=self.device).unsqueeze(0)
        if self.fast is not None:  # the module's arithmetic (batch norm on running statistics), less overhead
            action = self.fast.act(state)[0].cpu().numpy()
        else:
            if self._mode_matters:
                self.actor.eval()  # batch norm and dropout act for a single state
            action = self.actor(state)[0].cpu().numpy()
        if explore and not self.config.epsilon_greedy and self.noise_scale > 0:
            action = np.clip(action + self.noise_scale * ACTION_RANGE * self.noise(), -1.0, 1.0)
        return action

    def reset_noise(self) -> None:
        self.noise.reset()

    def observe(self, obs: np.ndarray) -> None:
        pass  # no observation statistics (obs_normalization wraps the agent in NormalizedObservations)

    def schedule(self) -> dict[str, float]:
        return schedule_metrics(self.noise_scale, self.actor_optimizer, self.critic_optimizer)

    def offload(self, worker: EnvProcess) -> None:
        """The targets y read only the batch and the target networks, which the update writes last: the env's
        child computes a prefetched batch's while this process acts (fast/remote_targets.py)."""
        self.remote_targets = remote_targets_for(self, worker, self.config)

    def prefetch(self, batch: Batch) -> None:
        if self.remote_targets is not None:
            self.remote_targets.request(batch)

    def update(self, batch: Batch) -> dict[str, float]:
        """One critic step, one actor step, the soft update (Algorithm 1's inner loop)."""
        obs, actions, rewards, next_obs, terminated, weights, discounts = as_tensors(batch, self.device)
        n = rewards.shape[0]
        remote = self.remote_targets
        targets = remote.take if remote is not None and remote.pending else partial(
            self.td_target, rewards, next_obs, terminated, discounts)
        steps = self.fast.steps if self.fast is not None else self.reference_steps
        q, target, q_policy = steps(obs, actions, targets, weights)
        self.td_errors = (q - target).abs().numpy(force=True)  # for prioritised replay
        assert q.shape == target.shape == (n,), f"TD shapes {q.shape} vs {target.shape}"

        polyak_update(self.critic, self.critic_target, self.config.tau)
        polyak_update(self.actor, self.actor_target, self.config.tau)
        critic_value, actor_value, q_mean = torch.stack([critic_loss(q, target, weights), actor_loss(q_policy),
                                                         q.mean()]).tolist()
        return {"critic_loss": critic_value, "actor_loss": actor_value, "q_mean": q_mean}

    def reference_steps(self, obs: torch.Tensor, actions: torch.Tensor, targets: Callable[[], torch.Tensor],
                        weights: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The critic's step on L, then the actor's on L_mu with the critic fixed, by autograd;
        returns (Q(s, a), y, Q(s, mu(s))). `targets()` gives y (td_target, or the env process's)."""
        if self._mode_matters:  # batch norm on the batch's statistics, dropout on
            self.actor.train()
            self.critic.train()
        q = self.critic(obs, actions)
        target = targets()
        self.critic_optimizer.step(critic_loss(q, target, weights))
        with no_weight_grads(self.critic):  # differentiated for the actor's weights only
            q_policy = self.critic(obs, range_normalize(self.actor(obs), self.action_range))
            self.actor_optimizer.step(actor_loss(q_policy))
        return q.detach(), target, q_policy.detach()

    @torch.no_grad()
    def td_target(self, rewards: torch.Tensor, next_obs: torch.Tensor, terminated: torch.Tensor,
                  discounts: torch.Tensor | None = None) -> torch.Tensor:
        """y = r + gamma * (1 - terminated) * Q'(s', mu'(s')) (eq. 5), the target networks in eval mode;
        `discounts` replaces gamma per transition for n-step returns."""
        if self.fast is not None:
            next_q = self.fast.target_q(next_obs)
        else:
            next_q = self.critic_target(next_obs, range_normalize(self.actor_target(next_obs), self.action_range))
        return bootstrapped_target(rewards, self.config.gamma if discounts is None else discounts, terminated, next_q)

    def state_dict(self) -> dict[str, Any]:
        return {**state_dicts(self, PARTS), "noise": self.noise.state_dict(), "rng": self.rng.bit_generator.state,
                "epoch": self.epoch}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        load_state_dicts(self, state, PARTS)
        self.noise.load_state_dict(state["noise"])
        self.rng.bit_generator.state = state["rng"]
        self.begin_epoch(state["epoch"])
