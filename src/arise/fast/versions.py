"""When a flat parameter tensor was last written, for copies of it that must follow its changes."""

from __future__ import annotations

import torch


def written_version(flat: torch.Tensor, params: list[torch.Tensor]) -> tuple[int, ...]:
    """Changes whenever `flat` or one of the parameters viewing it is written in place: an optimiser's step or a
    copy into the flat tensor bumps its version counter, load_state_dict bumps the parameters' (their `.data` is a
    view made by flatten_parameters, whose counter is its own)."""
    return (flat._version, *(p._version for p in params))
