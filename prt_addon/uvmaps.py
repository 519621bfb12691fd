"""Images in a mesh's UV space: which triangle covers each texel, and padding across charts.

A texture baked in UV space (the per-pixel albedo the shader multiplies, the relit radiance of
Lighting to Image) needs, per texel, the triangle whose UV triangle holds the texel's centre and
the texel's barycentric coordinates there (:func:`rasterize`), so that any corner attribute (a
UV map, a colour) and any vertex quantity (transfer, radiance) is interpolated as the GPU would
at that point. Texels no triangle covers take the mean of their covered neighbours, ring by ring
(:func:`pad`), so that bilinear filtering and mipmaps near a chart's border read the chart's own
colours, not the empty background (as Blender's bake margin "Extend" does).

Conventions: an image is ``(H, W, C)`` with row 0 at ``v = 0`` (Blender's ``Image.pixels``
order, bottom-up); texel ``(row, col)`` has its centre at ``u = (col + 0.5) / W``,
``v = (row + 0.5) / H``; its flat index is ``row * W + col``. UVs outside ``[0, 1)`` do not
wrap (a texel is only covered inside the image).
"""

from __future__ import annotations

import numpy as np

__all__ = ["Coverage", "rasterize", "pad", "MAX_CANDIDATES"]

#: Texel candidates (bounding-box texels of the triangles) tested per chunk.
MAX_CANDIDATES = 1 << 22
#: Barycentric slack: a texel centre on a shared edge is inside both triangles (either is right).
_EDGE_SLACK = 1e-9


class Coverage:
    """What :func:`rasterize` found: per covered texel, its flat ``texel`` index ``(K,)`` int64,
    the ``triangle`` ``(K,)`` int64 holding its centre and its barycentric coordinates ``bary``
    ``(K, 3)`` float64 there; ``shape`` ``(H, W)``."""

    def __init__(self, texel, triangle, bary, shape):
        self.texel = texel
        self.triangle = triangle
        self.bary = bary
        self.shape = shape

    @property
    def mask(self) -> np.ndarray:
        """``(H, W)`` bool: the covered texels."""
        mask = np.zeros(self.shape[0] * self.shape[1], dtype=bool)
        mask[self.texel] = True
        return mask.reshape(self.shape)

    def image(self, values: np.ndarray, fill: float = 0.0) -> np.ndarray:
        """An ``(H, W, C)`` float32 image of per-texel ``values`` ``(K, C)`` (``fill`` elsewhere)."""
        values = np.asarray(values)
        out = np.full((self.shape[0] * self.shape[1], values.shape[1]), fill, dtype=np.float32)
        out[self.texel] = values
        return out.reshape(*self.shape, values.shape[1])


def rasterize(uv_triangles, width: int, height: int) -> Coverage:
    """The texels whose centres lie in each UV triangle (see the module docstring).

    Parameters
    ----------
    uv_triangles : (T, 3, 2) array_like
        Each triangle's corners in UV space.
    width, height : int
        The image's size in texels.

    Returns
    -------
    Coverage
        Where triangles overlap (overlapping UV islands), a texel belongs to the first that holds
        it; degenerate and non-finite triangles cover nothing.
    """
    uv = np.asarray(uv_triangles, dtype=np.float64).reshape(-1, 3, 2)
    width, height = int(width), int(height)
    if width <= 0 or height <= 0:
        raise ValueError(f"an image needs a positive size, got {width} x {height}")
    x = uv[..., 0] * width - 0.5  # texel-centre coordinates: centre (col, row) at (col, row)
    y = uv[..., 1] * height - 0.5
    finite = np.isfinite(x).all(axis=1) & np.isfinite(y).all(axis=1)
    ax, ay = x[:, 0], y[:, 0]
    e1x, e1y = x[:, 1] - ax, y[:, 1] - ay
    e2x, e2y = x[:, 2] - ax, y[:, 2] - ay
    det = e1x * e2y - e1y * e2x
    usable = finite & (np.abs(det) > 1e-12)
    safe = np.where(usable, det, 1.0)
    x = np.where(usable[:, None], x, 0.0)
    y = np.where(usable[:, None], y, 0.0)
    x0 = np.clip(np.ceil(x.min(axis=1) - _EDGE_SLACK), 0, width).astype(np.int64)
    x1 = np.clip(np.floor(x.max(axis=1) + _EDGE_SLACK), -1, width - 1).astype(np.int64)
    y0 = np.clip(np.ceil(y.min(axis=1) - _EDGE_SLACK), 0, height).astype(np.int64)
    y1 = np.clip(np.floor(y.max(axis=1) + _EDGE_SLACK), -1, height - 1).astype(np.int64)
    box_w = np.maximum(x1 - x0 + 1, 0)
    counts = np.where(usable, box_w * np.maximum(y1 - y0 + 1, 0), 0)
    texels, triangles, barys = [], [], []
    order = np.flatnonzero(counts)
    ends = np.cumsum(counts[order])
    start = 0
    while start < len(order):
        base = ends[start - 1] if start else 0
        stop = max(start + 1, int(np.searchsorted(ends, base + MAX_CANDIDATES, side="right")))
        chunk = order[start:stop]
        n = counts[chunk]
        tri = np.repeat(chunk, n)
        offset = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
        col = x0[tri] + offset % box_w[tri]
        row = y0[tri] + offset // box_w[tri]
        px, py = col - ax[tri], row - ay[tri]
        b1 = (px * e2y[tri] - py * e2x[tri]) / safe[tri]
        b2 = (e1x[tri] * py - e1y[tri] * px) / safe[tri]
        b0 = 1.0 - b1 - b2
        inside = (b0 >= -_EDGE_SLACK) & (b1 >= -_EDGE_SLACK) & (b2 >= -_EDGE_SLACK)
        texels.append(row[inside] * width + col[inside])
        triangles.append(tri[inside])
        barys.append(np.clip(np.stack([b0[inside], b1[inside], b2[inside]], axis=1), 0.0, 1.0))
        start = stop
    if texels:
        texel, triangle, bary = np.concatenate(texels), np.concatenate(triangles), np.concatenate(barys)
    else:
        texel, triangle, bary = np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3))
    order = np.lexsort((triangle, texel))  # by texel, the first triangle first
    texel, triangle, bary = texel[order], triangle[order], bary[order]
    first = np.ones(len(texel), dtype=bool)
    first[1:] = texel[1:] != texel[:-1]
    bary = bary[first] / np.maximum(bary[first].sum(axis=1, keepdims=True), 1e-300)
    return Coverage(texel[first], triangle[first], bary, (height, width))


def pad(image, mask, texels: int) -> tuple[np.ndarray, np.ndarray]:
    """``image`` ``(H, W, C)`` with each uncovered texel next to the covered ones (``mask``
    ``(H, W)`` bool) set to the mean of its covered 8 neighbours, ``texels`` rings outwards.
    Returns the padded image (float32) and its coverage."""
    out = np.asarray(image, dtype=np.float32).copy()
    covered = np.asarray(mask, dtype=bool).copy()
    height, width = covered.shape
    for _ in range(int(texels)):
        if covered.all():
            break
        total = np.zeros_like(out)
        count = np.zeros(covered.shape, dtype=np.float32)
        values = np.where(covered[..., None], out, 0.0)
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                if dy == 0 and dx == 0:
                    continue
                ys = slice(max(dy, 0), height + min(dy, 0))
                yd = slice(max(-dy, 0), height + min(-dy, 0))
                xs = slice(max(dx, 0), width + min(dx, 0))
                xd = slice(max(-dx, 0), width + min(-dx, 0))
                total[yd, xd] += values[ys, xs]
                count[yd, xd] += covered[ys, xs]
        grow = ~covered & (count > 0)
        if not grow.any():
            break
        out[grow] = total[grow] / count[grow][:, None]
        covered |= grow
    return out, covered
