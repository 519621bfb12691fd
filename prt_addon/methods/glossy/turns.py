"""A glossy object's cluster products under the World, turn by turn.

Each frame the GPU needs every cluster's mean and vectors applied to the World's light (the
``cluster_tex`` texture, :meth:`.Glossy.gpu_lighting`): ``K (n' + 1)`` matrix-vector products of
``n x n``, reading every table's row once (61 MB a turn at glossy lmax 6 with 256 x 24
clusters). Turning the World about Z changes only the light, and the first ``n = (L + 1)^2``
coefficients of an SH light turned by ``a`` are a trigonometric polynomial of degree ``L`` in
``a`` (band ``l`` mixes ``cos(m a)`` and ``sin(m a)``, ``m <= l``). So are the products, being
linear in the light: ``P(a) = F_0 + sum_m cos(m a) F_cm + sin(m a) F_sm``. With the ``2 L + 1``
terms ``F`` computed once per light (the light turned to ``2 L + 1`` evenly spaced angles, their
discrete Fourier transform: exact for a polynomial of that degree), a turn is one weighted sum
of ``2 L + 1`` texel arrays, already in the texture's layout.

Arrays: the tables ``(n, R)`` or ``(3, n, R)`` float32 (the payload's ``state``: row ``i`` of
every mean and vector matrix as a column, ``R = K (n' + 1) n``); texels ``(R / n * B, 4)``
float32 with ``B`` :func:`block_texels` (rgb: the three colour channels' products).
"""

from __future__ import annotations

import math
import weakref

import numpy as np

__all__ = ["block_texels", "cluster_texels", "fourier_lights", "TurnCache"]


def block_texels(n: int) -> int:
    """Texels a cluster's mean or vector takes in ``cluster_tex``: ``n`` rounded up to a power
    of two, so that a block never straddles a texture row (rows are 4096 texels) and the shader
    finds a block's row and column once, not per texel."""
    return 1 << max(0, int(n) - 1).bit_length()


def cluster_texels(stacked_t: np.ndarray, light: np.ndarray) -> np.ndarray:
    """``cluster_tex`` for one light ``(>= n, 3)``: the tables applied to it, laid out in blocks."""
    n = stacked_t.shape[-2]
    light32 = np.ascontiguousarray(np.asarray(light, dtype=np.float32)[:n])
    if stacked_t.ndim == 2:  # one GEMM for the three channels
        products = light32.T @ stacked_t  # (3, blocks * n)
    else:  # a matrix per channel: each channel's light times its tables
        products = np.stack([light32[:, c] @ stacked_t[c] for c in range(3)])
    block = block_texels(n)
    texels = np.zeros((products.shape[1] // n, block, 4), dtype=np.float32)
    texels[:, :n, :3] = products.T.reshape(-1, n, 3)
    return texels.reshape(-1, 4)


def _harmonics(angle: float, degree: int) -> np.ndarray:
    """``[1, cos a, sin a, cos 2a, sin 2a, ...]`` to ``degree``, ``(2 degree + 1,)``."""
    m = np.arange(1, degree + 1)
    out = np.empty(2 * degree + 1)
    out[0] = 1.0
    out[1::2] = np.cos(m * angle)
    out[2::2] = np.sin(m * angle)
    return out


def fourier_lights(turned, n: int) -> np.ndarray:
    """``(2 L + 1, n, 3)`` float64: the terms ``F`` of a light whose first ``n = (L + 1)^2``
    coefficients at angle ``a`` are ``turned(a)`` ``(>= n, 3)``, so that
    ``turned(a)[:n] = _harmonics(a, L) @ F`` for every ``a``."""
    degree = math.isqrt(n) - 1
    count = 2 * degree + 1
    angles = 2.0 * np.pi * np.arange(count) / count
    samples = np.stack([np.asarray(turned(a), dtype=np.float64)[:n] for a in angles])  # (N, n, 3)
    basis = np.stack([_harmonics(a, degree) for a in angles])  # (N, N)
    weights = basis.T * np.where(np.arange(count) == 0, 1.0, 2.0)[:, None] / count
    return np.einsum("jk,knc->jnc", weights, samples)


class TurnCache:
    """Per object (its tables, held weakly) and light: the Fourier terms of its texels, made on
    the second turn under one light (a single frame costs no more than one product)."""

    def __init__(self):
        self._entries: dict = {}  # id(tables) -> (weak reference, light key, turns seen, terms)

    def _forget(self, ident):
        self._entries.pop(ident, None)

    def texels(self, stacked_t: np.ndarray, key, turned, angle) -> np.ndarray:
        """``cluster_tex`` of the tables under the light ``turned(angle)``; ``key`` identifies
        the unturned light (equal keys: ``turned`` is the same function)."""
        n = stacked_t.shape[-2]
        ident = id(stacked_t)
        entry = self._entries.get(ident)
        if entry is None or entry[0]() is not stacked_t or entry[1] != key:
            ref = weakref.ref(stacked_t, lambda _ref, ident=ident: self._forget(ident))
            entry = (ref, key, 0, None)
        ref, _, seen, terms = entry
        if terms is None and seen >= 1:  # turned again under this light: keep its terms
            lights = fourier_lights(turned, n)
            terms = np.stack([cluster_texels(stacked_t, light) for light in lights])
        self._entries[ident] = (ref, key, seen + 1, terms)
        if terms is None:
            return cluster_texels(stacked_t, turned(angle))
        degree = math.isqrt(n) - 1
        weights = _harmonics(float(angle), degree).astype(np.float32)
        return (weights @ terms.reshape(len(terms), -1)).reshape(-1, 4)
