"""Network pieces shared by the algorithms: MLP blocks, the DDPG paper's init, soft updates.

Hidden blocks are Linear -> ReLU -> [BatchNorm] -> [Dropout], the order the report gives (§3.2.3).
"""

from __future__ import annotations

import contextlib
import copy
import math
from collections.abc import Iterator, Sequence

import torch
from torch import nn

from arise.bf16 import Bf16Copy, HiddenLinear

FINAL_LAYER_INIT = 3e-3  # Lillicrap et al. §7: final layers U(-3e-3, 3e-3)


def hidden_block(in_size: int, out_size: int, batch_norm: bool, dropout: float) -> list[nn.Module]:
    layers: list[nn.Module] = [HiddenLinear(in_size, out_size), nn.ReLU()]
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


def head(layer: nn.Linear, features: torch.Tensor) -> torch.Tensor:
    """An output layer, always in float32: hidden features may be bfloat16 (bf16.py), but Q values of a
    few hundred would be rounded to steps of 2 there, and log-stds and TD errors need the same care."""
    return layer(features.float())


@contextlib.contextmanager
def no_weight_grads(module: nn.Module) -> Iterator[None]:
    """The actor's step differentiates through the critic for the actor's weights only (eq. 4): with
    the critic's parameters frozen meanwhile, no layer computes weight gradients nobody reads."""
    module.requires_grad_(False)
    try:
        yield
    finally:
        module.requires_grad_(True)


# --- hand-derived backward passes for plain ReLU networks -------------------------------------
# For small networks autograd's bookkeeping costs more than the arithmetic. Without batch norm or
# dropout the chain rule is a few matrix products per layer, written out below and checked against
# autograd in tests/test_nets.py. Networks with batch norm or dropout use autograd.


def is_plain(module: nn.Module) -> bool:
    """Only Linear and ReLU layers: the hand-derived backward passes apply."""
    return all(isinstance(m, nn.Linear | nn.ReLU | nn.Sequential) for m in module.modules() if m is not module)


def relu_stack_forward(layers: list[nn.Linear], x: torch.Tensor) -> list[torch.Tensor]:
    """[x, relu(x W1' + b1), ...]: every layer's input and the last output, kept for backward."""
    activations = [x]
    for layer in layers:
        x = torch.addmm(layer.bias, x, layer.weight.t()).relu_()
        activations.append(x)
    return activations


def relu_stack_backward(layers: list[nn.Linear], activations: list[torch.Tensor], grad: torch.Tensor,
                        weight_grads: list[torch.Tensor] | None) -> torch.Tensor:
    """Back through ReLU layers: appends (dW, db) pairs to weight_grads (last layer first) when it
    is given, and returns the gradient with respect to the stack's input."""
    for layer, inputs, outputs in zip(reversed(layers), reversed(activations[:-1]), reversed(activations[1:]),
                                      strict=True):
        grad = torch.ops.aten.threshold_backward(grad, outputs, 0)  # ReLU': grad where output > 0
        if weight_grads is not None:  # collected backwards: bias, weight, bias, weight, ...
            weight_grads += [grad.sum(0), grad.t() @ inputs]
        grad = grad @ layer.weight
    return grad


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
        return torch.tanh(head(self.out, self.body(obs)))

    # Plain networks only (see is_plain): forward keeping activations, then the chain rule by hand.
    def forward_traced(self, obs: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
        activations = relu_stack_forward(self.hidden_linears, obs)
        action = torch.addmm(self.out.bias, activations[-1], self.out.weight.t()).tanh_()
        return action, [*activations, action]

    def backward_traced(self, trace: list[torch.Tensor], grad_action: torch.Tensor) -> list[torch.Tensor]:
        """Gradients of every parameter, in parameters() order, given dLoss/daction."""
        *activations, action = trace
        grad = grad_action * (1 - action * action)  # tanh'
        grads = [grad.sum(0), grad.t() @ activations[-1]]
        relu_stack_backward(self.hidden_linears, activations, grad @ self.out.weight, grads)
        return grads[::-1]

    @property
    def hidden_linears(self) -> list[nn.Linear]:
        return [m for m in self.body if isinstance(m, nn.Linear)]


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
        self.joint = nn.Sequential(*hidden_block(hidden[-2] + act_dim, hidden[-1], False, dropout))
        self.out = nn.Linear(hidden[-1], 1)
        fan_in_init(self.state_path, generator)
        fan_in_init(self.joint, generator)
        final_init(self.out, generator, final_bound)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Q(s, a) with shape [B] (never [B, 1]: that broadcasts silently against [B] rewards)."""
        features = self.state_path(obs)
        return head(self.out, self.joint(torch.cat([features, action], dim=-1))).squeeze(-1)

    # Plain networks only (see is_plain): forward keeping activations, then the chain rule by hand.
    def forward_traced(self, obs: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
        state_activations = relu_stack_forward(self.state_linears, obs)
        joint_input = torch.cat([state_activations[-1], action], dim=-1)
        joint_activations = relu_stack_forward([self.joint[0]], joint_input)
        q = torch.addmm(self.out.bias, joint_activations[-1], self.out.weight.t()).squeeze(-1)
        return q, [*state_activations, *joint_activations]

    def backward_traced(self, trace: list[torch.Tensor], grad_q: torch.Tensor,
                        weight_grads: bool = True) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """(dLoss/daction, parameter gradients in parameters() order) given dLoss/dQ of shape [B].
        With weight_grads=False only the action gradient is computed (the actor's step, eq. 4)."""
        state_activations, joint_activations = trace[:-2], trace[-2:]
        grad = grad_q.unsqueeze(-1)
        features = state_activations[-1].shape[-1]
        joint = self.joint[0]
        if not weight_grads:  # through the joint layer's action columns only
            grad_joint = torch.ops.aten.threshold_backward(grad @ self.out.weight, joint_activations[-1], 0)
            return grad_joint @ joint.weight[:, features:], []
        grads = [grad.sum(0), grad.t() @ joint_activations[-1]]
        grad_joint = relu_stack_backward([joint], joint_activations, grad @ self.out.weight, grads)
        relu_stack_backward(self.state_linears, state_activations, grad_joint[:, :features], grads)
        return grad_joint[:, features:], grads[::-1]

    @property
    def state_linears(self) -> list[nn.Linear]:
        return [m for m in self.state_path if isinstance(m, nn.Linear)]


def flatten_parameters(module: nn.Module) -> torch.Tensor:
    """Make every parameter of `module` a view into one contiguous tensor, and return it.

    With small networks an update is dominated by per-tensor overhead, not arithmetic: on one
    flat tensor Adam and the soft update are one kernel each instead of one per layer.
    """
    params = list(module.parameters())
    with torch.no_grad():
        flat = torch.cat([p.detach().reshape(-1) for p in params])
        offset = 0
        for p in params:
            p.data = flat[offset:offset + p.numel()].view_as(p)
            offset += p.numel()
    module.flat_parameters = flat  # a plain attribute: state_dict still lists the named params
    offsets, offset = {}, 0
    for p in params:
        offsets[id(p)], offset = offset, offset + p.numel()
    copy16 = Bf16Copy(flat, params)  # allocated now, filled on first use in low precision
    for layer in module.modules():
        if isinstance(layer, HiddenLinear):
            layer.attach(copy16, offsets[id(layer.weight)], offsets[id(layer.bias)])
    return flat


class FlatAdam:
    """Adam (Kingma & Ba 2015, with L2 weight decay as torch.optim.Adam) over a flat parameter
    tensor, one fused kernel per step. Same arithmetic as torch.optim.Adam(fused=True)."""

    def __init__(self, params: list[torch.Tensor], flat: torch.Tensor, lr: float, weight_decay: float = 0.0,
                 betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8) -> None:
        self.params, self.flat = params, flat
        self.lr, self.weight_decay, self.betas, self.eps = lr, weight_decay, betas, eps
        self.exp_avg = torch.zeros_like(flat)
        self.exp_avg_sq = torch.zeros_like(flat)
        self.steps = torch.zeros((), dtype=torch.float32, device=flat.device)

    def step(self, loss: torch.Tensor) -> None:
        """Differentiate `loss` with respect to these parameters only, then take an Adam step."""
        self.apply(torch.autograd.grad(loss, self.params))

    @torch.no_grad()
    def apply(self, grads: Sequence[torch.Tensor]) -> None:
        """An Adam step with the given gradients, one per parameter in order."""
        flat_grad = torch.cat([g.reshape(-1) for g in grads])
        self.steps += 1
        torch._fused_adam_([self.flat], [flat_grad], [self.exp_avg], [self.exp_avg_sq], [], [self.steps],
                           lr=self.lr, beta1=self.betas[0], beta2=self.betas[1],
                           weight_decay=self.weight_decay, eps=self.eps, amsgrad=False, maximize=False)
        torch.autograd.graph.increment_version(self.flat)  # the fused kernel does not: Bf16Copy watches it

    def state_dict(self) -> dict[str, torch.Tensor | float]:
        return {"exp_avg": self.exp_avg.clone(), "exp_avg_sq": self.exp_avg_sq.clone(),
                "steps": self.steps.clone(), "lr": self.lr}

    def load_state_dict(self, state: dict[str, torch.Tensor | float]) -> None:
        self.exp_avg.copy_(state["exp_avg"])
        self.exp_avg_sq.copy_(state["exp_avg_sq"])
        self.steps.copy_(state["steps"])
        self.lr = float(state["lr"])


@torch.no_grad()
def polyak_update(source: nn.Module, target: nn.Module, tau: float) -> None:
    """target <- tau * source + (1 - tau) * target, for parameters and floating buffers
    (batch-norm running statistics); integer buffers (batch counts) are copied."""
    source_flat, target_flat = getattr(source, "flat_parameters", None), getattr(target, "flat_parameters", None)
    if source_flat is not None and target_flat is not None:
        target_flat.lerp_(source_flat, tau)
    else:
        torch._foreach_lerp_(list(target.parameters()), list(source.parameters()), tau)
    for target_buffer, source_buffer in zip(target.buffers(), source.buffers(), strict=True):
        if target_buffer.dtype.is_floating_point:
            target_buffer.lerp_(source_buffer, tau)
        else:
            target_buffer.copy_(source_buffer)


class QCritic(nn.Module):
    """Q(s, a) with state and action concatenated at the input (TD3's and SAC's critic)."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: list[int], generator: torch.Generator | None = None) -> None:
        super().__init__()
        self.body = mlp(obs_dim + act_dim, hidden)
        self.out = nn.Linear(hidden[-1], 1)
        fan_in_init(self, generator)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Shape [B]."""
        return head(self.out, self.body(torch.cat([obs, action], dim=-1))).squeeze(-1)


class TwinQCritic(nn.Module):
    """Two independent Q networks (clipped double Q, Fujimoto et al. 2018), one module so that one
    flat optimiser steps both."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: list[int], generator: torch.Generator | None = None) -> None:
        super().__init__()
        self.q1 = QCritic(obs_dim, act_dim, hidden, generator)
        self.q2 = QCritic(obs_dim, act_dim, hidden, generator)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.q1(obs, action), self.q2(obs, action)


LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0  # SAC's usual clamp (Haarnoja et al.'s reference code)


class SquashedGaussianActor(nn.Module):
    """SAC's policy: a = tanh(u), u ~ N(mean(s), std(s)); log pi(a|s) includes the tanh Jacobian
    (Haarnoja et al. 2018, appendix C, eq. 21)."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: list[int], generator: torch.Generator | None = None) -> None:
        super().__init__()
        self.body = mlp(obs_dim, hidden)
        self.mean = nn.Linear(hidden[-1], act_dim)
        self.log_std = nn.Linear(hidden[-1], act_dim)
        fan_in_init(self, generator)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        features = self.body(obs)
        return head(self.mean, features), head(self.log_std, features).clamp(LOG_STD_MIN, LOG_STD_MAX)

    def sample(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """A reparameterised action in (-1, 1) and its log-probability, shape [B]."""
        mean, log_std = self(obs)
        std = log_std.exp()
        noise = torch.randn_like(mean)
        pre_tanh = mean + std * noise
        action = torch.tanh(pre_tanh)
        gaussian_log_prob = (-0.5 * noise.pow(2) - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        # log(1 - tanh(u)^2) written stably: 2 * (log 2 - u - softplus(-2u))
        jacobian = (2 * (math.log(2) - pre_tanh - torch.nn.functional.softplus(-2 * pre_tanh))).sum(-1)
        return action, gaussian_log_prob - jacobian

    def deterministic(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self(obs)[0])


def state_dicts(owner: object, names: Sequence[str]) -> dict[str, dict]:
    """The state_dict() of each named network or optimiser attribute of an algorithm."""
    return {name: getattr(owner, name).state_dict() for name in names}


def load_state_dicts(owner: object, state: dict[str, dict], names: Sequence[str]) -> None:
    for name in names:
        getattr(owner, name).load_state_dict(state[name])


def weighted_mse(prediction: torch.Tensor, target: torch.Tensor, weights: torch.Tensor | None) -> torch.Tensor:
    """mean (prediction - target)^2, each term scaled by its importance weight when given (PER)."""
    squared = (prediction - target).square()
    return squared.mean() if weights is None else (weights * squared).mean()


def flat_adam(net: nn.Module, lr: float, weight_decay: float = 0.0) -> FlatAdam:
    """Flatten `net`'s parameters and return a FlatAdam over them."""
    flat = flatten_parameters(net)
    return FlatAdam(list(net.parameters()), flat, lr=lr, weight_decay=weight_decay)


def target_copy(net: nn.Module) -> nn.Module:
    """A frozen copy for soft updates: no gradients, eval mode (batch norm on running statistics),
    flat parameters so that polyak_update is one kernel."""
    target = copy.deepcopy(net).eval().requires_grad_(False)
    flatten_parameters(target)
    return target
