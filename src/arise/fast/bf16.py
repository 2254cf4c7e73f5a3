"""The bfloat16 weights of updates in `precision: bf16`.

On CPUs with AMX / AVX-512 BF16 a bfloat16 matrix product of our sizes runs ~4x faster than float32.
With `precision: bf16` the hand-derived updates (manual.py) run their hidden layers in bfloat16 with
a bfloat16 copy of each network's flat weights, cast only when the float32 weights change; weights,
optimiser state, output layers, losses and acting stay float32. torch.autocast does the same
arithmetic but casts every weight at every use (our parameters are views of one flat tensor, which
its weight cache skips), and those casts ate most of the gain.
"""

from __future__ import annotations

import torch

from arise.fast.versions import written_version


class Bf16Copy:
    """A bfloat16 copy of a flat float32 parameter tensor, re-cast when the original changed (versions.py)."""

    def __init__(self, flat: torch.Tensor, params: list[torch.Tensor]) -> None:
        self.flat, self.params = flat, params
        self.data: torch.Tensor | None = None  # allocated on first use: float32 runs never need it
        self.version: tuple[int, ...] = ()

    def invalidate(self) -> None:
        """The next get() casts anew: another process wrote the original (version counters are per process)."""
        self.version = ()

    def get(self) -> torch.Tensor:
        version = written_version(self.flat, self.params)
        if self.data is None or version != self.version:
            self.data = self.flat.to(torch.bfloat16) if self.data is None else self.data.copy_(self.flat)
            self.version = version
        return self.data
