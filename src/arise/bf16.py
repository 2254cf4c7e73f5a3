"""bfloat16 hidden layers for updates (config `precision: bf16`).

On CPUs with AMX / AVX-512 BF16 a bfloat16 matrix product runs ~3x faster than float32. Inside
`low_precision(True)` every HiddenLinear multiplies in bfloat16 (float32 accumulation) with a
bfloat16 copy of its weights that is refreshed only when the float32 weights change; weights,
gradients handed to the optimiser, output layers (see `nets.head`) and losses stay float32.
torch.autocast does the same arithmetic but casts every weight at every use: our parameters are
views into one flat tensor, which its weight cache skips, and those casts ate most of the gain.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import torch
from torch import nn

_enabled = False


@contextmanager
def low_precision(enabled: bool) -> Iterator[None]:
    global _enabled
    previous, _enabled = _enabled, enabled
    try:
        yield
    finally:
        _enabled = previous


def in_configured_precision(update: Callable[[Any, Any], dict[str, float]]) -> Callable[[Any, Any], dict[str, float]]:
    """Decorates an algorithm's update(batch): it runs in low precision when config.precision is bf16."""

    @functools.wraps(update)
    def wrapped(self: Any, batch: Any) -> dict[str, float]:
        with low_precision(self.config.precision == "bf16"):
            return update(self, batch)

    return wrapped


class Bf16Copy:
    """A bfloat16 copy of a flat float32 parameter tensor, re-cast when the original changed: an
    in-place write to the flat tensor (Adam, soft update) or to a parameter (load_state_dict) bumps
    that tensor's version counter."""

    def __init__(self, flat: torch.Tensor, params: list[torch.Tensor]) -> None:
        self.flat, self.params = flat, params
        self.data: torch.Tensor | None = None  # allocated on first use: float32 runs never need it
        self.version: tuple[int, ...] = ()

    def get(self) -> torch.Tensor:
        version = (self.flat._version, *(p._version for p in self.params))
        if self.data is None or version != self.version:
            self.data = self.flat.to(torch.bfloat16) if self.data is None else self.data.copy_(self.flat)
            self.version = version
        return self.data


class _Bf16Linear(torch.autograd.Function):
    @staticmethod
    def forward(ctx: Any, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor, weight16: torch.Tensor,
                bias16: torch.Tensor) -> torch.Tensor:
        x16 = x.to(torch.bfloat16)
        ctx.save_for_backward(x16, weight16)
        return torch.addmm(bias16, x16, weight16.t())

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        x16, weight16 = ctx.saved_tensors
        grad16 = grad.to(torch.bfloat16)
        grad_x = grad16 @ weight16 if ctx.needs_input_grad[0] else None
        grad_weight = (grad16.t() @ x16).float() if ctx.needs_input_grad[1] else None
        grad_bias = grad.sum(0, dtype=torch.float32) if ctx.needs_input_grad[2] else None
        return grad_x, grad_weight, grad_bias, None, None


class HiddenLinear(nn.Linear):
    """nn.Linear that multiplies in bfloat16 inside `low_precision(True)` once `attach` gave it its
    place in a Bf16Copy; otherwise (acting, float32 runs) exactly nn.Linear."""

    bf16: tuple[Bf16Copy, int, int] | None = None  # the copy, weight offset, bias offset

    def attach(self, copy: Bf16Copy, weight_offset: int, bias_offset: int) -> None:
        self.bf16 = (copy, weight_offset, bias_offset)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not _enabled or self.bf16 is None:
            return super().forward(x)
        copy, weight_offset, bias_offset = self.bf16
        data = copy.get()
        weight16 = data[weight_offset:weight_offset + self.weight.numel()].view_as(self.weight)
        bias16 = data[bias_offset:bias_offset + self.bias.numel()]
        return _Bf16Linear.apply(x, self.weight, self.bias, weight16, bias16)
