"""A small MLP's forward pass in NumPy, for acting: one step of a few envs costs torch more in per-operation
dispatch than in arithmetic (PPO's and TRPO's explore of two envs runs ~3x faster so). The float32 weights are
copied from the torch net whenever its flat parameters were written (versions.py): after an update, a line-search
step or load_state_dict."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from torch import nn

from arise.fast.versions import written_version


def _tanh(x: np.ndarray) -> np.ndarray:
    return np.tanh(x, out=x)


def _relu(x: np.ndarray) -> np.ndarray:
    return np.maximum(x, 0.0, out=x)


ACTIVATIONS = {"tanh": _tanh, "relu": _relu}


class NumpyMLP:
    """`linears` of the flattened `owner` (their activation between them, none after the last) as x @ W + b."""

    def __init__(self, owner: nn.Module, linears: Sequence[nn.Linear], activation: str) -> None:
        self.owner, self.linears = owner, list(linears)
        self.activation = ACTIVATIONS[activation]
        self.version: tuple[int, ...] = ()
        self.layers: list[tuple[np.ndarray, np.ndarray]] = []

    def weights(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """(W transposed, b) per layer, copied anew where the torch parameters changed."""
        version = written_version(self.owner.flat_parameters, self.owner.flat_params)
        if version != self.version:
            self.layers = [(np.ascontiguousarray(layer.weight.detach().cpu().numpy().T),
                            layer.bias.detach().cpu().numpy().copy()) for layer in self.linears]
            self.version = version
        return self.layers

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """x: float32 [N, in] -> float32 [N, out]."""
        *hidden, (weight, bias) = self.weights()
        for w, b in hidden:
            x = x @ w
            x += b
            x = self.activation(x)
        out = x @ weight
        out += bias
        return out
