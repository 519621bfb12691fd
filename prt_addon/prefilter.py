"""The environment prefiltered by the GGX lobe, per roughness: sharp reflections as lookups.

A glossy surface sharper than spherical harmonics hold reflects the World's light through a
lobe a few degrees wide or less. Its radiance is taken as the split sum of Karis ("Real Shading
in Unreal Engine 4", SIGGRAPH 2013 course): the lobe's directional albedo ``E(mu_o)`` (Fresnel
and compensation included, :class:`prt_addon.principled.LobeTable`) times the environment
prefiltered by the GGX distribution about the reflection vector ``R``, with the normal and the
view both along ``R``:

    PF(R, r) = integral L(w) D(h) (w . R) dw / integral D(h) (w . R) dw,    h = (w + R) / |w + R|

over ``w . R > 0`` (the reflected lobe's density is ``D(h) (h . R) / (4 (w . h)) = D(h) / 4``
there). Green, Kautz, Matusik and Durand ("View-Dependent Precomputed Light Transport Using
Nonlinear Gaussian Function Approximations", I3D 2006) evaluate view-dependent transfer the same
way, as lookups in a prefiltered environment; turning the HDRI turns the lookup direction.

Levels: :data:`ROUGHNESS_LEVELS`, each an equirectangular image whose texels are about the
lobe's width (:func:`level_width`), level 0 the environment itself (a mirror). Each level is a
deterministic quadrature over the half vector (a spiral even in GGX's measure) reading
a box-filtered pyramid of the source at the sample's footprint (filtered importance sampling,
Krivanek and Colbert, "Real-time Shading with Filtered Importance Sampling", EGSR 2008), so no
sample aliases a sun; the rough levels, few texels wide, are the exact sum over a source twice
their width. A lookup is bilinear in each level and linear in roughness between the
two levels about it; between the mirror (level 0, no core) and the first blurred level linear in
``alpha^2``, the share of a GGX lobe's weight beyond an angle well outside its core (``alpha^2 /
tan^2(theta / 2)``): that blend has the tails of the lobe between them, where a blend linear in
roughness gave roughness 0.05 half of the roughness-0.1 level (eight times its own tails) and
lost a fifth of a small sun's reflection. Between blurred levels the core matters as much, and
linear in roughness is the closer (5% against 9% toward a sun at 0.45).
:func:`reference` is the slow brute force over every source pixel the tests compare with.

Conventions: the layout of :func:`prt_addon.sh.equirect_directions` (row 0 at +Z, the centre
column along +X); Z up; radiance in the image's units; a rotation ``angle`` turns the light
counter-clockwise about +Z as :func:`prt_addon.sh.rotation_matrix_z` does (the radiance from
``d`` is the unturned image's at ``Rz(-angle) d``).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from . import principled, sh

__all__ = [
    "ROUGHNESS_LEVELS",
    "Prefiltered",
    "level_width",
    "prefilter",
    "lookup",
    "reference",
    "lobe_radius",
]

#: Roughness of each level (level 0: the environment itself, a mirror).
ROUGHNESS_LEVELS = (0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.5, 0.6, 0.7, 0.85, 1.0)
#: Width of level 0 at most (wider environments are box-filtered down to it), and of the others.
MAX_WIDTH = 1024
MAX_BLURRED_WIDTH = 512
#: Levels sharper than this are as wide as the mirror level (a lobe of roughness 0.05 is 0.29
#: degrees about its half weight, under a texel of 1024): a level there, rather than a blend of
#: the mirror and roughness 0.1, keeps the core of a small sun's reflection.
SHARP_LEVELS = 0.1
MIN_WIDTH = 32
#: Half-vector samples of a level's quadrature.
SAMPLES = 48


@dataclasses.dataclass(frozen=True)
class Prefiltered:
    """The levels of one environment: ``levels[k]`` ``(H_k, W_k, 3)`` float32 at roughness
    ``roughness[k]`` (:data:`ROUGHNESS_LEVELS`), ``W_k = 2 H_k``."""

    levels: tuple
    roughness: tuple = ROUGHNESS_LEVELS


def lobe_radius(roughness) -> np.ndarray:
    """The angle (radians) about ``R`` holding half of the prefiltering lobe's ``D``-weight:
    ``2 atan(alpha)`` (the median half vector of GGX is at ``tan theta_h = alpha``; the
    reflected direction turns twice as far)."""
    return 2.0 * np.arctan(principled.alpha(roughness))


def level_width(roughness: float, source_width: int) -> int:
    """Width of a level: a power of two whose texel is about a third of the lobe's half-weight
    radius (at least :data:`MIN_WIDTH`, at most the source's, capped at :data:`MAX_WIDTH` for the
    mirror level and those sharper than :data:`SHARP_LEVELS`, :data:`MAX_BLURRED_WIDTH` for the
    others)."""
    top = max(MIN_WIDTH, min(MAX_WIDTH, 1 << int(math.floor(math.log2(max(int(source_width), 2))))))
    if roughness <= 0.0:
        return top
    want = 3.0 * 2.0 * math.pi / float(lobe_radius(roughness))
    cap = top if roughness < SHARP_LEVELS else MAX_BLURRED_WIDTH
    return int(min(top, cap, max(MIN_WIDTH, 1 << round(math.log2(want)))))


def _box_down(image: np.ndarray) -> np.ndarray:
    """Half the size each way by 2 x 2 box means, each row's pixels weighted by its solid angle
    (equal within a row), so the pyramid keeps each area's mean radiance."""
    h, w = image.shape[:2]
    weight = sh.equirect_solid_angles(h, w)[:, None, None]
    weighted = (image * weight).reshape(h // 2, 2, w // 2, 2, -1).sum(axis=(1, 3))
    total = weight.reshape(h // 2, 2, 1, 1).sum(axis=1) * 2.0
    return (weighted / total).astype(np.float32)


def _resample(image: np.ndarray, width: int) -> np.ndarray:
    """An equirect image at ``width`` (a power of two no wider than it): box means when it halves
    evenly, else bilinear lookups at the new texel centres."""
    image = np.asarray(image, dtype=np.float32)
    while image.shape[1] >= 2 * width and image.shape[0] % 2 == 0 and image.shape[1] == 2 * image.shape[0]:
        image = _box_down(image)
    if image.shape[1] == width and image.shape[0] == width // 2:
        return image
    dirs = sh.equirect_directions(width // 2, width).reshape(-1, 3)
    return _bilinear(image, dirs).reshape(width // 2, width, -1).astype(np.float32)


def _bilinear(image: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Bilinear lookup of ``(N, 3)`` directions in an equirect image (wrapping in azimuth,
    clamped at the poles): ``(N, C)`` float64."""
    u, v = _image_coordinates(directions)
    return _sample(image, u, v).astype(np.float64)


def _image_coordinates(directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each direction's place in any equirect image of this layout, ``u`` (azimuth) and ``v``
    (polar angle) in ``[0, 1]``, float64 (one conversion for every level a sample reads)."""
    d = np.asarray(directions, dtype=np.float64)
    z = np.clip(d[:, 2] / np.maximum(np.linalg.norm(d, axis=1), 1e-300), -1.0, 1.0)
    return (0.5 - np.arctan2(d[:, 1], d[:, 0]) / (2.0 * np.pi)) % 1.0, np.arccos(z) / np.pi


def _sample(image: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The bilinear sample of ``image`` ``(H, W, C)`` at :func:`_image_coordinates`' ``u, v``:
    ``(N, C)`` in the image's dtype, weights in float32 (a texel's position to 1e-7 of it)."""
    h, w = image.shape[:2]
    x = (u * w - 0.5) % w
    y = np.clip(v * h - 0.5, 0.0, h - 1.0)
    x0f, y0f = np.floor(x), np.floor(y)
    tx, ty = (x - x0f).astype(np.float32)[:, None], (y - y0f).astype(np.float32)[:, None]
    x0 = x0f.astype(np.int64) % w
    y0 = y0f.astype(np.int64)
    x1, y1 = (x0 + 1) % w, np.minimum(y0 + 1, h - 1)
    flat = image.reshape(h * w, -1)
    r0, r1 = y0 * w, y1 * w
    out = np.take(flat, r0 + x0, axis=0) * ((1.0 - tx) * (1.0 - ty))
    out += np.take(flat, r0 + x1, axis=0) * (tx * (1.0 - ty))
    out += np.take(flat, r1 + x0, axis=0) * ((1.0 - tx) * ty)
    out += np.take(flat, r1 + x1, axis=0) * (tx * ty)
    return out


def _half_vectors(roughness: float, samples: int = SAMPLES):
    """Half vectors about +Z for GGX at ``roughness`` on a spiral (``u_i = (i + 1/2) / M`` in
    GGX's CDF, the golden angle in azimuth: even in the lobe's measure, a sample near the centre
    too): ``(M, 3)`` and each one's ``D(h) / 4`` (the reflected direction's density with the
    normal and the view along +Z)."""
    m = int(samples)
    a = float(principled.alpha(roughness))
    u = (np.arange(m) + 0.5) / m
    phi = np.arange(m) * (math.pi * (3.0 - math.sqrt(5.0)))
    tan2 = a * a * u / (1.0 - u)
    cos_h = 1.0 / np.sqrt(1.0 + tan2)
    sin_h = np.sqrt(np.maximum(0.0, 1.0 - cos_h * cos_h))
    h = np.stack([sin_h * np.cos(phi), sin_h * np.sin(phi), cos_h], axis=1)
    return h, principled.ggx_d(cos_h, a) / 4.0


def _frames(directions: np.ndarray) -> np.ndarray:
    """``(N, 3, 3)`` orthonormal frames whose third row is each direction."""
    d = directions / np.linalg.norm(directions, axis=1, keepdims=True)
    helper = np.where(np.abs(d[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    t = np.cross(helper, d)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    return np.stack([t, np.cross(d, t), d], axis=1)


def _level(pyramid: list, roughness: float, width: int, samples=SAMPLES) -> np.ndarray:
    height = width // 2
    dirs = sh.equirect_directions(height, width).reshape(-1, 3)
    frames = _frames(dirs)
    h, density = _half_vectors(roughness, samples)
    top_h, top_w = pyramid[0].shape[:2]
    texel = 2.0 * math.pi * math.pi / (top_h * top_w)  # a source texel's solid angle at the equator
    total = np.zeros((len(dirs), pyramid[0].shape[2]))
    weight = np.zeros(len(dirs))
    for hk, dk in zip(h, density, strict=True):
        world_h = np.einsum("k,nkj->nj", hk, frames)  # the half vector about each direction
        cos_vh = hk[2]
        w = 2.0 * cos_vh * world_h - dirs  # the reflected direction
        cos_wr = 2.0 * cos_vh * cos_vh - 1.0
        if cos_wr <= 0.0:
            continue
        footprint = 1.0 / (len(h) * max(float(dk), 1e-300))  # the sample's share of the sphere
        lod = min(len(pyramid) - 1.0, max(0.0, 0.5 * math.log2(max(footprint / texel, 1.0))))
        lo = int(math.floor(lod))
        hi = min(lo + 1, len(pyramid) - 1)
        t = lod - lo
        u, v = _image_coordinates(w)
        value = _sample(pyramid[lo], u, v) * (1.0 - t) + (_sample(pyramid[hi], u, v) * t if t > 0.0 else 0.0)
        total += cos_wr * value
        weight += cos_wr
    return (total / np.maximum(weight, 1e-300)[:, None]).reshape(height, width, -1).astype(np.float32)


#: Levels at most this wide are summed exactly over a source this many times wider (every
#: pixel, as :func:`reference`); sharper, wider levels by the half-vector quadrature.
EXACT_WIDTH = 64
EXACT_SOURCE = 2


def _exact_level(source: np.ndarray, roughness: float, width: int, chunk: int = 256) -> np.ndarray:
    """A level as the exact sum over every pixel of ``source`` (:func:`reference` for each
    texel centre), ``(width / 2, width, 3)`` float32."""
    h, w = source.shape[:2]
    src = sh.equirect_directions(h, w).reshape(-1, 3)
    solid = np.repeat(sh.equirect_solid_angles(h, w), w)
    light = source.reshape(-1, source.shape[2]).astype(np.float64)
    dirs = sh.equirect_directions(width // 2, width).reshape(-1, 3)
    a = float(principled.alpha(roughness))
    out = np.empty((len(dirs), light.shape[1]))
    for start in range(0, len(dirs), chunk):
        d = dirs[start : start + chunk]
        cos_wr = d @ src.T  # (c, S)
        cos_h = np.sqrt(np.clip(0.5 * (1.0 + cos_wr), 0.0, 1.0))  # h = (w + d) / |w + d|
        weight = np.where(cos_wr > 0.0, principled.ggx_d(cos_h, a) * cos_wr, 0.0) * solid
        out[start : start + chunk] = (weight @ light) / weight.sum(axis=1, keepdims=True)
    return out.reshape(width // 2, width, -1).astype(np.float32)


#: A level sharper than :data:`SHARP_LEVELS` is summed exactly over the source rows within this
#: many half-weight radii of each texel's (every pixel of them, as :func:`reference`), the lobe's
#: weight beyond them (1.8% at roughness 0.05) spread as the window's: a quadrature of 48 half
#: vectors about a lobe under a texel wide aliased a small sun by 24%.
WINDOW = 6.0


def _windowed_level(source: np.ndarray, roughness: float) -> np.ndarray:
    """A sharp level on the grid of ``source`` ``(H, 2H, C)``: for each texel the sum over the
    pixels of the rows within :data:`WINDOW` half-weight radii (all their columns) of ``D(h) (w .
    R) dOmega`` times the light, over the same sum of weights. A row's weights are the same for
    every column of it (the map turns about Z), so each output row is a circular correlation
    along the azimuth, by FFT. ``(H, 2H, C)`` float32."""
    h, w = source.shape[:2]
    a = float(principled.alpha(roughness))
    reach = max(1, math.ceil(WINDOW * float(lobe_radius(roughness)) / (math.pi / h)))
    dirs = sh.equirect_directions(h, w)  # (H, W, 3)
    solid = sh.equirect_solid_angles(h, w)
    spectra = np.fft.rfft(source.astype(np.float64), axis=1)  # (H, W/2 + 1, C)
    out = np.empty(source.shape, dtype=np.float32)
    for i in range(h):
        rows = np.arange(max(0, i - reach), min(h, i + reach + 1))
        d = dirs[i, 0]
        cos_wr = dirs[rows] @ d  # (R, W): the source pixels about column 0
        cos_h = np.sqrt(np.clip(0.5 * (1.0 + cos_wr), 0.0, 1.0))
        weight = np.where(cos_wr > 0.0, principled.ggx_d(cos_h, a) * cos_wr, 0.0) * solid[rows, None]
        # out(j) = sum_c weight(c) src(j + c): a correlation, conj(K) S in the spectrum
        total = np.einsum("rk,rkc->kc", np.conj(np.fft.rfft(weight, axis=1)), spectra[rows])
        out[i] = np.fft.irfft(total, n=w, axis=0) / weight.sum()
    return np.maximum(out, 0.0)


def prefilter(image, *, samples=SAMPLES) -> Prefiltered:
    """The prefiltered levels of an equirect environment ``(H, W, 3)`` (finite, non-negative:
    :func:`prt_addon.envmap.sanitize` first; resampled to ``W = 2 H`` when it is not)."""
    image = np.asarray(image, dtype=np.float32)
    if image.ndim != 3 or image.shape[2] < 3 or min(image.shape[:2]) < 2:
        raise ValueError(f"an equirect image (H, W, 3) is needed, got shape {image.shape}")
    if not np.isfinite(image).all() or (image < 0).any():
        raise ValueError("the environment has non-finite or negative values; sanitize it first")
    image = image[:, :, :3]
    top = level_width(0.0, image.shape[1])
    base = _resample(image, top)
    pyramid = [base]
    while pyramid[-1].shape[1] > 8:
        pyramid.append(_box_down(pyramid[-1]))
    levels = [base]
    for r in ROUGHNESS_LEVELS[1:]:
        width = level_width(r, image.shape[1])
        if r < SHARP_LEVELS and width == top:
            levels.append(_windowed_level(base, r))
        elif width <= EXACT_WIDTH:
            source = next(p for p in reversed(pyramid) if p.shape[1] >= min(EXACT_SOURCE * width, top))
            levels.append(_exact_level(source, r, width))
        else:  # a narrower level has fewer texels for the same work: more samples each
            levels.append(_level(pyramid, r, width, samples * max(1, MAX_BLURRED_WIDTH // width)))
    return Prefiltered(tuple(levels), ROUGHNESS_LEVELS)


def _turned(directions, angle: float) -> np.ndarray:
    d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    if angle == 0.0:
        return d
    c, s = math.cos(angle), math.sin(angle)
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]], axis=1)


def lookup(prefiltered: Prefiltered, directions, roughness, angle: float = 0.0) -> np.ndarray:
    """``PF(R, r)`` at directions ``(N, 3)`` and roughness (scalar or ``(N,)``, clamped to
    [0, 1]) under the light turned by ``angle``: ``(N, 3)`` float64 (bilinear in each level,
    linear in roughness between the two levels about it, in ``alpha^2`` between the mirror and the
    first blurred level)."""
    d = _turned(directions, float(angle))
    r = np.clip(np.broadcast_to(np.asarray(roughness, dtype=np.float64), (len(d),)), 0.0, 1.0)
    grid = np.asarray(prefiltered.roughness, dtype=np.float64)
    upper = np.clip(np.searchsorted(grid, r, side="right"), 1, len(grid) - 1)
    lower = upper - 1
    t = np.clip((r - grid[lower]) / (grid[upper] - grid[lower]), 0.0, 1.0)
    a2, lo2, hi2 = (principled.alpha(x) ** 2 for x in (r, grid[lower], grid[upper]))
    t = np.where(lower == 0, np.clip((a2 - lo2) / (hi2 - lo2), 0.0, 1.0), t)  # from the mirror: by the tails
    out = np.zeros((len(d), 3))
    for k, level in enumerate(prefiltered.levels):
        weight = np.where(lower == k, 1.0 - t, 0.0) + np.where(upper == k, t, 0.0)
        pick = weight > 0.0
        if pick.any():
            out[pick] += weight[pick, None] * _bilinear(level, d[pick])[:, :3]
    return out


def reference(image, direction, roughness: float, angle: float = 0.0) -> np.ndarray:
    """The slow brute force: ``PF(R, r)`` over every pixel of ``image`` (piecewise constant,
    each pixel's centre and exact solid angle), ``(3,)`` float64."""
    image = np.asarray(image, dtype=np.float64)
    h, w = image.shape[:2]
    dirs = sh.equirect_directions(h, w).reshape(-1, 3)
    solid = np.repeat(sh.equirect_solid_angles(h, w), w)
    d = _turned(direction, -float(angle))[0]  # the direction in the unturned image
    d = d / np.linalg.norm(d)
    cos_wr = dirs @ d
    half = dirs + d
    half /= np.maximum(np.linalg.norm(half, axis=1, keepdims=True), 1e-300)
    a = float(principled.alpha(roughness))
    weight = np.where(cos_wr > 0.0, principled.ggx_d(half @ d, a) * cos_wr, 0.0) * solid
    return (weight[:, None] * image.reshape(-1, image.shape[2])[:, :3]).sum(axis=0) / weight.sum()
