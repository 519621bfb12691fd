"""SH transfer vectors, scalar or per colour channel, as ``FLOAT4X4`` attributes.

Layout (schema version 1, unchanged since the first release, so older files still read):

- scalar transfer ``(V, n)``: attributes ``prt_T0``, ``prt_T1``, ..., 16 coefficients each in
  flat SH index order (``l(l+1)+m``), the last zero-padded; ``ceil(n / 16)`` of them;
- per channel ``(V, n, 3)``: the same as ``prt_R*``, ``prt_G*``, ``prt_B*``.

Non-finite values are stored as 0. For the GPU the coefficients are repacked as RGBA texels:
texel ``(vertex * channels + channel) * groups + group`` holds 4 coefficients (``groups =
ceil(n / 4)``), the layout ``prt_addon/methods/diffuse/sh_irradiance.glsl`` reads.
"""

from __future__ import annotations

import math
import sys
import weakref

import numpy as np

from . import Block, Encoded, check_blocks, register

__all__ = ["NAME", "VERSION", "allocate", "encode", "decode", "block_names", "texels", "texel_groups"]

NAME = "sh_vector"
VERSION = 1
FLOATS = 16  # per FLOAT4X4 attribute
PREFIXES = {1: ("prt_T",), 3: ("prt_R", "prt_G", "prt_B")}


def block_names(n_coeffs: int, channels: int) -> list[str]:
    """Attribute names of a transfer of ``n_coeffs`` coefficients and 1 or 3 channels."""
    groups = math.ceil(n_coeffs / FLOATS)
    return [f"{prefix}{g}" for prefix in PREFIXES[channels] for g in range(groups)]


def _channels(values: np.ndarray) -> list[np.ndarray]:
    if values.ndim == 2:
        return [values]
    if values.ndim == 3 and values.shape[2] == 3:
        return [values[:, :, c] for c in range(3)]
    raise ValueError(f"SH transfer must have shape (V, n) or (V, n, 3), got {values.shape}")


def allocate(n_vertices: int, n_coeffs: int, channels: int = 1) -> np.ndarray:
    """A zeroed float32 transfer to be computed into, ``(V, n)`` (``channels`` 1) or ``(V, n, 3)``
    (3): a view of the ``(V, 16 * groups)`` array per channel that the blocks are columns of, so
    :func:`encode` stores it, or any run of its rows (one object's of a scene-wide transfer),
    without a copy of its size."""
    if channels not in PREFIXES:
        raise ValueError(f"channels must be 1 or 3, got {channels}")
    groups = math.ceil(n_coeffs / FLOATS)
    base = np.zeros((channels, n_vertices, groups * FLOATS), dtype=np.float32)
    _ALLOCATED[id(base)] = base  # only these are encoded in place (and cleaned where they lie)
    _COEFFS[id(base)] = n_coeffs
    weakref.finalize(base, _COEFFS.pop, id(base), None)
    view = base[:, :, :n_coeffs]
    return view[0] if channels == 1 else np.moveaxis(view, 0, 2)


#: The arrays :func:`allocate` made and that are still alive (id -> array).
_ALLOCATED: weakref.WeakValueDictionary = weakref.WeakValueDictionary()
#: Their coefficient counts (id -> n).
_COEFFS: dict[int, int] = {}


def _address(array: np.ndarray) -> int:
    return array.__array_interface__["data"][0]


def _padded(values: np.ndarray) -> list[np.ndarray] | None:
    """Per channel, the ``(V, 16 * groups)`` rows of an :func:`allocate` array that ``values`` (a
    run of its rows, every coefficient of every channel) is a view of; else None."""
    base = values.base
    if base is None or values.dtype != np.float32 or _ALLOCATED.get(id(base)) is not base:
        return None
    channels, rows, width = base.shape
    expected = (base.strides[1], base.strides[2]) + ((base.strides[0],) if channels == 3 else ())
    if (
        values.ndim != (2 if channels == 1 else 3)
        or (channels == 3 and values.shape[2] != 3)
        or values.shape[1] != _COEFFS.get(id(base))
        or values.strides != expected
        or not base.flags.c_contiguous
    ):
        return None
    offset = _address(values) - _address(base)
    first, rest = divmod(offset, base.strides[1])
    if rest or first < 0 or first + len(values) > rows:
        return None
    return [base[c, first : first + len(values)] for c in range(channels)]


def _clean(array: np.ndarray, step: int = 1 << 16) -> None:
    """Non-finite values to 0, in place, a slice of rows at a time (small temporaries)."""
    for lo in range(0, len(array), step):
        part = array[lo : lo + step]
        part[~np.isfinite(part)] = 0.0


def encode(values) -> Encoded:
    """``(V, n)`` or ``(V, n, 3)`` transfer vectors as blocks (see the module docstring). A
    transfer made by :func:`allocate`, or a run of its rows, is encoded in place (its blocks are
    views)."""
    values = np.asarray(values)
    channels = _channels(values)
    n = values.shape[1]
    names = block_names(n, len(channels))
    groups = len(names) // len(channels)
    padded = _padded(values)
    if padded is not None:
        for rows in padded:
            _clean(rows)
        blocks = [
            Block(names[c * groups + g], "FLOAT4X4", rows[:, g * FLOATS : (g + 1) * FLOATS])
            for c, rows in enumerate(padded)
            for g in range(groups)
        ]
        return Encoded(NAME, VERSION, blocks, {"n_coeffs": int(n), "channels": len(padded)})
    blocks = []
    for c, channel in enumerate(channels):
        for g in range(groups):
            # One contiguous (V, 16) array per attribute, cleaned in place: no other copy of the
            # transfer's size, and Blender's foreach_set reads it without a copy.
            lo, hi = g * FLOATS, min(n, (g + 1) * FLOATS)
            data = np.zeros((len(values), FLOATS), dtype=np.float32)
            data[:, : hi - lo] = channel[:, lo:hi]
            _clean(data)
            blocks.append(Block(names[c * groups + g], "FLOAT4X4", data))
    return Encoded(NAME, VERSION, blocks, {"n_coeffs": int(n), "channels": len(channels)})


def decode(encoded: Encoded) -> np.ndarray:
    """The transfer vectors back: ``(V, n)`` or ``(V, n, 3)`` float32."""
    if encoded.version > VERSION:
        raise ValueError(f"SH vector transfer of schema version {encoded.version} needs a newer add-on")
    n, channels = int(encoded.meta["n_coeffs"]), int(encoded.meta["channels"])
    names = block_names(n, channels)
    by_name = {b.name: b for b in encoded.blocks}
    missing = [name for name in names if name not in by_name]
    if missing:
        raise ValueError(f"transfer attributes {', '.join(missing)} are missing; bake again")
    check_blocks([by_name[name] for name in names], len(by_name[names[0]].data), "SH transfer")
    groups = len(names) // channels
    out = []
    for c in range(channels):
        block = np.concatenate([by_name[names[c * groups + g]].data for g in range(groups)], axis=1)
        out.append(block[:, :n])
    return np.stack(out, axis=2) if channels == 3 else out[0]


def texel_groups(n_coeffs: int) -> int:
    """RGBA texels (4 coefficients each) per vertex and channel."""
    return (n_coeffs + 3) // 4


def texels(values) -> np.ndarray:
    """The transfer as ``(V * channels * groups, 4)`` float32 texels (see the module docstring)."""
    values = np.asarray(values, dtype=np.float32)
    channels = 3 if values.ndim == 3 else 1
    n = values.shape[1]
    groups = texel_groups(n)
    per_channel = values.transpose(0, 2, 1) if channels == 3 else values[:, None, :]  # (V, C, n)
    padded = np.zeros((len(values), channels, groups * 4), dtype=np.float32)
    padded[:, :, :n] = per_channel
    return padded.reshape(-1, 4)


register(sys.modules[__name__])
