"""The algorithms' networks: MLP blocks, the DDPG paper's init, actors and critics.

Hidden blocks are Linear -> ReLU -> [BatchNorm] -> [Dropout], the order the report gives (§3.2.3).
These are plain autograd modules: the reference updates in ddpg.py, td3.py and sac.py call them, and the only
updates of tqc.py and crossq.py. The
algorithms flatten each network's parameters into one tensor (fast/flat.py); `flat_order()` says how the
twin critics and SAC's heads lie in it, so that the hand-derived passes of fast/networks.py read fused
layers as single views.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator, Sequence

import torch
from torch import nn

FINAL_LAYER_INIT = 3e-3  # Lillicrap et al. §7: final layers U(-3e-3, 3e-3)


def hidden_block(in_size: int, out_size: int, batch_norm: bool, dropout: float) -> list[nn.Module]:
    """Linear (a Bf16Linear, float32 unless an update asks otherwise), ReLU, then batch norm and dropout if asked."""
    layers: list[nn.Module] = [Bf16Linear(in_size, out_size), nn.ReLU()]
    if batch_norm:
        layers.append(nn.BatchNorm1d(out_size))
    if dropout > 0:
        layers.append(nn.Dropout(dropout))
    return layers


def mlp(in_size: int, hidden: list[int], batch_norm: bool = False, dropout: float = 0.0) -> nn.Sequential:
    """Hidden layers only; callers add their own output layer."""
    layers: list[nn.Module] = []
    for size in hidden:
        layers += hidden_block(in_size, size, batch_norm, dropout)
        in_size = size
    return nn.Sequential(*layers)


class BatchRenorm(nn.Module):
    """Batch renormalisation (Ioffe 2017), CrossQ's normaliser (Bhatt et al. 2024), with the constants of their
    code (sbx; sb3-contrib's port): momentum 0.01, eps 1e-3, r clipped to [1/3, 3], d to [-5, 5]. In training mode
    it normalises by the batch's statistics, after warm_up forward passes corrected towards the running ones,
        x^ = (x - mu_B) / sigma_B * r + d,   r = sigma_B / sigma,   d = (mu_B - mu) / sigma   (r, d held constant)
    and moves the running statistics; in eval mode it normalises by the running statistics alone."""

    MOMENTUM, EPS, R_MAX, D_MAX = 0.01, 1e-3, 3.0, 5.0

    def __init__(self, features: int, warm_up: int = 100_000) -> None:
        super().__init__()
        self.warm_up = warm_up
        self.scale = nn.Parameter(torch.ones(features))
        self.shift = nn.Parameter(torch.zeros(features))
        self.register_buffer("running_mean", torch.zeros(features))
        self.register_buffer("running_var", torch.ones(features))
        self.register_buffer("passes", torch.zeros((), dtype=torch.long))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # each form folded into one gain and bias a feature, so that the batch is read and written once
        # (x^ * scale + shift = centred * gain + bias): half the time of the step-by-step form, forward and back
        if not self.training:
            gain = (self.running_var + self.EPS).rsqrt() * self.scale
            return torch.addcmul(self.shift - self.running_mean * gain, x, gain)
        mean = x.mean(0)
        centred = x - mean
        # x.var(0)'s value (unbiased), summed from the centred batch: torch's CPU var is ~8x slower here
        var = centred.square().sum(0) / (len(x) - 1)
        gain, bias = (var + self.EPS).rsqrt() * self.scale, self.shift
        if self.passes > self.warm_up:
            running_std = (self.running_var + self.EPS).sqrt()
            r = ((var + self.EPS).sqrt() / running_std).detach().clamp(1 / self.R_MAX, self.R_MAX)
            d = ((mean - self.running_mean) / running_std).detach().clamp(-self.D_MAX, self.D_MAX)
            gain, bias = gain * r, d * self.scale + self.shift
        with torch.no_grad():
            self.running_mean.lerp_(mean, self.MOMENTUM)
            self.running_var.lerp_(var, self.MOMENTUM)
            self.passes += 1
        return torch.addcmul(bias, centred, gain)


class Bf16Linear(nn.Linear):
    """nn.Linear whose product may run in bfloat16 (`in_bf16`): input and weight rounded to bfloat16, the product
    back in float32 before its float32 bias; the weight itself, its gradient and the optimiser stay float32.
    Every hidden layer of nets.mlp and renorm_mlp; the autograd updates (TQC's, CrossQ's) turn it on with precision
    bf16, during updates only (autograd rounds the gradients alike)."""

    in_bf16 = False

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.in_bf16:
            return super().forward(x)
        return nn.functional.linear(x.to(torch.bfloat16), self.weight.to(torch.bfloat16)).float() + self.bias


@contextlib.contextmanager
def bf16_products(layers: Sequence[Bf16Linear]) -> Iterator[None]:
    """The layers' products in bfloat16 meanwhile."""
    for layer in layers:
        layer.in_bf16 = True
    try:
        yield
    finally:
        for layer in layers:
            layer.in_bf16 = False


def renorm_mlp(in_size: int, hidden: list[int]) -> nn.Sequential:
    """CrossQ's hidden layers: batch renormalisation before every linear layer, the input's and the output
    layer's included (the last BatchRenorm here feeds the caller's output layer)."""
    layers: list[nn.Module] = []
    for size in hidden:
        layers += [BatchRenorm(in_size), Bf16Linear(in_size, size), nn.ReLU()]
        in_size = size
    return nn.Sequential(*layers, BatchRenorm(in_size))


def fan_in_init(module: nn.Module, generator: torch.Generator | None) -> None:
    """Hidden layers: U(-1/sqrt(f), 1/sqrt(f)) with f the layer's fan-in (the paper's choice)."""
    for layer in module.modules():
        if isinstance(layer, nn.Linear):
            bound = 1.0 / math.sqrt(layer.in_features)
            nn.init.uniform_(layer.weight, -bound, bound, generator=generator)
            nn.init.uniform_(layer.bias, -bound, bound, generator=generator)


def final_init(layer: nn.Linear, generator: torch.Generator | None, bound: float | None = FINAL_LAYER_INIT) -> None:
    """Output layers: U(-bound, bound) (the paper: 3e-3, so first Q values and actions are near 0);
    bound None uses the fan-in rule of the hidden layers (PyTorch's and Stable-Baselines3's default)."""
    if bound is None:
        fan_in_init(layer, generator)
        return
    nn.init.uniform_(layer.weight, -bound, bound, generator=generator)
    nn.init.uniform_(layer.bias, -bound, bound, generator=generator)


@contextlib.contextmanager
def no_weight_grads(module: nn.Module) -> Iterator[None]:
    """The actors' steps differentiate through the critic for the actor's weights only: with the
    critic's parameters frozen meanwhile, no layer computes weight gradients nobody reads."""
    module.requires_grad_(False)
    try:
        yield
    finally:
        module.requires_grad_(True)


class DeterministicActor(nn.Module):
    """state -> hidden blocks -> tanh: an action in [-1, 1]^act_dim."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: list[int], batch_norm: bool, dropout: float,
                 generator: torch.Generator | None = None, final_bound: float | None = FINAL_LAYER_INIT) -> None:
        super().__init__()
        self.body = mlp(obs_dim, hidden, batch_norm, dropout)
        self.out = nn.Linear(hidden[-1], act_dim)
        fan_in_init(self.body, generator)
        final_init(self.out, generator, final_bound)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.out(self.body(obs)))


class LateActionCritic(nn.Module):
    """The DDPG critic: the state goes through all hidden layers but the last; the action joins
    there (the paper's "actions were not included until the 2nd hidden layer"). Batch norm, as
    in the paper, only on the state layers before the action enters."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: list[int], batch_norm: bool, dropout: float,
                 generator: torch.Generator | None = None, final_bound: float | None = FINAL_LAYER_INIT) -> None:
        super().__init__()
        if len(hidden) < 2:
            raise ValueError("the DDPG critic needs at least two hidden layers (action enters the last)")
        self.state_path = mlp(obs_dim, hidden[:-1], batch_norm, dropout)
        self.act_dim = act_dim
        self.joint = nn.Sequential(*hidden_block(hidden[-2] + act_dim, hidden[-1], False, dropout))
        self.out = nn.Linear(hidden[-1], 1)
        fan_in_init(self.state_path, generator)
        fan_in_init(self.joint, generator)
        final_init(self.out, generator, final_bound)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Q(s, a) with shape [B] (never [B, 1]: that broadcasts silently against [B] rewards)."""
        features = self.state_path(obs)
        return self.out(self.joint(torch.cat([features, action], dim=-1))).squeeze(-1)


class QCritic(nn.Module):
    """Q(s, a) with state and action concatenated at the input (TD3's and SAC's critic)."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: list[int], generator: torch.Generator | None = None,
                 renorm: bool = False) -> None:
        super().__init__()
        self.body = (renorm_mlp if renorm else mlp)(obs_dim + act_dim, hidden)
        self.out = nn.Linear(hidden[-1], 1)
        fan_in_init(self, generator)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Shape [B]."""
        return self.out(self.body(torch.cat([obs, action], dim=-1))).squeeze(-1)


class TwinQCritic(nn.Module):
    """Two independent Q networks (clipped double Q, Fujimoto et al. 2018), one module so that one
    flat optimiser steps both."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: list[int], generator: torch.Generator | None = None,
                 renorm: bool = False) -> None:
        super().__init__()
        self.q1 = QCritic(obs_dim, act_dim, hidden, generator, renorm)
        self.q2 = QCritic(obs_dim, act_dim, hidden, generator, renorm)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.q1(obs, action), self.q2(obs, action)

    def flat_order(self) -> list[nn.Parameter]:
        """Each parameter of Q1 next to its twin in Q2: both first layers are then one [2H, in]
        weight and each deeper layer one [2, H', H] stack for the passes by hand (fast/manual.twin_forward)."""
        return [p for pair in zip(self.q1.parameters(), self.q2.parameters(), strict=True) for p in pair]


LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0  # SAC's usual clamp (Haarnoja et al.'s reference code)


class SquashedGaussianActor(nn.Module):
    """SAC's policy: a = tanh(u), u ~ N(mean(s), std(s)); log pi(a|s) includes the tanh Jacobian
    (Haarnoja et al. 2018, appendix C, eq. 21)."""

    log_std_bounds = (LOG_STD_MIN, LOG_STD_MAX)

    def __init__(self, obs_dim: int, act_dim: int, hidden: list[int], generator: torch.Generator | None = None,
                 renorm: bool = False) -> None:
        super().__init__()
        self.body = (renorm_mlp if renorm else mlp)(obs_dim, hidden)
        self.mean = nn.Linear(hidden[-1], act_dim)
        self.log_std = nn.Linear(hidden[-1], act_dim)
        fan_in_init(self, generator)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The pre-tanh mean and the clamped log-std."""
        features = self.body(obs)
        return self.mean(features), self.log_std(features).clamp(LOG_STD_MIN, LOG_STD_MAX)

    def sample(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """A reparameterised action in (-1, 1) and its log-probability, shape [B]."""
        mean, log_std = self(obs)
        action, log_prob = self.squash(mean, log_std, log_std.exp(), torch.randn_like(mean))
        return action, log_prob

    def deterministic(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self(obs)[0])

    @staticmethod
    def squash(mean: torch.Tensor, log_std: torch.Tensor, std: torch.Tensor,
               noise: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(tanh(u), log pi) for u = mean + std * noise, log pi with the tanh Jacobian."""
        pre_tanh = mean + std * noise
        action = torch.tanh(pre_tanh)
        gaussian_log_prob = (-0.5 * noise.pow(2) - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        # log(1 - tanh(u)^2) written stably: 2 * (log 2 - u - softplus(-2u))
        jacobian = (2 * (math.log(2) - pre_tanh - torch.nn.functional.softplus(-2 * pre_tanh))).sum(-1)
        return action, gaussian_log_prob - jacobian

    def flat_order(self) -> list[nn.Parameter]:
        """The mean and log-std heads side by side: one [2A, H] output layer for the passes by hand."""
        return [*self.body.parameters(), self.mean.weight, self.log_std.weight, self.mean.bias, self.log_std.bias]


def state_dicts(owner: object, names: Sequence[str]) -> dict[str, dict]:
    """The state_dict() of each named network or optimiser attribute of an algorithm."""
    return {name: getattr(owner, name).state_dict() for name in names}


def load_state_dicts(owner: object, state: dict[str, dict], names: Sequence[str]) -> None:
    for name in names:
        getattr(owner, name).load_state_dict(state[name])

