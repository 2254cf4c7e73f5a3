"""Flat parameters: each network's parameters are views of one contiguous tensor.

With small networks an update is dominated by per-tensor overhead, not arithmetic: on one flat tensor
Adam and the soft update are one kernel each instead of one per layer, and the hand-derived passes
(manual.py) read fused layers as single views (see TwinQCritic.flat_order).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Sequence
from typing import TypeVar

import torch
from torch import nn

from arise.fast.bf16 import Bf16Copy
from arise.fast.manual import Layer

ViewsT = TypeVar("ViewsT")


def flat_view(module: nn.Module, source: torch.Tensor, first: torch.Tensor, shape: tuple[int, ...]) -> torch.Tensor:
    """A view of `source` (a flattened module's flat parameters, their bfloat16 copy or a flat
    gradient) of `shape`, starting where parameter `first` starts."""
    offset = module.flat_offsets[id(first)]
    return source[offset:offset + math.prod(shape)].view(shape)


def weight_sources(module: nn.Module, low_precision: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """(where hidden layers read their weights, where heads read theirs): the bfloat16 copy and the
    float32 parameters in low precision, the float32 parameters twice otherwise."""
    flat = module.flat_parameters
    return (module.bf16_copy.get() if low_precision else flat), flat


def cached_views(module: nn.Module, low_precision: bool,
                 build: Callable[[torch.Tensor, torch.Tensor], ViewsT]) -> ViewsT:
    """`build(hidden source, head source)` (a network's layer views, see weight_sources), built once
    per source tensor and reused: Adam, the soft update, the bfloat16 refresh and load_state_dict all
    write these tensors in place, so their views stay current. Building them anew each call cost
    ~60-80 us a network, ~0.4 ms per SAC update. Callers must not mutate what this returns."""
    hidden_source, head_source = weight_sources(module, low_precision)  # refreshes a stale bf16 copy
    key = (low_precision, hidden_source.data_ptr(), head_source.data_ptr())  # the cache keeps both alive
    cache = module.__dict__.setdefault("_view_cache", {})
    if key not in cache:
        cache[key] = build(hidden_source, head_source)
    return cache[key]


def module_layers(module: nn.Module, linears: list[nn.Linear], source: torch.Tensor) -> list[Layer]:
    return [(flat_view(module, source, m.weight, tuple(m.weight.shape)),
             flat_view(module, source, m.bias, tuple(m.bias.shape))) for m in linears]


def flatten_parameters(module: nn.Module, place: Callable[[torch.Tensor], torch.Tensor] | None = None) -> torch.Tensor:
    """Make every parameter of `module` a view into one contiguous tensor, and return it. The order
    in it is the module's `flat_order()` where it has one (fused layers are then one view, see
    TwinQCritic), else parameters() order. `place` puts that tensor, and each buffer, where it
    returns them (shared memory: remote_targets.py); a flattened module can be flattened again so."""
    params = module.flat_order() if hasattr(module, "flat_order") else list(module.parameters())
    with torch.no_grad():
        flat = torch.cat([p.detach().reshape(-1) for p in params])
        if place is not None:  # all placed before any is swapped in: a failed placement leaves the module whole
            flat = place(flat)
            placed = {(owner, name): place(buffer) for owner in module.modules()
                      for name, buffer in owner._buffers.items() if buffer is not None}
            for (owner, name), buffer in placed.items():
                owner._buffers[name] = buffer
        offsets, offset = {}, 0
        for p in params:
            p.data = flat[offset:offset + p.numel()].view_as(p)
            offsets[id(p)], offset = offset, offset + p.numel()
    # plain attributes: state_dict still lists the named parameters
    module.flat_parameters, module.flat_params, module.flat_offsets = flat, params, offsets
    module.__dict__["_view_cache"] = {}  # views of an earlier flat tensor (a deepcopy's) never serve this one
    module.flat_buffers = list(module.buffers())  # batch-norm statistics: written in place, listed once
    module.bf16_copy = Bf16Copy(flat, params)  # filled on first use in low precision
    return flat


def canonical_positions(module: nn.Module) -> torch.Tensor | None:
    """Flat positions of the parameters in parameters() order, or None where that is the flat order:
    optimiser state is saved in parameters() order, so checkpoints do not depend on the layout."""
    params = list(module.parameters())
    if [id(p) for p in params] == [id(p) for p in module.flat_params]:
        return None
    return torch.cat([torch.arange(module.flat_offsets[id(p)], module.flat_offsets[id(p)] + p.numel())
                      for p in params])


class FlatAdam:
    """Adam (Kingma & Ba 2015, with L2 weight decay as torch.optim.Adam) over a flat parameter
    tensor, one fused kernel per step. Same arithmetic as torch.optim.Adam(fused=True)."""

    def __init__(self, params: list[torch.Tensor], flat: torch.Tensor, lr: float, weight_decay: float = 0.0,
                 betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8,
                 canonical: torch.Tensor | None = None, decayed: torch.Tensor | None = None) -> None:
        self.params, self.flat, self.canonical = params, flat, canonical  # params in flat order
        self.lr, self.weight_decay, self.betas, self.eps = lr, weight_decay, betas, eps
        # 1 where weight decay applies, 0 elsewhere (None: everywhere, as torch.optim.Adam)
        self.decayed = decayed
        self.exp_avg = torch.zeros_like(flat)
        self.exp_avg_sq = torch.zeros_like(flat)
        self.flat_grad = torch.zeros_like(flat)
        self.steps = torch.zeros((), dtype=torch.float32, device=flat.device)
        self._grad_views: dict[tuple[torch.Size, ...], list[torch.Tensor]] = {}  # flat_grad seen as each list's shapes

    def step(self, loss: torch.Tensor) -> None:
        """Differentiate `loss` with respect to these parameters only, then take an Adam step."""
        self.apply(torch.autograd.grad(loss, self.params))

    @torch.no_grad()
    def apply(self, grads: Sequence[torch.Tensor]) -> None:
        """An Adam step with the given gradients, in flat order (any shapes, float32 or bfloat16):
        they are copied into one float32 buffer, the cast done by the copy: one foreach call into views of
        it cached by the gradients' shapes (a DDPG Table 1 update 1.50 -> 1.45 ms in bf16)."""
        shapes = tuple(grad.shape for grad in grads)
        if (views := self._grad_views.get(shapes)) is None:
            views, offset = [], 0
            for shape in shapes:
                views.append(self.flat_grad[offset:offset + shape.numel()].view(shape))
                offset += shape.numel()
            assert offset == self.flat.numel(), f"{offset} gradient values for {self.flat.numel()} parameters"
            self._grad_views[shapes] = views
        torch._foreach_copy_(views, list(grads))
        self.apply_flat(self.flat_grad)

    @torch.no_grad()
    def apply_flat(self, flat_grad: torch.Tensor) -> None:
        self.steps += 1
        decay = self.weight_decay
        if decay and self.decayed is not None:  # L2 on some parameters only: added to their gradient here
            flat_grad.addcmul_(self.flat, self.decayed, value=decay)
            decay = 0.0
        torch._fused_adam_([self.flat], [flat_grad], [self.exp_avg], [self.exp_avg_sq], [], [self.steps],
                           lr=self.lr, beta1=self.betas[0], beta2=self.betas[1],
                           weight_decay=decay, eps=self.eps, amsgrad=False, maximize=False)
        torch.autograd.graph.increment_version(self.flat)  # the fused kernel does not: Bf16Copy watches it

    def state_dict(self) -> dict[str, torch.Tensor | float]:
        def saved(moment: torch.Tensor) -> torch.Tensor:
            return moment.clone() if self.canonical is None else moment[self.canonical]

        return {"exp_avg": saved(self.exp_avg), "exp_avg_sq": saved(self.exp_avg_sq),
                "steps": self.steps.clone(), "lr": self.lr}

    def load_state_dict(self, state: dict[str, torch.Tensor | float]) -> None:
        for moment, saved in ((self.exp_avg, state["exp_avg"]), (self.exp_avg_sq, state["exp_avg_sq"])):
            if self.canonical is None:
                moment.copy_(saved)
            else:
                moment[self.canonical] = saved
        self.steps.copy_(state["steps"])
        self.lr = float(state["lr"])


@torch.no_grad()
def polyak_update(source: nn.Module, target: nn.Module, tau: float) -> None:
    """target <- tau * source + (1 - tau) * target, for parameters and floating buffers
    (batch-norm running statistics); integer buffers (batch counts) are copied. Both nets are flattened
    (flat_adam, target_copy): one lerp over each's single parameter tensor."""
    target.flat_parameters.lerp_(source.flat_parameters, tau)
    for target_buffer, source_buffer in zip(target.flat_buffers, source.flat_buffers, strict=True):
        if target_buffer.dtype.is_floating_point:
            target_buffer.lerp_(source_buffer, tau)
        else:
            target_buffer.copy_(source_buffer)


def flat_adam(net: nn.Module, lr: float, weight_decay: float = 0.0,
              betas: tuple[float, float] = (0.9, 0.999)) -> FlatAdam:
    """Flatten `net`'s parameters and return a FlatAdam over them; weight decay, when given, applies to
    the weight matrices of its linear layers only, not to biases or batch-norm scales and shifts
    (decaying a batch-norm scale shrinks its layer; OpenAI Baselines' DDPG keeps the term off biases, and
    off its output layer too)."""
    flat = flatten_parameters(net)
    decayed = None
    if weight_decay:
        decayed = torch.zeros_like(flat)
        for layer in (m for m in net.modules() if isinstance(m, nn.Linear)):
            offset = net.flat_offsets[id(layer.weight)]
            decayed[offset:offset + layer.weight.numel()] = 1.0
    return FlatAdam(net.flat_params, flat, lr=lr, weight_decay=weight_decay, betas=betas,
                    canonical=canonical_positions(net), decayed=decayed)

def target_copy(net: nn.Module) -> nn.Module:
    """A frozen copy for soft updates: no gradients, eval mode (batch norm on running statistics),
    flat parameters so that polyak_update is one kernel."""
    target = copy.deepcopy(net).eval().requires_grad_(False)
    flatten_parameters(target)
    return target
