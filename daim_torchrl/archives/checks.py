"""Argument checks shared by the archives: a tensor of a given shape, integer or finite real."""

from __future__ import annotations

from typing import Any

import torch


def _is_integer(t: torch.Tensor) -> bool:
    return not (t.dtype.is_floating_point or t.dtype.is_complex or t.dtype == torch.bool)


def _tensor(value: Any, name: str, shape: tuple[int | None, ...], *, integer: bool = False) -> torch.Tensor:
    """``value`` as a tensor of ``shape`` (``None`` = any size), finite if floating; ValueError naming ``name``."""
    if not isinstance(value, torch.Tensor):
        try:
            value = torch.as_tensor(value)
        except (TypeError, ValueError, RuntimeError) as err:
            raise ValueError(f"{name} must be a tensor, got {type(value).__name__}") from err
    if value.dim() != len(shape) or any(
        s is not None and s != v for s, v in zip(shape, value.shape, strict=True)
    ):
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{name} must have shape {want}, got {tuple(value.shape)}")
    if integer:
        if not _is_integer(value):
            raise ValueError(f"{name} must be an integer tensor, got dtype {value.dtype}")
    elif value.dtype.is_complex or value.dtype == torch.bool:
        raise ValueError(f"{name} must be a real tensor, got dtype {value.dtype}")
    elif value.dtype.is_floating_point and not bool(torch.isfinite(value).all()):
        raise ValueError(f"{name} contains NaN or inf")
    return value
