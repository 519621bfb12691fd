"""All-frequency transfer as attribute blocks: visibility bits on the cube grid plus SH vectors.

Layout (schema version 2):

- ``prt_V0``, ``prt_V1``, ...: ``FLOAT4X4`` attributes holding the visibility words as raw 32-bit
  patterns (16 words each). The whole grid (``6 * 32 * 32`` bits are 192 words, 12 attributes),
  or in the compact layout (``options['layout']`` 'COMPACT') the bits of the texels the bright
  lights reach followed by the coarse grid's (:func:`.visibility.slot_layout`; about 120
  bytes under a single sun at 6 x 64 x 64), whatever the words' count in the meta. The bits are
  stored bit for bit (Blender keeps attribute memory as written, through undo, save and load:
  tested), never as float values;
- ``prt_S0``, ...: ``FLOAT4X4`` attributes of the SH coefficients as IEEE half floats, two to a
  32-bit word (raw patterns too): per channel the residual transfer (``(lmax + 1)^2``), then,
  for interreflection, the bounce transfer (``(bounce_lmax + 1)^2``), zero-padded; one channel,
  or R, then G, then B when bounces between coloured surfaces make the transfer
  colour-dependent. Half floats keep 11 bits (a relative 5e-4, far below the transfer's sampling
  error) so that bits and SH at lmax 6 with bounces fit in 1 KB a vertex (16 attributes);
- ``prt_L0``, ...: with the bright lights' first-bounce table (:mod:`.light_bounce`; meta
  ``light_bounce`` its ``[H, N]`` or ``[H, N, 3]`` shape), its values as half floats in the
  same packing, height, then azimuth, then channel (64 bytes a height and channel at 32
  azimuths). Older bakes have none and relight through the SH bounce alone.

For the GPU the words become floats holding 24-bit integers (exact in float32): texel
``vertex * bit_texels + k`` holds words of 24 bits ``4k .. 4k + 3``; the SH part follows the
``sh_vector`` texel layout.
"""

from __future__ import annotations

import dataclasses
import math
import sys

import numpy as np

from ... import sh
from ...codecs import Block, Encoded, check_blocks, register

__all__ = ["NAME", "VERSION", "AFValues", "encode", "decode", "bit_texels", "texels", "bits_as_texels"]

NAME = "cube_bits"
#: 2: the compact layout (``options['layout']`` 'COMPACT': only the bits of the texels the bright
#: lights reach, then the coarse grid's; :func:`.visibility.slot_layout`); 1 stored the
#: whole grid, which version 2 reads as before.
VERSION = 2
FLOATS = 16


@dataclasses.dataclass
class AFValues:
    """All-frequency transfer of one object (what the method computes and relights with).

    Attributes
    ----------
    words : (V, W) ndarray of uint32
        Visibility bits on the ``6 x size x size`` grid (:mod:`.visibility`).
    residual : (V, (lmax + 1)^2) or (V, (lmax + 1)^2, 3) ndarray of float32
        SH transfer of the residual lighting (direct, plus bounces when interreflected).
    bounce : ndarray or None
        SH transfer of the bounces alone at ``bounce_lmax`` (for the bright lights' bounces).
    size : int
        Cube face size.
    lmax, bounce_lmax : int
        ``bounce_lmax`` is -1 without bounces.
    options : dict
        The relighting options baked with it (``relight``, ``lights``, ``haar_terms``;
        ``bounce_heights``: the heights of ``light_bounce``).
    light_bounce : (V, H, N) or (V, H, N, 3) ndarray of float32, optional
        The bright lights' first bounce missed by the SH bounce, per light height and azimuth
        (:mod:`.light_bounce`).
    """

    words: np.ndarray
    residual: np.ndarray
    bounce: np.ndarray | None
    size: int
    lmax: int
    bounce_lmax: int = -1
    options: dict = dataclasses.field(default_factory=dict)
    light_bounce: np.ndarray | None = None

    @property
    def channels(self) -> int:
        return 3 if self.residual.ndim == 3 else 1

    @property
    def words_by_index(self) -> np.ndarray:
        """The words transposed, ``(W, V)`` contiguous: picking the few words a set of lights
        needs is then a copy of whole rows (the relight's gather)."""
        cached = self.__dict__.get("_words_by_index")
        if cached is None:
            cached = np.ascontiguousarray(np.asarray(self.words, dtype=np.uint32).T)
            self.__dict__["_words_by_index"] = cached
        return cached

    @property
    def sh_joined(self) -> np.ndarray:
        """Residual then bounce coefficients side by side, ``(V, n_res + n_bounce)`` (or with a
        channel axis), contiguous: the relight's one pass over the SH part."""
        cached = self.__dict__.get("_sh_joined")
        if cached is None:
            parts = [self.residual] + ([self.bounce] if self.bounce is not None else [])
            cached = np.ascontiguousarray(np.concatenate(parts, axis=1), dtype=np.float32)
            self.__dict__["_sh_joined"] = cached
        return cached

    def __len__(self) -> int:
        return len(self.words)


def _sh_width(values: AFValues) -> int:
    return sh.n_coeffs(values.lmax) + (sh.n_coeffs(values.bounce_lmax) if values.bounce_lmax >= 0 else 0)


def _sh_rows(values: AFValues) -> list[np.ndarray]:
    """Per channel ``(V, width)``: residual then bounce coefficients."""
    residual = values.residual if values.residual.ndim == 3 else values.residual[:, :, None]
    parts = [residual]
    if values.bounce is not None:
        parts.append(values.bounce if values.bounce.ndim == 3 else values.bounce[:, :, None])
    joined = np.concatenate(parts, axis=1)
    return [joined[:, :, c] for c in range(joined.shape[2])]


def encode(values: AFValues) -> Encoded:
    words = np.ascontiguousarray(values.words, dtype="<u4")
    groups = math.ceil(words.shape[1] / FLOATS)
    padded = np.zeros((len(words), groups * FLOATS), dtype="<u4")
    padded[:, : words.shape[1]] = words
    raw = padded.view(np.float32)  # raw bit patterns, not values
    blocks = [Block(f"prt_V{g}", "FLOAT4X4", raw[:, g * FLOATS : (g + 1) * FLOATS]) for g in range(groups)]
    halves = np.concatenate(_sh_rows(values), axis=1)  # (V, channels * width)
    halves = np.nan_to_num(halves, nan=0.0, posinf=0.0, neginf=0.0).astype("<f2")
    sh_groups = math.ceil(halves.shape[1] / (2 * FLOATS))
    packed = np.zeros((len(words), sh_groups * 2 * FLOATS), dtype="<f2")
    packed[:, : halves.shape[1]] = halves
    sh_raw = packed.view(np.float32)  # two halves to a 32-bit word, raw patterns
    for g in range(sh_groups):
        blocks.append(Block(f"prt_S{g}", "FLOAT4X4", sh_raw[:, g * FLOATS : (g + 1) * FLOATS]))
    if values.light_bounce is not None:  # half floats too, 32 to an attribute
        table = values.light_bounce
        flat = (table if table.ndim == 4 else table[..., None]).reshape(len(words), -1)
        flat = np.nan_to_num(flat, nan=0.0, posinf=0.0, neginf=0.0).astype("<f2")
        lb_groups = math.ceil(flat.shape[1] / (2 * FLOATS))
        packed = np.zeros((len(words), lb_groups * 2 * FLOATS), dtype="<f2")
        packed[:, : flat.shape[1]] = flat
        lb_raw = packed.view(np.float32)
        for g in range(lb_groups):
            blocks.append(Block(f"prt_L{g}", "FLOAT4X4", lb_raw[:, g * FLOATS : (g + 1) * FLOATS]))
    meta = {
        "size": int(values.size),
        "words": int(words.shape[1]),
        "lmax": int(values.lmax),
        "bounce_lmax": int(values.bounce_lmax),
        "channels": values.channels,
        "options": dict(values.options),
    }
    if values.light_bounce is not None:
        meta["light_bounce"] = list(values.light_bounce.shape[1:])  # H, N (and 3 per channel)
    return Encoded(NAME, VERSION, blocks, meta)


def decode(encoded: Encoded) -> AFValues:
    if encoded.version > VERSION:
        raise ValueError(f"all-frequency transfer of schema version {encoded.version} needs a newer add-on")
    meta = encoded.meta
    by_name = {b.name: b for b in encoded.blocks}
    n_words = int(meta["words"])
    groups = math.ceil(n_words / FLOATS)
    lmax, bounce_lmax, channels = int(meta["lmax"]), int(meta["bounce_lmax"]), int(meta["channels"])
    n_res = sh.n_coeffs(lmax)
    width = n_res + (sh.n_coeffs(bounce_lmax) if bounce_lmax >= 0 else 0)
    sh_groups = math.ceil(channels * width / (2 * FLOATS))
    names = [f"prt_V{g}" for g in range(groups)] + [f"prt_S{k}" for k in range(sh_groups)]
    missing = [name for name in names if name not in by_name]
    if missing:
        raise ValueError(f"transfer attributes {', '.join(missing)} are missing; bake again")
    check_blocks([by_name[name] for name in names], len(by_name[names[0]].data), "all-frequency transfer")
    raw = np.concatenate([by_name[f"prt_V{g}"].data for g in range(groups)], axis=1)
    words = np.ascontiguousarray(raw).view("<u4")[:, :n_words].astype(np.uint32)
    sh_raw = np.concatenate([by_name[f"prt_S{g}"].data for g in range(sh_groups)], axis=1)
    halves = np.ascontiguousarray(sh_raw).view("<f2")[:, : channels * width].astype(np.float32)
    per_channel = [halves[:, c * width : (c + 1) * width] for c in range(channels)]
    joined = np.stack(per_channel, axis=2) if channels == 3 else per_channel[0]
    joined = np.ascontiguousarray(joined)
    residual = joined[:, :n_res]
    bounce = joined[:, n_res:width] if bounce_lmax >= 0 else None
    values = AFValues(
        words, residual, bounce, int(meta["size"]), lmax, bounce_lmax, dict(meta.get("options", {}))
    )
    if meta.get("light_bounce"):
        shape = [int(k) for k in meta["light_bounce"]]
        count = math.prod(shape)
        lb_groups = math.ceil(count / (2 * FLOATS))
        lb_names = [f"prt_L{g}" for g in range(lb_groups)]
        missing = [name for name in lb_names if name not in by_name]
        if missing:
            raise ValueError(f"transfer attributes {', '.join(missing)} are missing; bake again")
        check_blocks([by_name[name] for name in lb_names], len(words), "all-frequency transfer")
        lb_raw = np.concatenate([by_name[name].data for name in lb_names], axis=1)
        table = np.ascontiguousarray(lb_raw).view("<f2")[:, :count].astype(np.float32)
        values.light_bounce = table.reshape(len(words), *shape)
    values.__dict__["_sh_joined"] = joined  # the views' own memory: no second copy
    return values


def bit_texels(n_words: int) -> int:
    """RGBA texels per vertex holding its bits as 24-bit integers."""
    return math.ceil(math.ceil(n_words * 32 / 24) / 4)


def _as_24_bit_floats(words: np.ndarray) -> np.ndarray:
    """``(V, W)`` 32-bit words as ``(V * bit_texels(W), 4)`` float32 24-bit integers, every
    three words becoming four 24-bit chunks (bit order kept)."""
    v, w = words.shape
    triples = np.zeros((v, math.ceil(w / 3) * 3), dtype=np.uint32)
    triples[:, :w] = words
    a, b, c = (triples[:, k::3] for k in range(3))
    mask = np.uint32(0xFFFFFF)
    chunks = np.stack(
        [a & mask, (a >> 24) | ((b & 0xFFFF) << 8), (b >> 16) | ((c & 0xFF) << 16), c >> 8], axis=2
    ).reshape(v, -1)
    per_vertex = bit_texels(w) * 4
    out = np.zeros((v, per_vertex), dtype=np.float32)
    out[:, : min(per_vertex, chunks.shape[1])] = chunks[:, :per_vertex]
    return out.reshape(-1, 4)


def bits_as_texels(words: np.ndarray) -> np.ndarray:
    """``(V, W)`` 32-bit words as ``(V * bit_texels(W), 4)`` float32 texels of 24-bit integers
    (bit ``t`` of a vertex is bit ``t % 24`` of its float ``t / 24``), as the shaders read bits."""
    return _as_24_bit_floats(np.asarray(words, dtype=np.uint32))


def texels(values: AFValues) -> tuple[np.ndarray, np.ndarray]:
    """GPU texels: the bits as 24-bit integers ``(V * bit_texels, 4)`` and the SH coefficients
    ``(V * channels * groups, 4)`` (``groups = ceil(width / 4)``), float32."""
    bit_data = _as_24_bit_floats(np.asarray(values.words, dtype=np.uint32))
    width = _sh_width(values)
    groups = (width + 3) // 4
    rows = np.stack(_sh_rows(values), axis=1)  # (V, C, width)
    sh_data = np.zeros((len(rows), rows.shape[1], groups * 4), dtype=np.float32)
    sh_data[:, :, :width] = rows
    return bit_data, sh_data.reshape(-1, 4)


register(sys.modules[__name__])
