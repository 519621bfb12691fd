"""The Principled BSDF's specular layer: Fresnel, GGX albedo, lobes; drawn over diffuse too.

Glossy PRT (Sloan, Kautz and Snyder 2002, section 6) relights a glossy vertex from its
*transferred incident radiance* ``L_T`` (SH, what reaches the vertex after self-shadowing) by
convolving it with the BRDF's lobe about the reflection vector ``R``. This module supplies that
lobe for Blender's Principled BSDF:

- the microfacet model: GGX distribution (alpha = roughness squared), height-correlated Smith
  masking-shadowing (Heitz, "Understanding the Masking-Shadowing Function in Microfacet-Based
  BRDFs", JCGT 2014), Blender's energy compensation of multiple scattering by albedo scaling
  (Turquin, "Practical multiple scattering compensation for microfacet models", 2019) with the
  multiply scattered light's Fresnel colour of Kulla and Conty ("Revisiting Physically Based
  Shading at Imageworks", SIGGRAPH 2017 course, appendix), as Cycles scales its GGX closures;
- the Fresnel terms as Blender defines them: the dielectric layer's exact Fresnel with ``F0`` set
  by IOR and Specular IOR Level (``F0 = F0(IOR) * 2 * level``) and tinted by Specular Tint; the
  metal's F82-tint model (Hoffman, "Generalization of Adobe's Fresnel model", 2023) with Base
  Color as ``F0`` and Specular Tint as the tint at ``cos = 1/7``;
- per view angle, the lobe's directional albedo ``E(mu_o)`` (RGB, Fresnel and compensation
  included) and the lobe itself, per channel, projected on SH in the local frame and written as
  zonal harmonics about fixed local directions (:class:`LobeTable`), so that the specular
  radiance is the lobe's world SH vector dotted with ``L_T`` (exact to the band limit);
- for choosing the band limit, the lobe's zonal band weights about ``R`` at normal view,
  ``Lambda_l = integral f cos P_l(w . R) dw / integral f cos dw`` (:func:`band_limit`);
- the layering of the dielectric specular over the diffuse base: the base is weighted by
  ``1 - max_rgb E_dielectric(mu_o)``;
- for diffuse transfer drawn with per-pixel lights, that layer per view cosine
  (:func:`layer_table`) and its response to a distant point light (:func:`point_specular`), which
  the PRT shader evaluates per pixel (``gpu_shaders/prt_layer.glsl``).

Every integral is a deterministic quadrature over the half vector (``u`` in GGX's CDF, ``phi``
uniform); :func:`specular_reference` is the slow brute force the tests compare the lobe with.

Conventions: directions are unit vectors in the vertex's frame with the normal at +Z where a
function says "local"; radiance in linear scene units; RGB on the last axis.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

__all__ = [
    "Principled",
    "MU_GRID",
    "alpha",
    "ggx_d",
    "smith_lambda",
    "fresnel_dielectric",
    "f0_from_ior",
    "ior_from_f0",
    "schlick",
    "f82_tint",
    "LobeTable",
    "lobe_table",
    "row_lobe_table",
    "lookup_direction",
    "single_scatter",
    "specular_reference",
    "band_limit",
    "lobe_directions",
    "LOBE_CONDITION",
    "min_roughness",
    "CLAMP_LOSS",
    "band_power",
    "layer_table",
    "layer_block",
    "point_specular",
    "bounce_albedo",
    "bounce_parts",
]

#: Roughness below which the lobe is clamped (GGX with alpha = 0 is a mirror).
MIN_ROUGHNESS = 0.02
#: Rec. 709 luminance of linear RGB (the lobe's mean direction is weighted by it).
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])
#: View cosines of the tables (denser towards grazing, where the lobe changes fastest).
MU_GRID = np.sin(np.linspace(0.02, 1.0, 24) * (np.pi / 2)).astype(np.float64)


@dataclasses.dataclass(frozen=True)
class Principled:
    """The inputs of a Principled BSDF that glossy transfer models (one material slot).

    Attributes
    ----------
    base_color : tuple of 3 float
        Linear RGB; the diffuse albedo of the dielectric and ``F0`` of the metal.
    metallic, roughness : float
        In [0, 1]; roughness is perceptual (``alpha = roughness ** 2``).
    ior : float
        Index of refraction of the dielectric layer (1 or less: no specular reflection).
    specular_ior_level : float
        0.5 keeps ``F0(ior)``; 0 removes the dielectric's reflection; 1 doubles ``F0``.
    specular_tint : tuple of 3 float
        Tint of the dielectric's ``F0``; the metal's F82 tint.
    """

    base_color: tuple = (0.8, 0.8, 0.8)
    metallic: float = 0.0
    roughness: float = 0.5
    ior: float = 1.5
    specular_ior_level: float = 0.5
    specular_tint: tuple = (1.0, 1.0, 1.0)

    def __post_init__(self):
        for field in ("base_color", "specular_tint"):
            value = tuple(float(c) for c in getattr(self, field))
            if len(value) != 3 or not all(math.isfinite(c) for c in value):
                raise ValueError(f"{field} must be 3 finite numbers, got {getattr(self, field)!r}")
            object.__setattr__(self, field, tuple(min(max(c, 0.0), 1.0) for c in value))
        for field, low, high in (
            ("metallic", 0.0, 1.0),
            ("roughness", 0.0, 1.0),
            ("ior", 0.0, 1e3),
            ("specular_ior_level", 0.0, 1e3),
        ):
            value = float(getattr(self, field))
            if not math.isfinite(value):
                raise ValueError(f"{field} must be finite, got {value!r}")
            object.__setattr__(self, field, min(max(value, low), high))

    @classmethod
    def from_row(cls, row) -> Principled:
        """A material row: Base Color (3), Metallic, Roughness, IOR, Specular IOR Level, Specular
        Tint (3), as the glossy method stores them."""
        r = [float(x) for x in row]
        if len(r) != 10:
            raise ValueError(f"a material row has 10 numbers, got {len(r)}")
        return cls(tuple(r[0:3]), r[3], r[4], r[5], r[6], tuple(r[7:10]))

    @property
    def dielectric_f0(self) -> float:
        """The dielectric's ``F0`` after Specular IOR Level (before the tint), clamped to 1."""
        if self.ior <= 1.0:
            return 0.0
        return min(f0_from_ior(self.ior) * 2.0 * self.specular_ior_level, 1.0)


def alpha(roughness) -> np.ndarray:
    """GGX alpha from Blender's roughness (squared, clamped at :data:`MIN_ROUGHNESS`)."""
    r = np.maximum(np.asarray(roughness, dtype=np.float64), MIN_ROUGHNESS)
    return r * r


def ggx_d(cos_h, a) -> np.ndarray:
    """GGX normal distribution ``D(h)`` (per steradian of half vectors; ``integral D cos = 1``)."""
    c2 = np.asarray(cos_h, dtype=np.float64) ** 2
    a2 = np.asarray(a, dtype=np.float64) ** 2
    return a2 / (np.pi * (c2 * (a2 - 1.0) + 1.0) ** 2)


def smith_lambda(cos_t, a) -> np.ndarray:
    """Smith's ``Lambda`` of GGX: ``(sqrt(1 + a^2 tan^2) - 1) / 2`` (0 at normal incidence)."""
    c = np.clip(np.asarray(cos_t, dtype=np.float64), 1e-9, 1.0)
    tan2 = (1.0 - c * c) / (c * c)
    return 0.5 * (np.sqrt(1.0 + np.asarray(a, dtype=np.float64) ** 2 * tan2) - 1.0)


def fresnel_dielectric(cos_i, eta) -> np.ndarray:
    """Unpolarized Fresnel reflectance of a dielectric boundary (relative IOR ``eta`` > 0).

    1 beyond total internal reflection (``eta < 1`` at grazing angles); 0 for ``eta = 1``.
    """
    c = np.clip(np.abs(np.asarray(cos_i, dtype=np.float64)), 0.0, 1.0)
    eta = np.asarray(eta, dtype=np.float64)
    g2 = eta * eta - 1.0 + c * c
    tir = g2 < 0.0
    g = np.sqrt(np.maximum(g2, 0.0))
    a = (g - c) / np.maximum(g + c, 1e-300)
    b = (c * (g + c) - 1.0) / np.maximum(c * (g - c) + 1.0, 1e-300)
    f = 0.5 * a * a * (1.0 + b * b)
    return np.where(tir, 1.0, np.clip(f, 0.0, 1.0))


def f0_from_ior(eta) -> np.ndarray:
    """``((eta - 1) / (eta + 1))^2``."""
    eta = np.asarray(eta, dtype=np.float64)
    return ((eta - 1.0) / (eta + 1.0)) ** 2


def ior_from_f0(f0) -> np.ndarray:
    """The IOR whose normal-incidence reflectance is ``f0`` (in [0, 1))."""
    s = np.sqrt(np.clip(np.asarray(f0, dtype=np.float64), 0.0, 1.0 - 1e-9))
    return (1.0 + s) / (1.0 - s)


def schlick(f0, cos_i) -> np.ndarray:
    """Schlick's ``F0 + (1 - F0)(1 - cos)^5`` (broadcasting)."""
    c = np.clip(np.asarray(cos_i, dtype=np.float64), 0.0, 1.0)
    return f0 + (1.0 - np.asarray(f0, dtype=np.float64)) * (1.0 - c) ** 5


def f82_tint(f0, tint, cos_i) -> np.ndarray:
    """The F82-tint metal Fresnel: Schlick minus ``a cos (1 - cos)^6``, with ``a`` such that the
    reflectance at ``cos = 1/7`` is ``tint`` times Schlick's there (``F(1) = F0``).

    ``f0``, ``tint``: (..., 3); ``cos_i`` broadcasts against them.
    """
    f0 = np.asarray(f0, dtype=np.float64)
    tint = np.asarray(tint, dtype=np.float64)
    mu_bar = 1.0 / 7.0
    a = schlick(f0, mu_bar) * (1.0 - tint) / (mu_bar * (1.0 - mu_bar) ** 6)
    c = np.clip(np.asarray(cos_i, dtype=np.float64), 0.0, 1.0)
    return np.clip(schlick(f0, c) - a * c * (1.0 - c) ** 6, 0.0, 1.0)


def _fresnel(material: Principled, cos_vh) -> np.ndarray:
    """``(dielectric, metal)`` Fresnel reflectance, each ``cos_vh.shape + (3,)``."""
    c = np.asarray(cos_vh, dtype=np.float64)[..., None]
    tint = np.asarray(material.specular_tint)
    f0 = material.dielectric_f0
    if f0 <= 0.0:
        dielectric = np.zeros(c.shape[:-1] + (3,))
    else:
        eta = float(ior_from_f0(f0))
        s = (fresnel_dielectric(c, eta) - f0) / max(1.0 - f0, 1e-12)  # the real curve, 0 to 1
        f0t = f0 * tint
        dielectric = f0t + (1.0 - f0t) * np.clip(s, 0.0, 1.0)
    metal = f82_tint(np.asarray(material.base_color), tint, c)
    return dielectric, metal


def _multiple_fresnel(f_avg, e_avg: float) -> np.ndarray:
    """The Fresnel colour of the multiply scattered light (Kulla and Conty 2017, appendix, with
    one ``F_avg`` taken out as Blender does: it scales a single-scatter lobe that already holds
    one bounce of Fresnel): ``F_ms = F_avg E_avg / (1 - F_avg (1 - E_avg))``. 1 for a white
    Fresnel; below ``F_avg`` for a coloured one, which each further bounce saturates."""
    f = np.asarray(f_avg, dtype=np.float64)
    return f * e_avg / np.maximum(1.0 - f * (1.0 - e_avg), 1e-12)


@functools.lru_cache(maxsize=64)
def albedo_average(roughness: float) -> float:
    """``E_avg = 2 integral E_ss(mu) mu dmu`` of the single-scatter lobe with ``F = 1``
    (Gauss-Legendre, 24 nodes in ``mu``)."""
    x, w = np.polynomial.legendre.leggauss(24)
    mu = 0.5 * (x + 1.0)
    a = float(alpha(roughness))
    e = np.array([_lobe_samples(float(m), a, 96, 48)[2].sum() for m in mu])
    return float(np.clip((0.5 * w * e * mu).sum() * 2.0, 0.0, 1.0))


def _fresnel_averages(material: Principled) -> tuple[np.ndarray, np.ndarray]:
    """Hemispherical averages ``2 integral F(mu) mu dmu`` of the dielectric and metal Fresnel
    terms (RGB each; midpoint rule, 256 nodes): the ``F_avg`` of the compensation."""
    mu = (np.arange(256) + 0.5) / 256
    f_d, f_m = _fresnel(material, mu)
    return 2.0 * (f_d * mu[:, None]).mean(axis=0), 2.0 * (f_m * mu[:, None]).mean(axis=0)


# ---------------------------------------------------------------------------------------------
# Quadrature over the half vector


@functools.lru_cache(maxsize=8)
def _half_vector_nodes(n_u: int, n_phi: int):
    """Midpoint nodes ``(u, phi)`` of the unit square, flattened (``u`` is GGX's CDF in
    ``tan^2``: ``tan^2 theta_h = a^2 u / (1 - u)``, whose density is ``D cos theta_h``)."""
    u = (np.arange(n_u) + 0.5) / n_u
    phi = (np.arange(n_phi) + 0.5) / n_phi * 2.0 * np.pi
    uu, pp = np.meshgrid(u, phi, indexing="ij")
    return uu.ravel(), pp.ravel()


def _lobe_samples(mu_o: float, a: float, n_u: int = 192, n_phi: int = 96):
    """Half-vector quadrature of the single-scatter lobe seen from ``mu_o`` (local frame, the
    view in the XZ plane): incident directions ``(N, 3)``, ``cos(v, h)`` and weights ``w`` with
    ``integral f cos dw ~= sum w * F(cos_vh)`` (``w`` holds ``G2 (v . h) / (mu_o cos theta_h)``
    times the node's share; 0 where the incident direction is below the horizon)."""
    u, phi = _half_vector_nodes(n_u, n_phi)
    tan2 = a * a * u / (1.0 - u)
    cos_h = 1.0 / np.sqrt(1.0 + tan2)
    sin_h = np.sqrt(np.maximum(0.0, 1.0 - cos_h * cos_h))
    h = np.stack([sin_h * np.cos(phi), sin_h * np.sin(phi), cos_h], axis=1)
    v = np.array([math.sqrt(max(0.0, 1.0 - mu_o * mu_o)), 0.0, mu_o])
    vh = h @ v
    wi = 2.0 * vh[:, None] * h - v
    mu_i = wi[:, 2]
    ok = (vh > 0.0) & (mu_i > 0.0)
    g2 = 1.0 / (1.0 + smith_lambda(mu_i, a) + smith_lambda(mu_o, a))
    w = np.where(ok, g2 * vh / (mu_o * cos_h), 0.0) / len(u)
    return wi, np.clip(vh, 0.0, 1.0), w


def _legendre(x: np.ndarray, lmax: int) -> np.ndarray:
    """``P_0..P_lmax`` at ``x``: ``(lmax + 1, N)`` by Bonnet's recurrence."""
    p = np.empty((lmax + 1,) + x.shape)
    p[0] = 1.0
    if lmax >= 1:
        p[1] = x
    for l in range(2, lmax + 1):
        p[l] = ((2 * l - 1) * x * p[l - 1] - (l - 1) * p[l - 2]) / l
    return p


def single_scatter(mu_o, roughness) -> float:
    """Directional albedo of the single-scatter GGX lobe with ``F = 1`` (``E_ss``)."""
    _, _, w = _lobe_samples(float(mu_o), float(alpha(roughness)))
    return float(w.sum())


@functools.lru_cache(maxsize=64)
def _normal_view_bands(roughness: float, lmax: int) -> np.ndarray:
    """The lobe's zonal band weights ``Lambda_l`` about the normal at normal view (where it is
    symmetric about it), normalized so that ``Lambda_0 = 1``: ``(lmax + 1,)``."""
    wi, _, w = _lobe_samples(1.0, float(alpha(roughness)))
    return _legendre(wi[:, 2], lmax) @ w / max(float(w.sum()), 1e-300)


def _hemisphere_zonal(lmax: int) -> np.ndarray:
    """Legendre coefficients ``H_l`` of the upper hemisphere's indicator ``[cos theta > 0] =
    sum_l H_l P_l(cos theta)``: ``H_l = (2l + 1) / 2 * integral_0^1 P_l``, with
    ``integral_0^1 P_l = (P_{l-1}(0) - P_{l+1}(0)) / (2l + 1)`` for ``l >= 1``."""
    p0 = _legendre(np.zeros(1), lmax + 1)[:, 0]
    out = np.empty(lmax + 1)
    out[0] = 0.5
    for l in range(1, lmax + 1):
        out[l] = 0.5 * (p0[l - 1] - p0[l + 1])
    return out


#: The largest condition number a band's fit may have on :func:`lobe_directions` (float32 keeps
#: about 1e-7 times it).
LOBE_CONDITION = 30.0


def _fibonacci_sphere(k: int) -> np.ndarray:
    i = np.arange(k) + 0.5
    z = 1.0 - 2.0 * i / k
    phi = math.pi * (1.0 + math.sqrt(5.0)) * i
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


@functools.lru_cache(maxsize=16)
def lobe_directions(lmax: int) -> np.ndarray:
    """The fixed local directions the lobe is written on (:class:`LobeTable`): ``(K, 3)``, the
    smallest Fibonacci set on the sphere (``K >= 2 lmax + 1``, so that each band's zonal
    harmonics about them can span it) on which every band's fit has a condition number of at
    most :data:`LOBE_CONDITION` (13 directions at lmax 6, 17 at 8: each is an SH evaluation
    per vertex in the shader)."""
    from . import sh

    lmax = int(lmax)
    for k in range(2 * lmax + 1, (lmax + 1) ** 2 + 2):
        d = _fibonacci_sphere(k)
        y = sh.evaluate_basis(d, lmax)
        worst = max(
            (float(np.linalg.cond(y[:, l * l : (l + 1) ** 2].T)) for l in range(1, lmax + 1)), default=1.0
        )
        if worst <= LOBE_CONDITION:
            return d
    return _fibonacci_sphere((lmax + 1) ** 2 + 1)


@functools.lru_cache(maxsize=16)
def _zonal_fit(lmax: int) -> list:
    """Per band ``l``: the ``(K, 2l + 1)`` pseudo-inverse of ``A_l[m, k] = 4 pi / (2l + 1)
    y_lm(d_k)``, which takes a lobe's band-``l`` SH coefficients to the weights of the zonal
    harmonics ``P_l(w . d_k)`` summing to it (Funk-Hecke)."""
    from . import sh

    y = sh.evaluate_basis(lobe_directions(lmax), lmax)
    return [
        np.linalg.pinv((4.0 * math.pi / (2 * l + 1)) * y[:, l * l : (l + 1) ** 2].T) for l in range(lmax + 1)
    ]


@dataclasses.dataclass
class LobeTable:
    """One material's specular lobe by view cosine (:data:`MU_GRID`).

    The lobe (BRDF times cosine, Fresnel and multiple-scattering compensation included, per
    colour channel) is projected on SH in the vertex's local frame (normal +Z, the view in the
    XZ plane on +X) and written as a sum of zonal harmonics about the fixed local directions
    ``d_k`` of :func:`lobe_directions`: ``lobe(w) = sum_k sum_l weights[k, l] P_l(w . d_k)``.
    Its world SH vector at a vertex is ``sum_k weights[k, l] 4 pi / (2l + 1) y_lm(F d_k)``
    (``F`` the local frame): no per-vertex SH rotation, and exact for the lobe's projection to
    ``lmax`` (Funk-Hecke; Sloan, Luna and Snyder, "Local, Deformable Precomputed Radiance
    Transfer", SIGGRAPH 2005, write rotated functions by zonal harmonics the same way).

    Attributes
    ----------
    albedo : (M, 3) ndarray of float64
        Directional albedo of the whole specular part (dielectric and metal by Metallic, Fresnel
        and multiple-scattering compensation included) per view cosine.
    dielectric : (M, 3) ndarray of float64
        The dielectric layer's share of it (unweighted by Metallic): the diffuse base under it
        is weighted by ``1 - max_rgb dielectric``.
    weights : (M, K, lmax + 1, 3) ndarray of float64
        The zonal weights per view cosine, direction, band and channel, the ``4 pi / (2l + 1)``
        included. Scaled so that the lobe's response to the band-limited upper hemisphere (a
        constant light on an open vertex) is its albedo.
    directions : (K, 3) ndarray of float64
        :func:`lobe_directions` of ``lmax``.
    lookup_angle : (M,) ndarray of float64
        Per view cosine, the polar angle (radians, from the normal, on the reflection vector's
        side of the plane of the normal and the view) of the lobe's mean incident direction,
        weighted by its luminance: where a prefiltered environment is read
        (:func:`lookup_direction`). It equals ``R``'s angle ``acos(mu_o)`` for a mirror and
        turns toward the normal at grazing views, where the GGX lobe's reflected directions are
        cut by the horizon and its peak is off the mirror direction (Lagarde and de Rousiers,
        "Moving Frostbite to Physically Based Rendering", SIGGRAPH 2014 course, section 4.9.3,
        fit this shift; here it is tabulated from the lobe itself).
    """

    albedo: np.ndarray
    dielectric: np.ndarray
    weights: np.ndarray
    directions: np.ndarray
    lookup_angle: np.ndarray

    @property
    def lmax(self) -> int:
        return self.weights.shape[2] - 1

    def at(self, mu_o) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(albedo (N, 3), dielectric (N, 3), weights (N, K, lmax + 1, 3))`` at view cosines
        ``mu_o`` (linear interpolation; clamped to the grid's ends)."""
        mu = np.clip(np.asarray(mu_o, dtype=np.float64), MU_GRID[0], 1.0)
        pos = np.interp(mu, MU_GRID, np.arange(len(MU_GRID)))
        i0 = np.minimum(pos.astype(np.int64), len(MU_GRID) - 2)
        t = pos - i0

        def pick(table):
            tt = t.reshape((-1,) + (1,) * (table.ndim - 1))
            return table[i0] * (1.0 - tt) + table[i0 + 1] * tt

        return pick(self.albedo), pick(self.dielectric), pick(self.weights)

    @property
    def lookup_turn(self) -> np.ndarray:
        """``acos(MU_GRID) - lookup_angle`` ``(M,)``: how far the lookup turns from ``R`` toward
        the normal (0 for a mirror; what the shader interpolates)."""
        return np.arccos(np.clip(MU_GRID, -1.0, 1.0)) - self.lookup_angle

    def turn_at(self, mu_o) -> np.ndarray:
        """:attr:`lookup_turn` at view cosines ``mu_o`` ``(N,)``, linear between the cosines
        (clamped to the grid's ends) and at most ``acos(mu_o)`` (the normal): the turn, not the
        angle, is interpolated, so that a sharp lobe reads along ``R`` between them too."""
        mu = np.clip(np.asarray(mu_o, dtype=np.float64), 0.0, 1.0)
        return np.clip(np.interp(mu, MU_GRID, self.lookup_turn), 0.0, np.arccos(mu))


def lookup_direction(normals, reflect, turn) -> np.ndarray:
    """The reflection vectors ``reflect`` ``(N, 3)`` turned by ``turn`` ``(N,)`` radians toward
    ``normals`` ``(N, 3)`` in the plane of the two, unit ``(N, 3)`` (``reflect`` itself where it
    is the normal; ``turn`` at most the angle between them): ``cos(t) R + sin(t) p``, ``p`` the
    unit vector along ``n - (n . R) R``. No arc cosine, which float32 loses near the normal (the
    shader does the same)."""
    n = np.asarray(normals, dtype=np.float64)
    r = np.asarray(reflect, dtype=np.float64)
    cosine = np.einsum("vk,vk->v", r, n)
    toward = n - cosine[:, None] * r
    length = np.linalg.norm(toward, axis=1, keepdims=True)
    # at most to the normal (the shader's clamp)
    turn = np.clip(np.asarray(turn, dtype=np.float64), 0.0, np.arctan2(length[:, 0], cosine))[:, None]
    out = np.cos(turn) * r + np.sin(turn) * toward / np.maximum(length, 1e-12)
    return np.where(length > 1e-9, out, r)


#: Base Color steps a metal's lobe is keyed by (:func:`lobe_rows`) when its exact colours would
#: give more than :data:`MAX_LOBE_ROWS` distinct lobes (a textured metal), finer first.
LOBE_COLOUR_STEPS = (1.0 / 64.0, 1.0 / 16.0, 1.0 / 4.0)
#: The most distinct lobes a set of material rows is reduced to.
MAX_LOBE_ROWS = 64


def _distinct(rows) -> int:
    return len(np.unique(np.round(rows, 6), axis=0))


#: Steps the specular inputs (Metallic, Roughness, Specular IOR Level, Specular Tint) are keyed
#: by when textured inputs give more than :data:`MAX_LOBE_ROWS` distinct lobes, finer first.
LOBE_INPUT_STEPS = (1.0 / 64.0, 1.0 / 32.0, 1.0 / 16.0, 1.0 / 8.0)


def lobe_rows(rows) -> np.ndarray:
    """Material rows ``(N, 10)`` with the Base Color replaced by what their specular lobe depends
    on, so that a textured Base Color does not make a lobe table per texel colour: 0 for a
    dielectric (its lobe reads IOR, Specular IOR Level, Tint and Roughness, never the Base
    Color); for a metal (its F82 Fresnel starts from the Base Color) the exact colour where the
    rows hold at most :data:`MAX_LOBE_ROWS` distinct lobes, else the colour rounded to the finest
    of :data:`LOBE_COLOUR_STEPS` that keeps within it, else the mean colour of each metal
    material. Textured specular inputs (continuous Metallic, Roughness, Specular IOR Level, Tint)
    are then rounded to the finest of :data:`LOBE_INPUT_STEPS` that keeps within it, and at the
    last the most common rows are kept, each other row taking its nearest. The diffuse part
    always takes the exact per-vertex albedo, not these rows."""
    rows = np.array(rows, dtype=np.float64).reshape(-1, 10)
    metal = rows[:, 3] > 0.0
    rows[~metal, :3] = 0.0
    if _distinct(rows) <= MAX_LOBE_ROWS:
        return rows
    colour = rows[:, :3].copy()
    for step in LOBE_COLOUR_STEPS:
        rows[metal, :3] = np.round(colour[metal] / step) * step
        if _distinct(rows) <= MAX_LOBE_ROWS:
            return rows
    _, group = np.unique(np.round(rows[:, 3:], 6), axis=0, return_inverse=True)
    group = group.reshape(-1)
    for g in np.unique(group[metal]):
        members = metal & (group == g)
        rows[members, :3] = colour[members].mean(axis=0)
    if _distinct(rows) <= MAX_LOBE_ROWS:
        return rows
    inputs = rows[:, [3, 4, 6, 7, 8, 9]].copy()  # Metallic, Roughness, Specular IOR Level, Tint
    for step in LOBE_INPUT_STEPS:
        rows[:, [3, 4, 6, 7, 8, 9]] = np.round(inputs / step) * step
        if _distinct(rows) <= MAX_LOBE_ROWS:
            return rows
    unique, inverse, counts = np.unique(np.round(rows, 6), axis=0, return_inverse=True, return_counts=True)
    kept = unique[np.argsort(-counts, kind="stable")[:MAX_LOBE_ROWS]]
    nearest = np.argmin(((unique[:, None, :] - kept[None, :, :]) ** 2).sum(axis=2), axis=1)
    return kept[nearest][inverse.reshape(-1)]


def lobe_table(material: Principled, lmax: int) -> LobeTable:
    """The specular lobe of ``material`` for relighting at band limit ``lmax``.

    Fresnel is integrated with the lobe per view cosine and channel; the multiple-scattering
    compensation scales the single-scatter lobe by ``1 + F_ms (1 - E_ss) / E_ss`` (Turquin
    2019), where ``F_ms = F_avg E_avg / (1 - F_avg (1 - E_avg))`` (Kulla and Conty 2017),
    ``F_avg`` the hemispherical average of each Fresnel term and ``E_avg`` of ``E_ss``
    (:func:`albedo_average`).
    """
    from . import sh

    lmax = int(lmax)
    a = float(alpha(material.roughness))
    m = material.metallic
    avg_d, avg_m = _fresnel_averages(material)
    e_avg = albedo_average(round(float(material.roughness), 6))
    ms_d, ms_m = _multiple_fresnel(avg_d, e_avg), _multiple_fresnel(avg_m, e_avg)
    fit = _zonal_fit(lmax)
    directions = lobe_directions(lmax)
    ls = np.arange(lmax + 1)
    # the upper hemisphere's indicator in local SH (zonal): H_l sqrt(4 pi / (2l + 1))
    hemisphere = _hemisphere_zonal(lmax) * np.sqrt(4.0 * math.pi / (2 * ls + 1))
    albedo = np.empty((len(MU_GRID), 3))
    dielectric = np.empty((len(MU_GRID), 3))
    weights = np.empty((len(MU_GRID), len(directions), lmax + 1, 3))
    angle = np.empty(len(MU_GRID))
    for k, mu in enumerate(MU_GRID):
        wi, vh, w = _lobe_samples(float(mu), a)
        e_ss = float(w.sum())
        comp = (1.0 - e_ss) / max(e_ss, 1e-12)
        fd, fm = _fresnel(material, vh)
        fd = fd * (1.0 + ms_d * comp)
        fm = fm * (1.0 + ms_m * comp)
        f = w[:, None] * ((1.0 - m) * fd + m * fm)  # (S, 3): each sample's share per channel
        albedo[k] = f.sum(axis=0)
        dielectric[k] = w @ fd
        mean = (f @ LUMINANCE) @ wi  # the lobe's mean direction (the view is at +X, R toward -X)
        angle[k] = math.atan2(-mean[0], mean[2]) if mean @ mean > 0.0 else math.acos(float(mu))
        keep = w > 0.0
        coeffs = sh.evaluate_basis(wi[keep], lmax).T @ f[keep]  # (n, 3): the lobe in local SH
        # the truncated lobe's response to the truncated hemisphere falls short of the albedo
        # where the lobe reaches the horizon: rescale (at most 4x)
        response = hemisphere @ coeffs[ls * (ls + 1)]
        scale = np.where(albedo[k] > 0.0, albedo[k] / np.maximum(response, 0.25 * albedo[k] + 1e-300), 1.0)
        coeffs = coeffs * scale
        for l in range(lmax + 1):
            weights[k, :, l, :] = (4.0 * math.pi / (2 * l + 1)) * (fit[l] @ coeffs[l * l : (l + 1) ** 2])
    return LobeTable(
        albedo=albedo, dielectric=dielectric, weights=weights, directions=directions, lookup_angle=angle
    )


@functools.lru_cache(maxsize=256)
def row_lobe_table(row: tuple, lmax: int) -> LobeTable:
    """:func:`lobe_table` of a material row (:meth:`Principled.from_row`; a tuple of floats),
    cached: the one table per row and band limit that the glossy bake, its relighting, a metal
    hit's lobe and the shader's tables share. Read-only."""
    return lobe_table(Principled.from_row(row), int(lmax))


def band_limit(roughness: float, power, target: float, lmax_cap: int = 8) -> tuple[int, float]:
    """The lowest band limit at which the specular response keeps its relative L2 error within
    ``target`` (capped at ``lmax_cap``): ``(lmax, error at it)``.

    The response to lighting ``L`` as a function of the reflection vector has the coefficients
    ``Lambda_l L_lm`` (normal view's lobe), so by Parseval its error from truncation at ``L`` is
    ``sqrt(sum_{l > L} Lambda_l^2 P_l / sum_l Lambda_l^2 P_l)`` with the lighting's band powers
    ``P_l = sum_m L_lm^2`` (:func:`band_power`; bands beyond ``power`` count as 0, so pass the
    lighting to a band where the lobe has decayed).
    """
    power = np.asarray(power, dtype=np.float64)
    top = len(power) - 1
    energy = _normal_view_bands(round(float(roughness), 6), top) ** 2 * power
    total = energy.sum()
    if total <= 0.0:
        return 0, 0.0
    err = 0.0
    for lmax in range(0, min(lmax_cap, top) + 1):
        err = math.sqrt(max(0.0, energy[lmax + 1 :].sum() / total))
        if err <= target:
            return lmax, err
    return min(lmax_cap, top), err


#: A lobe that loses more than this share of its response to a point light beyond the band
#: limit is drawn as the sharpest one that does not (:func:`min_roughness`).
CLAMP_LOSS = 0.5


def min_roughness(lmax: int, loss: float = CLAMP_LOSS, *, tolerance: float = 0.005) -> float:
    """The smallest roughness whose lobe keeps its relative L2 response to a point light within
    ``loss`` at band limit ``lmax`` (:func:`band_limit` with a point light's band powers
    ``2l + 1``; bisection, as the loss falls with roughness). Sharper lobes are all nearly the
    same after truncation (their band weights up to ``lmax`` barely differ) and ring the most;
    the glossy method draws them at this roughness, with a warning."""
    flat = 2.0 * np.arange(33) + 1.0

    def fits(r):
        return band_limit(r, flat, loss, lmax_cap=int(lmax))[1] <= loss

    if fits(0.0):
        return 0.0
    if not fits(1.0):
        return 1.0
    lo, hi = 0.0, 1.0
    while hi - lo > tolerance:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if fits(mid) else (mid, hi)
    return round(hi, 4)


def band_power(coeffs) -> np.ndarray:
    """Band powers ``P_l = sum_m |L_lm|^2`` (summed over colour channels) of SH coefficients
    ``(n, ...)``; ``(lmax + 1,)``."""
    c = np.asarray(coeffs, dtype=np.float64)
    lmax = math.isqrt(c.shape[0]) - 1
    sq = (c.reshape(c.shape[0], -1) ** 2).sum(axis=1)
    return np.array([sq[l * l : (l + 1) ** 2].sum() for l in range(lmax + 1)])


def specular_reference(material: Principled, view, normal, radiance, *, n_u: int = 384, n_phi: int = 192):
    """Specular radiance toward ``view`` by brute force over the half vector: the single-scatter
    lobe with its Fresnel, times the compensation of :func:`lobe_table`, against the incident
    ``radiance(directions (N, 3)) -> (N, 3)`` (world directions; callers apply visibility).

    The slow reference for ``E(mu_o) * sum Lambda_l y_lm(R) L_lm``. ``view`` and ``normal``:
    world unit vectors (3,). Returns (3,).
    """
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    v = np.asarray(view, dtype=np.float64)
    v = v / np.linalg.norm(v)
    mu_o = float(n @ v)
    if mu_o <= 0.0:
        return np.zeros(3)
    tangent = v - mu_o * n
    if np.linalg.norm(tangent) < 1e-9:
        helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        tangent = helper - (helper @ n) * n
    tangent /= np.linalg.norm(tangent)
    frame = np.stack([tangent, np.cross(n, tangent), n], axis=1)  # local -> world columns
    a = float(alpha(material.roughness))
    wi, vh, w = _lobe_samples(mu_o, a, n_u, n_phi)
    fd, fm = _fresnel(material, vh)
    e_ss = w.sum()
    comp = (1.0 - e_ss) / max(e_ss, 1e-12)
    avg_d, avg_m = _fresnel_averages(material)
    e_avg = albedo_average(round(float(material.roughness), 6))
    avg_d, avg_m = _multiple_fresnel(avg_d, e_avg), _multiple_fresnel(avg_m, e_avg)
    m = material.metallic
    fresnel = (1.0 - m) * fd * (1.0 + avg_d * comp) + m * fm * (1.0 + avg_m * comp)
    incident = np.asarray(radiance(wi @ frame.T), dtype=np.float64)
    return (w[:, None] * fresnel * incident).sum(axis=0)


def _layer_multiple_fresnel(material: Principled) -> np.ndarray:
    """``F_ms`` of the dielectric layer (RGB): its compensation's Fresnel colour."""
    avg_d, _ = _fresnel_averages(material)
    return _multiple_fresnel(avg_d, albedo_average(round(float(material.roughness), 6)))


@functools.lru_cache(maxsize=64)
def _layer_table(row: tuple) -> tuple[np.ndarray, np.ndarray]:
    material = Principled.from_row(row)
    a = float(alpha(material.roughness))
    ms_d = _layer_multiple_fresnel(material)
    albedo = np.empty((len(MU_GRID), 3))
    comp = np.empty(len(MU_GRID))
    for k, mu in enumerate(MU_GRID):
        _, vh, w = _lobe_samples(float(mu), a)
        e_ss = float(w.sum())
        comp[k] = (1.0 - e_ss) / max(e_ss, 1e-12)
        fd, _ = _fresnel(material, vh)
        albedo[k] = w @ (fd * (1.0 + ms_d * comp[k]))
    return albedo, comp


def layer_table(material: Principled) -> tuple[np.ndarray, np.ndarray]:
    """The dielectric layer of ``material`` per view cosine (:data:`MU_GRID`): its directional
    albedo ``E_d(mu_o)`` (RGB, Fresnel, Specular Tint and the multiple-scattering compensation
    included, unweighted by Metallic: :attr:`LobeTable.dielectric`) and the compensation's
    ``(1 - E_ss) / E_ss`` of the single-scatter lobe, ``((M, 3), (M,))`` float64 (cached).

    What the shader reads to draw the layer over diffuse transfer: the base weighted by
    ``1 - max_rgb E_d``, the point lights' highlight by :func:`point_specular`.
    """
    row = (0.0, 0.0, 0.0, material.metallic, material.roughness, material.ior, material.specular_ior_level)
    albedo, comp = _layer_table(row + tuple(material.specular_tint))
    return albedo.copy(), comp.copy()


def point_specular(material: Principled, view, normal, direction) -> np.ndarray:
    """The dielectric layer's reflection of a distant point light of unit irradiance at normal
    incidence from ``direction``, toward ``view``: ``f(l, v) max(0, n . l)`` with ``f`` the
    single-scatter GGX lobe (``D G2 F / (4 mu_i mu_o)``) times the compensation of
    :func:`lobe_table`, weighted by ``1 - Metallic`` (the metal part is not drawn over diffuse
    transfer). ``view``, ``normal``, ``direction``: world unit vectors ``(N, 3)`` (or ``(3,)``);
    returns ``(N, 3)`` (per steradian: radiance per unit irradiance).

    The reference for the per-pixel highlight of ``prt_layer.glsl``; its integral over the
    hemisphere of directions is :func:`layer_table`'s albedo.
    """
    v = np.atleast_2d(np.asarray(view, dtype=np.float64))
    n = np.atleast_2d(np.asarray(normal, dtype=np.float64))
    d = np.atleast_2d(np.asarray(direction, dtype=np.float64))
    mu_o = np.sum(v * n, axis=1)
    mu_i = np.sum(d * n, axis=1)
    h = v + d
    h /= np.maximum(np.linalg.norm(h, axis=1, keepdims=True), 1e-300)
    a = float(alpha(material.roughness))
    g2 = 1.0 / (1.0 + smith_lambda(mu_i, a) + smith_lambda(mu_o, a))
    dist = ggx_d(np.sum(h * n, axis=1), a)
    fd, _ = _fresnel(material, np.clip(np.sum(v * h, axis=1), 0.0, 1.0))
    albedo, comp = layer_table(material)
    c = np.interp(np.clip(mu_o, MU_GRID[0], 1.0), MU_GRID, comp)
    ms_d = _layer_multiple_fresnel(material)
    lobe = (dist * g2 / (4.0 * np.maximum(mu_o, 1e-9)))[:, None] * fd * (1.0 + ms_d * c[:, None])
    lit = (mu_o > 0.0) & (mu_i > 0.0)
    return np.where(lit[:, None], (1.0 - material.metallic) * lobe, 0.0)


def layer_block(material: Principled | None) -> np.ndarray:
    """The ``PRTSurface`` uniform block of ``gpu_shaders/prt_shadow_info.glsl`` for ``material``
    (None: no layer), ``(3 + len(MU_GRID), 4)`` float32 (std140 rows): GGX alpha, the IOR of the
    layer's Fresnel, its ``F0`` and ``1 - Metallic``; the Specular Tint; ``F_ms``; then per view
    cosine ``E_d(mu)`` and ``(1 - E_ss) / E_ss`` (:func:`layer_table`)."""
    block = np.zeros((3 + len(MU_GRID), 4), dtype=np.float32)
    if material is None:
        return block
    f0 = material.dielectric_f0
    eta = float(ior_from_f0(f0)) if f0 > 0.0 else 1.0
    ms_d = _layer_multiple_fresnel(material)
    albedo, comp = layer_table(material)
    block[0] = (float(alpha(material.roughness)), eta, f0, 1.0 - material.metallic)
    block[1, :3] = material.specular_tint
    block[2, :3] = ms_d
    block[3:, :3] = albedo
    block[3:, 3] = comp
    return block


@functools.lru_cache(maxsize=256)
def _bounce_terms(row: tuple) -> tuple:
    """``(reflected (3,), base_weight)`` of :func:`bounce_albedo` for one lobe row: what the
    specular part reflects, and the factor of the Base Color under the dielectric layer."""
    material = Principled.from_row(row)
    a = float(alpha(material.roughness))
    m = material.metallic
    avg_d, avg_m = _fresnel_averages(material)
    e_avg = albedo_average(round(float(material.roughness), 6))
    ms_d, ms_m = _multiple_fresnel(avg_d, e_avg), _multiple_fresnel(avg_m, e_avg)
    x, wq = np.polynomial.legendre.leggauss(16)
    reflected, base_weight = np.zeros(3), 0.0
    for mu, w in zip(0.5 * (x + 1.0), 0.5 * wq, strict=True):
        _, vh, ws = _lobe_samples(float(mu), a, 96, 48)
        comp = (1.0 - ws.sum()) / max(float(ws.sum()), 1e-12)
        fd, fm = _fresnel(material, vh)
        e_d = ws @ (fd * (1.0 + ms_d * comp))
        e_m = ws @ (fm * (1.0 + ms_m * comp))
        reflected += 2.0 * w * mu * ((1.0 - m) * e_d + m * e_m)
        base_weight += 2.0 * w * mu * (1.0 - m) * (1.0 - float(e_d.max()))
    return tuple(float(c) for c in reflected), float(base_weight)


def bounce_parts(rows) -> tuple[np.ndarray, np.ndarray]:
    """:func:`bounce_albedo`'s two parts per material row ``(N, 10)``: what the specular part
    reflects of uniform light (``2 integral E(mu) mu dmu``, per channel) and what the Base Color
    under the dielectric layer does (``base 2 integral (1 - metallic)(1 - max_rgb E_d) mu dmu``),
    each ``(N, 3)`` float64, unclipped."""
    rows = np.asarray(rows, dtype=np.float64).reshape(-1, 10)
    keys = lobe_rows(rows)
    unique, inverse = np.unique(np.round(keys, 6), axis=0, return_inverse=True)
    terms = [_bounce_terms(tuple(float(x) for x in row)) for row in unique]
    reflected = np.array([t[0] for t in terms]).reshape(-1, 3)
    weight = np.array([t[1] for t in terms])
    inverse = inverse.reshape(-1)
    return reflected[inverse], np.clip(rows[:, :3], 0.0, 1.0) * weight[inverse, None]


def bounce_albedo(rows) -> np.ndarray:
    """The share of uniform incident light the whole BSDF reflects, as a diffuse surface of
    that albedo would, per material row ``(N, 10)`` (Base Color, then the specular inputs of
    :meth:`Principled.from_row`): ``2 integral [E(mu) + base (1 - metallic)(1 - max_rgb
    E_d(mu))] mu dmu`` with ``E`` the specular part's directional albedo
    (:attr:`LobeTable.albedo`, Fresnel and compensation included) and ``E_d`` the dielectric
    layer's: ``(N, 3)`` float64 in [0, 1].

    What a surface sends into interreflection when its outgoing light is taken as diffuse: a
    metal bounces its specular colour (about its Base Color, its ``F0``), not nothing; a
    dielectric its Base Color under the layer plus the layer's white reflection. The Base
    Color under the layer enters exactly; a metal's ``F0`` as :func:`lobe_rows` keys it."""
    reflected, base = bounce_parts(rows)
    return np.clip(reflected + base, 0.0, 1.0)
