"""Errors a user can cause, and the one boundary check every public function uses.

A :class:`UserError` carries a one-line message that says what to fix, in the user's terms.
The command-line tools catch it, print the line on stderr and exit with status 2; library
code raises it and never prints.
"""
from __future__ import annotations

from typing import Sequence

import torch


class UserError(ValueError):
    """A mistake in the user's input (file, annotation, option), with a one-line fix."""


def check_tensor(x: object, name: str, dims: Sequence[int | str | None], *,
                 finite: bool = True) -> torch.Tensor:
    """Check that ``x`` is a tensor of the given shape, naming the dimension that is wrong.

    Args:
        x: the value to check.
        name: its name in the caller's signature, used in the message.
        dims: expected shape; an ``int`` is a fixed size, a ``str`` names a free dimension
            (``"N"``, ``"P"``), ``None`` accepts any size; a leading ``"*"`` accepts any
            number of leading dimensions.
        finite: also refuse NaN and infinite values (floating tensors only).

    Returns:
        ``x``, unchanged.
    """
    if not isinstance(x, torch.Tensor):
        raise UserError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    shape = x.shape
    lead = bool(dims) and dims[0] == "*"
    fixed = dims[1:] if lead else dims
    offset = len(shape) - len(fixed)
    if offset < 0 or (offset and not lead):
        raise UserError(f"{name} must have shape {_spec(dims)}, got {tuple(shape)}")
    for i, d in enumerate(fixed):
        if isinstance(d, int) and shape[offset + i] != d:
            raise UserError(f"{name} must have shape {_spec(dims)}: dimension {offset + i} is "
                            f"{shape[offset + i]}, expected {d}")
    if finite and x.is_floating_point() and x.numel() and not bool(torch.isfinite(x).all()):
        raise UserError(f"{name} contains NaN or infinite values")
    return x


def _spec(dims: Sequence[int | str | None]) -> str:
    return "(" + ", ".join(str(d) for d in dims) + ")"
