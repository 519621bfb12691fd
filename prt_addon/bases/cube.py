"""The all-frequency lighting basis: a cube-map grid with 2D Haar wavelets per face (Ng,
Ramamoorthi and Hanrahan, "All-Frequency Shadows Using Non-linear Wavelet Lighting
Approximation", SIGGRAPH 2003), and the bright-light split the all-frequency method relights with.

Cube grid
    6 faces of ``N x N`` texels (``N`` a power of two: 32 by default, 64 as an option). Face
    ``f = 2 a + (0 if positive else 1)`` looks along axis ``a`` (x, y, z); on it a direction is
    ``d[a] = +-1, d[b] = u, d[c] = v`` with ``(b, c)`` the other two axes in increasing order and
    ``u, v`` in ``[-1, 1]``; texel ``(i, j)`` spans ``v`` in row ``i`` and ``u`` in column ``j``.
    Texel solid angles are exact (``atan2(u v, sqrt(1 + u^2 + v^2))`` at the corners).
Projection
    An equirectangular map (Blender's layout, :mod:`prt_addon.sh`) is binned into the grid by
    pixel centre: each texel holds the radiance that integrates to the energy of the pixels whose
    centres fall in it, so energy is conserved exactly for any map, a one-pixel sun included.
    Turning the map about Z turns the pixel centres before binning (:meth:`CubeBasis.project`
    with ``angle``), in the Mapping node's sense.
Haar
    The orthonormal non-standard 2D Haar transform of each face (2 x 2 blocks to one scaling and
    three wavelet coefficients, recursively), so the product of two functions on the grid is
    the dot product of their coefficients. Non-linear approximation keeps the ``K`` terms with
    the largest area-weighted magnitude ``|c| sqrt(texels of its support)`` (Ng 03: choosing by
    magnitude alone is far worse for relighting).
Bright lights
    :func:`bright_lights` takes the brightest part of a map as point lights with exact directions
    and energies (merged per texel), so a sun keeps its true direction as the map turns; the rest
    of the map (the residual) stays smooth enough for spherical harmonics.

Conventions: Z up, directions unit length, radiance linear RGB, energies in radiance x steradian.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

from .. import sh as shmath
from . import register

__all__ = [
    "DEFAULT_SIZE",
    "AXES",
    "face_directions",
    "texel_solid_angles",
    "direction_to_texel",
    "equirect_to_cube",
    "haar_forward",
    "haar_inverse",
    "haar_support",
    "keep_terms",
    "CubeLighting",
    "BrightLights",
    "bright_lights",
    "CubeBasis",
    "BASIS",
]

#: Texels per face side by default (6 x 32 x 32 = 6144 texels).
DEFAULT_SIZE = 32
#: Face axis -> (u axis, v axis) of its texel coordinates.
AXES = {0: (1, 2), 1: (0, 2), 2: (0, 1)}


def _check_size(n: int) -> int:
    n = int(n)
    if n < 1 or n & (n - 1):
        raise ValueError(f"the cube face size must be a power of two, got {n}")
    return n


@functools.lru_cache(maxsize=8)
def _texel_edges(n: int) -> np.ndarray:
    return np.linspace(-1.0, 1.0, n + 1)


def face_directions(n: int = DEFAULT_SIZE) -> np.ndarray:
    """Unit directions of every texel centre, ``(6, n, n, 3)`` float64 (see the module docstring)."""
    n = _check_size(n)
    centres = (np.arange(n) + 0.5) / n * 2.0 - 1.0
    v, u = np.meshgrid(centres, centres, indexing="ij")
    out = np.zeros((6, n, n, 3))
    for f in range(6):
        a, sign = f // 2, 1.0 if f % 2 == 0 else -1.0
        b, c = AXES[a]
        out[f, :, :, a] = sign
        out[f, :, :, b] = u
        out[f, :, :, c] = v
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def _corner_integral(u, v):
    return np.arctan2(u * v, np.sqrt(1.0 + u * u + v * v))


def texel_solid_angles(n: int = DEFAULT_SIZE) -> np.ndarray:
    """Exact solid angle of every texel, ``(6, n, n)`` float64; they sum to ``4 pi``."""
    n = _check_size(n)
    e = _texel_edges(n)
    v0, u0 = np.meshgrid(e[:-1], e[:-1], indexing="ij")
    v1, u1 = np.meshgrid(e[1:], e[1:], indexing="ij")
    face = (
        _corner_integral(u1, v1)
        - _corner_integral(u0, v1)
        - _corner_integral(u1, v0)
        + _corner_integral(u0, v0)
    )
    return np.broadcast_to(face, (6, n, n)).copy()


def direction_to_texel(directions, n: int = DEFAULT_SIZE):
    """Face, row and column of the texel containing each direction, and its continuous
    coordinates: ``(face, i, j, x, y)`` with ``x, y`` in texels (``j = floor(x)``).

    Parameters
    ----------
    directions : (..., 3) array_like
        Need not be unit length; must be non-zero.
    """
    n = _check_size(n)
    d = np.asarray(directions, dtype=np.float64)
    absd = np.abs(d)
    a = np.argmax(absd, axis=-1)
    major = np.take_along_axis(d, a[..., None], axis=-1)[..., 0]
    face = 2 * a + (major < 0)
    b = np.where(a == 0, 1, 0)
    c = np.where(a == 2, 1, 2)
    scale = 1.0 / np.abs(major)
    u = np.take_along_axis(d, b[..., None], axis=-1)[..., 0] * scale
    v = np.take_along_axis(d, c[..., None], axis=-1)[..., 0] * scale
    x = (u + 1.0) * 0.5 * n
    y = (v + 1.0) * 0.5 * n
    j = np.clip(np.floor(x).astype(np.int64), 0, n - 1)
    i = np.clip(np.floor(y).astype(np.int64), 0, n - 1)
    return face.astype(np.int64), i, j, x, y


def _pixel_grid(height: int, width: int):
    directions = shmath.equirect_directions(height, width).reshape(-1, 3)
    solid = np.repeat(shmath.equirect_solid_angles(height, width), width)
    return directions, solid


def equirect_to_cube(image, n: int = DEFAULT_SIZE, *, angle: float = 0.0) -> np.ndarray:
    """Bin an equirectangular map into the cube grid, conserving energy exactly.

    Parameters
    ----------
    image : (H, W, C) array_like
        Linear radiance, row 0 at the top (Blender's Environment Texture layout).
    n : int
    angle : float
        Turn the map about Z first, as a Mapping node with this Z rotation does.

    Returns
    -------
    (6, n, n, C) ndarray of float64
        Mean radiance per texel: ``sum over its pixels of L dOmega_pixel / dOmega_texel``.
    """
    img = np.asarray(image, dtype=np.float64)
    if img.ndim == 2:
        img = img[:, :, None]
    height, width, channels = img.shape
    directions, solid = _pixel_grid(height, width)
    if angle:
        # The node looks the map up at Rz(angle) d: the pixel seen at d_p now shows at Rz(-angle) d_p.
        c, s = math.cos(angle), math.sin(angle)
        x, y = directions[:, 0].copy(), directions[:, 1].copy()
        directions = directions.copy()
        directions[:, 0] = c * x + s * y
        directions[:, 1] = -s * x + c * y
    face, i, j, _, _ = direction_to_texel(directions, n)
    flat = (face * n + i) * n + j
    energy = img.reshape(-1, channels) * solid[:, None]
    out = np.stack(
        [np.bincount(flat, weights=energy[:, k], minlength=6 * n * n) for k in range(channels)], axis=-1
    )
    return out.reshape(6, n, n, channels) / texel_solid_angles(n)[..., None]


# ---------------------------------------------------------------------------------------------
# Haar wavelets per face


def haar_forward(faces) -> np.ndarray:
    """Orthonormal non-standard 2D Haar transform of each face: ``(6, n, n, ...)`` in, same out.

    Layout (per face, in place as in Ng 03): at each level the ``m x m`` top-left block holds the
    scaling coefficients, which are split into ``m/2 x m/2`` scaling coefficients (top left) and
    the three wavelet quadrants; ``[0, 0]`` is finally the face's scaling coefficient.
    """
    out = np.array(faces, dtype=np.float64, copy=True)
    n = out.shape[1]
    m = n
    while m > 1:
        block = out[:, :m, :m]
        a, b = block[:, 0::2, 0::2], block[:, 0::2, 1::2]
        c, d = block[:, 1::2, 0::2], block[:, 1::2, 1::2]
        h = m // 2
        new = np.empty_like(block)
        new[:, :h, :h] = (a + b + c + d) * 0.5
        new[:, :h, h:m] = (a - b + c - d) * 0.5
        new[:, h:m, :h] = (a + b - c - d) * 0.5
        new[:, h:m, h:m] = (a - b - c + d) * 0.5
        out[:, :m, :m] = new
        m = h
    return out


def haar_inverse(coefficients) -> np.ndarray:
    """Inverse of :func:`haar_forward`."""
    out = np.array(coefficients, dtype=np.float64, copy=True)
    n = out.shape[1]
    m = 2
    while m <= n:
        h = m // 2
        s, w1 = out[:, :h, :h].copy(), out[:, :h, h:m].copy()
        w2, w3 = out[:, h:m, :h].copy(), out[:, h:m, h:m].copy()
        out[:, 0:m:2, 0:m:2] = (s + w1 + w2 + w3) * 0.5
        out[:, 0:m:2, 1:m:2] = (s - w1 + w2 - w3) * 0.5
        out[:, 1:m:2, 0:m:2] = (s + w1 - w2 - w3) * 0.5
        out[:, 1:m:2, 1:m:2] = (s - w1 - w2 + w3) * 0.5
        m *= 2
    return out


@functools.lru_cache(maxsize=8)
def haar_support(n: int) -> np.ndarray:
    """Texels in the support of each coefficient position of :func:`haar_forward`, ``(n, n)``."""
    n = _check_size(n)
    support = np.empty((n, n))
    support[0, 0] = n * n
    m = n
    while m > 1:
        h = m // 2
        area = (n // h) ** 2  # a coefficient at this level covers (n / h)^2 texels
        support[:h, h:m] = area
        support[h:m, :h] = area
        support[h:m, h:m] = area
        m = h
    return support


def keep_terms(coefficients, k: int) -> np.ndarray:
    """The ``k`` terms of largest area-weighted magnitude kept, the rest zeroed (Ng 03).

    ``coefficients``: ``(6, n, n, C)`` from :func:`haar_forward`; the weight of a term is the norm
    over channels of its coefficients times ``sqrt(support texels)``. Ties at the threshold keep
    the earlier terms (a deterministic order).
    """
    c = np.asarray(coefficients, dtype=np.float64)
    n = c.shape[1]
    k = int(k)
    if k < 0:
        raise ValueError(f"k must be non-negative, got {k}")
    flat = c.reshape(6 * n * n, -1)
    if k >= len(flat):
        return c.copy()
    weight = np.linalg.norm(flat, axis=1) * np.sqrt(np.broadcast_to(haar_support(n), (6, n, n)).ravel())
    order = np.argsort(-weight, kind="stable")
    kept = np.zeros_like(flat)
    kept[order[:k]] = flat[order[:k]]
    return kept.reshape(c.shape)


def terms_for_error(coefficients, error: float) -> int:
    """The fewest terms :func:`keep_terms` keeps for the map's light to be off by at most
    ``error``: ``sum_t |L_t - L_k,t| dOmega_t <= error * sum_t |L_t| dOmega_t`` (a bound on any
    vertex's relit error relative to the whole map's light, visibility times cosine being at most
    1; per channel, the largest). Found by bisection, so ``k`` meets it and ``k - 1`` does not;
    0 for a black map. An error in radiance squared would let a sun's few terms pass while the
    sky, most of the light a surface gets, is dropped."""
    c = np.asarray(coefficients, dtype=np.float64)
    n = c.shape[1]
    solid = texel_solid_angles(n)[..., None]
    texels = haar_inverse(c)
    total = (np.abs(texels) * solid).sum(axis=(0, 1, 2))
    if not (total > 0.0).any():
        return 0
    allowed = max(0.0, float(error)) * total

    def meets(k: int) -> bool:
        off = (np.abs(haar_inverse(keep_terms(c, k)) - texels) * solid).sum(axis=(0, 1, 2))
        return bool((off <= allowed + 1e-12 * total).all())

    lo, hi = 0, 6 * n * n  # lo fails (no terms: all of it off), hi meets (nothing off)
    if meets(lo):
        return 0
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if meets(mid):
            hi = mid
        else:
            lo = mid
    return hi


@dataclasses.dataclass(frozen=True)
class CubeLighting:
    """An environment on the cube grid: ``texels`` ``(6, n, n, 3)`` mean radiance per texel."""

    texels: np.ndarray

    @property
    def size(self) -> int:
        return self.texels.shape[1]

    def energy(self) -> np.ndarray:
        """Per texel ``radiance x solid angle``, ``(6, n, n, 3)``."""
        return self.texels * texel_solid_angles(self.size)[..., None]

    def approximated(self, k: int | None = None, *, error: float | None = None) -> CubeLighting:
        """The ``k``-term non-linear Haar approximation (:func:`keep_terms`), or with the fewest
        terms for a relative error of at most ``error`` (:func:`terms_for_error`)."""
        coefficients = haar_forward(self.texels)
        if k is None:
            k = terms_for_error(coefficients, 0.0 if error is None else error)
        return CubeLighting(haar_inverse(keep_terms(coefficients, k)))


# ---------------------------------------------------------------------------------------------
# Bright lights: the split the all-frequency method relights with


@dataclasses.dataclass(frozen=True)
class BrightLights:
    """Point lights taken from an environment, and what they took from it.

    Attributes
    ----------
    directions : (M, 3) ndarray of float64
        Energy-weighted mean direction of each light (unit), at rotation 0.
    energy : (M, 3) ndarray of float64
        Radiance x solid angle of each light (linear RGB).
    share : float
        The lights' share of the map's total energy (luminance).
    spread : (M,) ndarray of float64
        Each light's angular size: the energy-weighted RMS angle (radians) of its pixels from its
        direction, each pixel's own extent included (a disc of angular radius ``r`` has
        ``r / sqrt 2``); the soft edge of its per-pixel shadows (:mod:`prt_addon.shadowmap`).
    """

    directions: np.ndarray
    energy: np.ndarray
    share: float
    spread: np.ndarray | None = None

    def rotated(self, angle: float) -> np.ndarray:
        """Directions turned about Z in the Mapping node's sense (the map turns by ``angle``)."""
        c, s = math.cos(angle), math.sin(angle)
        d = self.directions
        return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]], axis=1)


#: Rec.709 luminance weights.
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])


#: A texel becomes a light only with at least this share of the brightest light's energy (the
#: rest of a sun's halo stays in the residual, where SH carries it well and costs nothing).
LIGHT_FLOOR = 0.02


def bright_lights(
    image, count: int, *, n: int = DEFAULT_SIZE, light_floor: float = LIGHT_FLOOR
) -> tuple[BrightLights, np.ndarray]:
    """The brightest part of a map as at most ``count`` point lights, and the map without it.

    Pixels are merged per cube texel (energy-weighted mean direction); the ``count`` texels of
    largest energy, down to ``light_floor`` times the largest, become lights, each taking only the
    radiance of its pixels above the surrounding sky level (the median luminance of the map's
    pixels times 4, so a light never takes the sky under a sun), which is removed from the
    residual map.

    Parameters
    ----------
    image : (H, W, 3) array_like
        Equirectangular linear radiance, row 0 at the top.
    count : int
        Lights at most (0: none).

    Returns
    -------
    lights : BrightLights
    residual : (H, W, 3) ndarray of float64
        The map minus the lights (non-negative).
    """
    img = np.asarray(image, dtype=np.float64)
    height, width = img.shape[:2]
    directions, solid = _pixel_grid(height, width)
    flat = img.reshape(-1, 3)
    lum = flat @ LUMINANCE
    total = float((lum * solid).sum())
    sky = 4.0 * float(np.median(lum))
    above = np.flatnonzero(lum > sky)  # only these pixels have light above the sky level
    excess = np.clip(1.0 - sky / lum[above], 0.0, 1.0)[:, None] * flat[above]
    weight = (excess @ LUMINANCE) * solid[above]
    face, i, j, _, _ = direction_to_texel(directions[above], n)
    texel = (face * n + i) * n + j
    per_texel = np.bincount(texel, weights=weight, minlength=6 * n * n)
    chosen = np.argsort(-per_texel, kind="stable")[: max(0, int(count))]
    chosen = chosen[
        per_texel[chosen] > max(0.0, float(light_floor)) * (per_texel[chosen[0]] if len(chosen) else 0.0)
    ]
    residual = flat.copy()
    light_dirs, light_energy, spread = [], [], []
    for t in chosen:
        members = np.flatnonzero(texel == t)  # into `above`
        pixels = above[members]
        mean = (directions[pixels] * weight[members, None]).sum(axis=0)
        mean /= np.linalg.norm(mean)
        light_dirs.append(mean)
        light_energy.append((excess[members] * solid[pixels, None]).sum(axis=0))
        residual[pixels] -= excess[members]
        # RMS angle from the mean; a pixel of solid angle w adds w / 6 (a square of side sqrt w)
        angle = np.arccos(np.clip(directions[pixels] @ mean, -1.0, 1.0))
        share = weight[members] / weight[members].sum()
        spread.append(math.sqrt(float(share @ (angle**2 + solid[pixels] / 6.0))))
    lights = BrightLights(
        np.array(light_dirs).reshape(-1, 3),
        np.array(light_energy).reshape(-1, 3),
        float(sum(e @ LUMINANCE for e in light_energy) / total) if total > 0 else 0.0,
        np.array(spread, dtype=np.float64),
    )
    return lights, np.maximum(residual, 0.0).reshape(img.shape)


class CubeBasis:
    """The cube-map grid with Haar wavelets (the "order" is the face size ``n``)."""

    name = "CUBE"
    label = "Cube map with Haar wavelets"

    def project(self, image, order: int = DEFAULT_SIZE, *, angle: float = 0.0) -> CubeLighting:
        return CubeLighting(equirect_to_cube(image, order, angle=angle))

    def uniform(self, order: int = DEFAULT_SIZE, radiance: float = 1.0) -> CubeLighting:
        n = _check_size(order)
        return CubeLighting(np.full((6, n, n, 3), float(radiance)))

    def choose_order(self, image, target: float, *, search: int = 64):
        raise NotImplementedError("the cube grid's size is a setting (32 or 64), not chosen from the map")


BASIS = register(CubeBasis())
