"""What PPO and TRPO share: a Gaussian policy with a state-independent log-std, a value net, generalised advantage
estimation, the rollout they learn from, and the acting half of both (ActorCritic).

Actions are sampled a ~ N(mu(s), diag(exp(log_std))^2) and clipped to [-1, 1] only on their way to the env (the
env boundary scales them to its range): the rollout keeps the sample itself, whose log-probability the update
compares. Acting without exploration takes the clipped mean.

GAE (Schulman et al. 2016, "High-dimensional continuous control using generalized advantage estimation"), with
V(s_{t+1}) of the true next state (the final observation where an episode ended):
    delta_t = r_t + gamma * (1 - terminated_t) * V(s_{t+1}) - V(s_t)          eq. 10
    A_t     = delta_t + gamma * lambda * (1 - ended_t) * A_{t+1}             eq. 16, cut where an episode ends
so a time limit (truncation) bootstraps from the value of its last state and a fall (termination) does not
(confusing the two is a classic bug); the value net's targets are A_t + V(s_t), the TD(lambda) returns.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from arise.algos.nets import fan_in_init
from arise.algos.running_stats import RunningMeanStd
from arise.config import RunConfig
from arise.fast.flat import FlatAdam, canonical_positions, flatten_parameters
from arise.fast.numpy_acting import NumpyMLP

ADAM_EPS = 1e-5  # SB3's on-policy Adam epsilon (ActorCriticPolicy), which RL Zoo's tuned values assume
LOG_2PI = math.log(2 * math.pi)
ACTIVATIONS: dict[str, Callable[[torch.Tensor], torch.Tensor]] = {"tanh": torch.tanh, "relu": torch.relu}


class Rollout(NamedTuple):
    """One rollout, flattened over steps and envs: what an update learns from."""

    obs: torch.Tensor  # [B, obs_dim], normalised as they were acted on
    actions: torch.Tensor  # [B, act_dim], the Gaussian samples (before clipping)
    log_probs: torch.Tensor  # [B], log pi_old(a|s)
    values: torch.Tensor  # [B], V_old(s)
    advantages: torch.Tensor  # [B], GAE
    returns: torch.Tensor  # [B], advantages + values: the value net's targets


class Sample(NamedTuple):
    """What the policy did in a batch of states (one per env), float32."""

    obs: np.ndarray  # [N, obs_dim] normalised
    actions: np.ndarray  # [N, act_dim]
    log_probs: np.ndarray  # [N]
    values: np.ndarray  # [N]


def gae(rewards: torch.Tensor, values: torch.Tensor, next_values: torch.Tensor, terminated: torch.Tensor,
        ended: torch.Tensor, gamma: float, lam: float) -> torch.Tensor:
    """Advantages [T, N] of a rollout of T steps of N envs (eqs. 10 and 16 above). next_values[t] is V of the state
    after step t: the next step's where the episode goes on, the final observation's where it ended; terminated
    and ended (terminated or truncated) are boolean [T, N]."""
    assert rewards.shape == values.shape == next_values.shape == terminated.shape == ended.shape  # pitfall 3
    go_on, bootstrap = (~ended).to(rewards.dtype), (~terminated).to(rewards.dtype)
    deltas = rewards + gamma * bootstrap * next_values - values
    advantages = torch.empty_like(rewards)
    running = torch.zeros_like(rewards[0])
    for t in range(len(rewards) - 1, -1, -1):
        running = deltas[t] + gamma * lam * go_on[t] * running
        advantages[t] = running
    return advantages


def gaussian_log_prob(mean: torch.Tensor, log_std: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """log N(actions; mean, exp(log_std)^2), summed over action dims: [B]."""
    return (-0.5 * ((actions - mean) / log_std.exp()).square() - log_std - 0.5 * LOG_2PI).sum(-1)


def gaussian_entropy(log_std: torch.Tensor) -> torch.Tensor:
    """The entropy of the diagonal Gaussian (the same in every state: its std is state-independent)."""
    return (log_std + 0.5 * (1.0 + LOG_2PI)).sum(-1)


def gaussian_kl(mean_old: torch.Tensor, log_std_old: torch.Tensor, mean: torch.Tensor,
                log_std: torch.Tensor) -> torch.Tensor:
    """KL(N_old || N), summed over action dims: [B]."""
    var_old, var = (2 * log_std_old).exp(), (2 * log_std).exp()
    return (log_std - log_std_old + (var_old + (mean_old - mean).square()) / (2 * var) - 0.5).sum(-1)


class MLP(nn.Module):
    """Linear layers with the activation between them (none after the last), called by F.linear: a net this small
    spent more time in nn.Module's call machinery than in its arithmetic."""

    def __init__(self, sizes: list[int], activation: str, out_gain: float, ortho: bool,
                 generator: torch.Generator) -> None:
        super().__init__()
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in itertools.pairwise(sizes))
        self.activation = ACTIVATIONS[activation]
        for index, layer in enumerate(self.layers):
            if not ortho:  # PyTorch's default rule, drawn from the run's generator
                fan_in_init(layer, generator)
                continue
            # orthogonal weights and zero biases (SB3's ortho_init, after the PPO authors' baselines): gain sqrt(2)
            # in hidden layers, out_gain (0.01 for the action mean, 1 for the value) at the output
            gain = out_gain if index == len(self.layers) - 1 else math.sqrt(2)
            nn.init.orthogonal_(layer.weight, gain=gain, generator=generator)
            nn.init.zeros_(layer.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        *hidden, last = self.layers
        for layer in hidden:
            x = self.activation(F.linear(x, layer.weight, layer.bias))
        return F.linear(x, last.weight, last.bias)


class GaussianPolicy(nn.Module):
    """state -> hidden layers -> the action mean; the log-std is a parameter of its own, the same in every state."""

    def __init__(self, obs_dim: int, act_dim: int, config: RunConfig, generator: torch.Generator) -> None:
        super().__init__()
        self.mean = MLP([obs_dim, *config.actor_layers, act_dim], config.activation, 0.01, config.ortho_init,
                        generator)
        self.log_std = nn.Parameter(torch.full((act_dim,), config.log_std_init))

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.mean(obs), self.log_std


class ValueNet(nn.Module):
    """V(s), shape [B] (never [B, 1]: it would broadcast against [B] returns)."""

    def __init__(self, obs_dim: int, config: RunConfig, generator: torch.Generator) -> None:
        super().__init__()
        self.net = MLP([obs_dim, *config.critic_layers, 1], config.activation, 1.0, config.ortho_init, generator)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs).squeeze(-1)


def adam(net: nn.Module, lr: float) -> FlatAdam:
    """Adam over a flattened net (torch.optim.Adam's arithmetic in one kernel: fast/flat.py), SB3's epsilon."""
    return FlatAdam(net.flat_params, net.flat_parameters, lr=lr, eps=ADAM_EPS, canonical=canonical_positions(net))


def flat_grads(loss: torch.Tensor, *nets: nn.Module) -> list[torch.Tensor]:
    """d loss / d parameters of each flattened net, one flat tensor a net (in its flat order)."""
    params = [p for net in nets for p in net.flat_params]
    grads = iter(torch.autograd.grad(loss, params))
    return [torch.cat([next(grads).reshape(-1) for _ in net.flat_params]) for net in nets]


def explained_variance(predicted: torch.Tensor, targets: torch.Tensor) -> float:
    """1 - Var(targets - predicted) / Var(targets): 1 for a perfect value net, 0 for one no better than a constant."""
    variance = targets.var()
    return float("nan") if variance == 0 else float(1 - (targets - predicted).var() / variance)


class ActorCritic:
    """The acting half of PPO and TRPO: the policy, the value net, the observation statistics (obs_normalization)
    and the generator that samples actions and minibatches, all saved in the algorithm's state."""

    def __init__(self, config: RunConfig, obs_dim: int, act_dim: int, seed: int) -> None:
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.device = torch.device(config.torch_device)
        init = torch.Generator().manual_seed(seed)
        self.policy = GaussianPolicy(obs_dim, act_dim, config, init).to(self.device)
        self.value = ValueNet(obs_dim, config, init).to(self.device)
        for net in (self.policy, self.value):  # one tensor a net: Adam, clipping and TRPO's steps are one op each
            flatten_parameters(net)
        self.generator = torch.Generator(self.device).manual_seed(seed + 1)
        self.stats = RunningMeanStd(obs_dim) if config.obs_normalization else None
        # acting runs in NumPy on copies of the nets' weights (fast/numpy_acting.py), learning in torch
        self.acting_mean = NumpyMLP(self.policy, self.policy.mean.layers, config.activation)
        self.acting_value = NumpyMLP(self.value, self.value.net.layers, config.activation)

    def observe(self, obs: np.ndarray) -> None:
        """Observations the run met, one row per env: the statistics learn from each."""
        if self.stats is not None:
            for row in obs:
                self.stats.update(row)

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        """float32 [N, obs_dim], as the nets see them."""
        return self.stats.normalize(obs) if self.stats is not None else np.asarray(obs, dtype=np.float32)

    def explore(self, obs: np.ndarray) -> Sample:
        """Sampled actions, their log-probabilities and the states' values, for a batch of raw observations."""
        scaled = self.normalize(obs)
        mean = self.acting_mean(scaled)
        log_std = self.policy.log_std.detach().cpu().numpy()
        noise = torch.randn(mean.shape, generator=self.generator, device=self.device).cpu().numpy()
        actions = mean + np.exp(log_std) * noise
        # gaussian_log_prob of these actions, from their noise: (a - mean) / std is the noise itself
        log_probs = -0.5 * np.square(noise).sum(-1) - (log_std.sum() + np.float32(0.5 * LOG_2PI * len(log_std)))
        return Sample(scaled, actions, log_probs, self.acting_value(scaled)[:, 0])

    def values(self, obs: np.ndarray) -> np.ndarray:
        """V of a batch of raw observations (the final ones of episodes cut by a time limit, a rollout's last)."""
        return self.acting_value(self.normalize(obs))[:, 0]

    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        """One action in [-1, 1]^act_dim: the mean, or with `explore` a sample."""
        batch = np.asarray(obs)[None]
        action = self.explore(batch).actions if explore else self.acting_mean(self.normalize(batch))
        return np.clip(action[0], -1.0, 1.0)

    def state_dict(self) -> dict[str, Any]:
        state = {"actor": self.policy.state_dict(), "critic": self.value.state_dict(),
                 "generator": self.generator.get_state()}
        if self.stats is not None:
            state["obs_normalizer"] = self.stats.state_dict()
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.policy.load_state_dict(state["actor"])
        self.value.load_state_dict(state["critic"])
        self.generator.set_state(state["generator"])
        if self.stats is not None:
            self.stats.load_state_dict(state["obs_normalizer"])


class ActsByNets:
    """PPO's and TRPO's acting, as the rollout loop and the evaluations ask it of an algorithm: their
    ActorCritic's."""

    nets: ActorCritic

    def act(self, obs: np.ndarray, explore: bool) -> np.ndarray:
        return self.nets.act(obs, explore)

    def explore(self, obs: np.ndarray) -> Sample:
        return self.nets.explore(obs)

    def values(self, obs: np.ndarray) -> np.ndarray:
        return self.nets.values(obs)

    def observe(self, obs: np.ndarray) -> None:
        self.nets.observe(obs)

    def reset_noise(self) -> None:
        pass  # exploration is the policy's own sampling
