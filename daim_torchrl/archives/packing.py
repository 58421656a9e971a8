"""Lossless compact form of an archive's parameter vectors, for checkpoints
(:meth:`daim_torchrl.archives.store.Archive.compact_state_dict`).

:func:`_pack_flat` stores each row as a bitmask of where it differs, bitwise, from a reference row plus the
differing values; :func:`_unpack_flat` restores the rows bit for bit.
"""

from __future__ import annotations

from typing import Any

import torch

from daim_torchrl.buffers import bit_view

#: Rows of the archive (evenly spaced) whose per-parameter mode is the reference of :func:`_pack_flat`.
_REFERENCE_ROWS = 256
_BIT_WEIGHTS = torch.tensor([1, 2, 4, 8, 16, 32, 64, 128], dtype=torch.uint8)


def _pack_flat(flat: torch.Tensor) -> dict[str, Any]:
    """Lossless compact form of parameter vectors ``flat`` (n, P), inverted by :func:`_unpack_flat`.

    Mutation perturbs a fraction ``m_f`` of a child's parameters and the rest are copied bit for bit, so the
    policies of one archive share many parameter values. Each row is stored as a bitmask (P / 8 bytes) of where
    it differs, bitwise, from a reference row (the per-parameter mode of up to ``_REFERENCE_ROWS`` rows), plus
    the differing values.
    """
    n, P = flat.shape
    bits = bit_view(flat)
    reference = bits[:: max(1, n // _REFERENCE_ROWS)].mode(0).values if n else bits.new_zeros(P)
    differs = bits != reference
    mask = torch.nn.functional.pad(differs, (0, -P % 8)).view(n, (P + 7) // 8, 8).to(torch.uint8)
    return {
        "reference": reference.view(flat.dtype).clone(),
        "mask": (mask * _BIT_WEIGHTS.to(flat.device)).sum(-1, dtype=torch.uint8),
        "values": flat[differs],
    }


def _unpack_flat(packed: dict[str, Any], device) -> torch.Tensor:
    """The (n, P) vectors :func:`_pack_flat` packed, bit for bit."""
    reference, mask = packed["reference"].to(device), packed["mask"].to(device)
    n, P = mask.shape[0], reference.shape[0]
    differs = ((mask.unsqueeze(-1) & _BIT_WEIGHTS.to(device)) != 0).view(n, mask.shape[1] * 8)[:, :P]
    flat = reference.expand(n, P).clone()
    flat[differs] = packed["values"].to(device)
    return flat
