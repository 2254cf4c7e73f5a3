"""Network pieces shared by the algorithms: MLP blocks, the DDPG paper's init, soft updates.

Hidden blocks are Linear -> ReLU -> [BatchNorm] -> [Dropout], the order the report gives (§3.2.3).
"""

from __future__ import annotations

import math

import torch
from torch import nn

FINAL_LAYER_INIT = 3e-3  # Lillicrap et al. §7: final layers U(-3e-3, 3e-3)


def hidden_block(in_size: int, out_size: int, batch_norm: bool, dropout: float) -> list[nn.Module]:
    layers: list[nn.Module] = [nn.Linear(in_size, out_size), nn.ReLU()]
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


def final_init(layer: nn.Linear, generator: torch.Generator | None, bound: float = FINAL_LAYER_INIT) -> None:
    nn.init.uniform_(layer.weight, -bound, bound, generator=generator)
    nn.init.uniform_(layer.bias, -bound, bound, generator=generator)


class DeterministicActor(nn.Module):
    """state -> hidden blocks -> tanh: an action in [-1, 1]^act_dim."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: list[int], batch_norm: bool, dropout: float,
                 generator: torch.Generator | None = None) -> None:
        super().__init__()
        self.body = mlp(obs_dim, hidden, batch_norm, dropout)
        self.out = nn.Linear(hidden[-1], act_dim)
        fan_in_init(self.body, generator)
        final_init(self.out, generator)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.out(self.body(obs)))


class LateActionCritic(nn.Module):
    """The DDPG critic: the state goes through all hidden layers but the last; the action joins
    there (the paper's "actions were not included until the 2nd hidden layer"). Batch norm, as
    in the paper, only on the state layers before the action enters."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: list[int], batch_norm: bool, dropout: float,
                 generator: torch.Generator | None = None) -> None:
        super().__init__()
        if len(hidden) < 2:
            raise ValueError("the DDPG critic needs at least two hidden layers (action enters the last)")
        self.state_path = mlp(obs_dim, hidden[:-1], batch_norm, dropout)
        self.joint = nn.Sequential(*hidden_block(hidden[-2] + act_dim, hidden[-1], False, dropout))
        self.out = nn.Linear(hidden[-1], 1)
        fan_in_init(self.state_path, generator)
        fan_in_init(self.joint, generator)
        final_init(self.out, generator)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Q(s, a) with shape [B] (never [B, 1]: that broadcasts silently against [B] rewards)."""
        features = self.state_path(obs)
        return self.out(self.joint(torch.cat([features, action], dim=-1))).squeeze(-1)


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
        grads = torch.autograd.grad(loss, self.params)
        flat_grad = torch.cat([g.reshape(-1) for g in grads])
        self.steps += 1
        torch._fused_adam_([self.flat], [flat_grad], [self.exp_avg], [self.exp_avg_sq], [], [self.steps],
                           lr=self.lr, beta1=self.betas[0], beta2=self.betas[1],
                           weight_decay=self.weight_decay, eps=self.eps, amsgrad=False, maximize=False)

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
