"""A glossy object's cluster products under the World, for one turn.

Each frame the GPU needs every cluster's mean and vectors applied to the World's turned light
(the ``cluster_tex`` texture, :meth:`.Glossy.gpu_lighting`): ``K (n' + 1)`` matrix-vector
products of ``n x n``, reading every table's row once (61 MB a turn at glossy lmax 6 with 256 x
24 clusters; memory-bound: benchmarks/results/glossy_viewport.md).

Measured and not kept: a turn about Z changes only the light, and the products are a
trigonometric polynomial of the angle of degree glossy lmax, so they can be kept as their
``2 L + 1`` Fourier terms and a turn be one weighted sum of those. It read about as many bytes
(``(2 L + 1) 3 R`` floats against ``n R``) and was 1.45 times faster at glossy lmax 6 with 256 x
24 clusters (7.8 against 11.2 ms), for 49 MB more an object: not worth its memory.

Arrays: the tables ``(n, R)`` or ``(3, n, R)`` float32 (the payload's ``state``: row ``i`` of
every mean and vector matrix as a column, ``R = K (n' + 1) n``); products ``(3, R)``; texels
``(R / n * B, 4)`` float32 with ``B`` :func:`block_texels` (rgb: the three colour channels'
products).
"""

from __future__ import annotations

import numpy as np

__all__ = ["block_texels", "products", "layout", "cluster_texels"]


def block_texels(n: int) -> int:
    """Texels a cluster's mean or vector takes in ``cluster_tex``: ``n`` rounded up to a power
    of two, so that a block never straddles a texture row (rows are 4096 texels) and the shader
    finds a block's row and column once, not per texel."""
    return 1 << max(0, int(n) - 1).bit_length()


def products(stacked_t: np.ndarray, light: np.ndarray) -> np.ndarray:
    """The tables applied to one light ``(>= n, 3)``: ``(3, R)`` float32."""
    n = stacked_t.shape[-2]
    light32 = np.ascontiguousarray(np.asarray(light, dtype=np.float32)[:n])
    if stacked_t.ndim == 2:  # one GEMM for the three channels
        return light32.T @ stacked_t
    return np.stack([light32[:, c] @ stacked_t[c] for c in range(3)])  # each channel's own tables


def layout(values: np.ndarray, n: int, out: np.ndarray | None = None) -> np.ndarray:
    """Products ``(3, R)`` laid out as ``cluster_tex``'s blocks ``(R / n * B, 4)`` (into ``out``,
    whose padding stays zero, when given)."""
    block = block_texels(n)
    if out is None:
        out = np.zeros((values.shape[1] // n * block, 4), dtype=np.float32)
    out.reshape(-1, block, 4)[:, :n, :3] = values.T.reshape(-1, n, 3)
    return out


def cluster_texels(stacked_t: np.ndarray, light: np.ndarray) -> np.ndarray:
    """``cluster_tex`` for one light ``(>= n, 3)``: the tables applied to it, laid out in blocks."""
    return layout(products(stacked_t, light), stacked_t.shape[-2])
