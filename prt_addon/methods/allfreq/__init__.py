"""All-frequency transfer: sharp shadows from concentrated light (suns, lamps) that turn with
the HDRI (Ng, Ramamoorthi and Hanrahan 2003, on the cube grid of :mod:`prt_addon.bases.cube`).

Transfer per vertex: visibility bits on the cube grid (:mod:`.visibility`; cosine and
solid angle are applied when relighting), the shadowed SH transfer of the same rays for the rest
of the lighting, and for interreflection the SH transfer of the bounces (the existing diffuse
gathering: direct light through the grid, bounced light through SH, never both).

Rays only where they are needed (``grid_rays`` 'LIGHTS', the default under SPLIT): the bright
lights of the World being baked keep their heights as the HDRI turns about Z, so only the texels
their filtered lookups can reach in a full turn (:func:`lit_texels`, a band a few texels high)
get a ray of their own; every other texel takes its bit from a coarse ``6 x 8 x 8`` grid, which
is all the SH quadrature of the residual needs. Measured on the benchmark scene under city
(``benchmarks/allfreq.py``): a tenth of the rays, the same error against Cycles. A later HDRI
whose lights sit at other heights still relights, with those lights' shadows at the coarse
grid's resolution until the next bake.

Relighting, two ways (``options['relight']``):

``'SPLIT'`` (the default)
    The brightest part of the map becomes point lights at their true directions
    (:func:`prt_addon.bases.cube.bright_lights`), each lit through the vertex's bits, filtered
    bilinearly between the four texel centres around it (across faces too), so a turning sun's
    shadow moves smoothly instead of jumping texel to texel. The rest of the map (the residual) is
    relit in SH through the residual transfer; the lights' bounced light through the bounce
    transfer at ``BOUNCE_LMAX``.
``'HAAR'``
    Ng 03's non-linear wavelet approximation: the map turned and binned into the grid, its
    ``K`` Haar terms of largest area-weighted magnitude kept, relit by the product with the
    vertex's visibility-times-cosine (by orthonormality, the texel-domain sum). Bounced light
    through the bounce transfer.

Conventions: world space, Z up, linear RGB radiance; rotations in the Mapping node's sense.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import math
import time

import numpy as np

from ... import bases, raytrace, reasons, sh, shadowmap, transfer
from ...bases import cube
from ...reasons import Reason
from .. import register
from ..protocol import GPULighting, GPUPayload, Transfer, TransferMethod, bands, bounce_words
from . import cube_bits, light_bounce, visibility

__all__ = ["AllFrequency", "AllFrequencyInterreflected", "AFLighting", "OPTIONS", "MAX_LMAX"]

#: The residual SH transfer's highest order (storage: bits and SH stay within 1 KB a vertex).
MAX_LMAX = 6
#: Highest order of the bounce transfer that relights the bright lights' bounced light (the
#: residual's order when lower). Measured on the benchmark scene under city (benchmarks/
#: rotation_sweep.py): order 2 left 4.6% worst against Cycles, order 6 3.8%.
BOUNCE_LMAX = 6
#: Bright lights the GPU relights at most (the lighting block holds four rows a light).
MAX_LIGHTS = 32
#: Relighting options and their defaults (``api.bake(options=...)``).
OPTIONS = {
    "relight": "SPLIT",  # 'SPLIT' or 'HAAR'
    "cube_size": "AUTO",  # 'AUTO': 64 where only the lights' band is stored, else 32; or 16 to 128
    "rays_per_texel": 1,  # 1, or 4 in 2 x 2 strata
    "jitter": 0.0,  # 0: through the texel (stratum) centres (measured better); 1: uniformly jittered
    "lights": 32,  # SPLIT: bright lights at most (MAX_LIGHTS)
    "filter": "BILINEAR",  # SPLIT: the lights' visibility between texels; 'NEAREST' pops (measured)
    "haar_terms": 200,  # HAAR: wavelet terms kept, or 'AUTO': the fewest for the bake's error target
    "grid_rays": "LIGHTS",  # SPLIT: 'LIGHTS' traces finely only where the bright lights turn; 'ALL'
    "coarse_size": 8,  # SPLIT with 'LIGHTS': the grid the other texels take their bits from
    "coarse_rays": "AUTO",  # its rays' grid: 'AUTO' coarse_size (x2 under a bright horizon); or 4 to 32
    "shadow_maps": shadowmap.MAX_MAPS,  # SPLIT: lights drawn with per-pixel shadows at most (0: none)
    # SPLIT with bounces: the bright lights' first bounce tabulated exactly at this many azimuths
    # per light height (0: through the SH bounce transfer alone; light_bounce.py)
    "bounce_azimuths": light_bounce.AZIMUTHS,
}
GRID_RAYS = ("LIGHTS", "ALL")
#: What a bake adds to the options it stores: the heights of the lights traced finely, the
#: error target 'AUTO' Haar terms are chosen for.
BAKED = ("light_heights", "haar_target", "bounce_lmax", "layout", "bounce_heights")
#: Bits a vertex the compact layout may take: 768 bytes, so that with the SH part (lmax 6 and
#: bounces, 256 bytes) a vertex stays within 1 KB. 'AUTO' takes the finest grid that fits.
BIT_BUDGET = 6144
#: The grid sizes 'AUTO' tries for the compact layout, finest first. Measured under sunrise
#: (benchmarks/allfreq.py): 64 halves the direct error of 32 where a low sun's shadows cross the
#: face; 128 adds nothing over 64.
COMPACT_SIZES = (64, 32, 16)
#: The order the lights' SH is projected to (at least any bounce order a bake stores).
LIGHTS_SH_LMAX = 10
RELIGHT_MODES = ("SPLIT", "HAAR")


def check_options(options: dict | None) -> dict:
    """The all-frequency options of ``options`` with defaults filled in (other keys are left
    out); ValueError naming a bad value."""
    merged = {key: (options or {}).get(key, default) for key, default in OPTIONS.items()}
    merged.update({key: options[key] for key in BAKED if key in (options or {})})
    if merged["relight"] not in RELIGHT_MODES:
        raise ValueError(f"relight must be one of {', '.join(RELIGHT_MODES)}, got {merged['relight']!r}")
    if merged["cube_size"] not in ("AUTO", 16, 32, 64, 128):
        raise ValueError(f"cube_size must be 'AUTO', 16, 32, 64 or 128, got {merged['cube_size']!r}")
    if merged["filter"] not in ("BILINEAR", "NEAREST"):
        raise ValueError(f"filter must be 'BILINEAR' or 'NEAREST', got {merged['filter']!r}")
    if merged["grid_rays"] not in GRID_RAYS:
        raise ValueError(f"grid_rays must be one of {', '.join(GRID_RAYS)}, got {merged['grid_rays']!r}")
    smallest = 32 if merged["cube_size"] == "AUTO" else merged["cube_size"]
    if merged["coarse_size"] not in (4, 8, 16) or merged["coarse_size"] >= smallest:
        raise ValueError(
            f"coarse_size must be 4, 8 or 16 and below cube_size {smallest}, got {merged['coarse_size']!r}"
        )
    rays = merged["coarse_rays"]
    if rays != "AUTO" and (isinstance(rays, (bool, str)) or int(rays) not in (4, 8, 16, 32)):
        raise ValueError(f"coarse_rays must be 'AUTO', 4, 8, 16 or 32, got {rays!r}")
    azimuths = merged["bounce_azimuths"]
    if isinstance(azimuths, (bool, str)) or int(azimuths) % 4 or not 0 <= int(azimuths) <= 256:
        raise ValueError(f"bounce_azimuths must be 0 or a multiple of 4 up to 256, got {azimuths!r}")
    if merged["rays_per_texel"] not in (1, 4):
        raise ValueError(f"rays_per_texel must be 1 or 4, got {merged['rays_per_texel']!r}")
    if int(merged["lights"]) < 0:
        raise ValueError(f"lights must be 0 or more, got {merged['lights']!r}")
    terms = merged["haar_terms"]
    if terms != "AUTO" and (isinstance(terms, str) or int(terms) < 0):
        raise ValueError(f"haar_terms must be 'AUTO' or 0 or more, got {terms!r}")
    maps = merged["shadow_maps"]
    if isinstance(maps, (bool, str)) or not 0 <= int(maps) <= shadowmap.MAX_MAPS:
        raise ValueError(f"shadow_maps must be 0 to {shadowmap.MAX_MAPS}, got {maps!r}")
    if int(merged["lights"]) > MAX_LIGHTS:
        raise ValueError(f"lights must be at most {MAX_LIGHTS}, got {merged['lights']!r}")
    return merged


@dataclasses.dataclass(frozen=True)
class AFLighting:
    """An environment as the all-frequency method relights with it.

    ``lights`` (bright point lights), ``residual`` (the rest in SH to the bake's order), ``image``
    (the map, for the Haar mode), ``scale`` (the Background strength).
    """

    lights: cube.BrightLights
    residual: bases.sh.SHLighting
    image: np.ndarray
    scale: float = 1.0
    #: The lights in SH at ``LIGHTS_SH_LMAX``, unturned (their bounced light; turned with the rest).
    lights_sh: bases.sh.SHLighting | None = None
    #: The lights' energies as found, ``(M, 3)``: their bounced light, which stays per vertex when
    #: :func:`_split_lights` takes per-pixel lights' direct light out of ``lights``.
    bounce_energy: np.ndarray | None = None

    def sh_pair(self, rotation: float, lmax: int, bounce_lmax: int) -> tuple[np.ndarray, np.ndarray]:
        """The residual to ``lmax`` and the lights to ``bounce_lmax``, turned by ``rotation`` with
        one rotation matrix, scaled: ``((lmax+1)^2, 3)`` and ``((bounce_lmax+1)^2, 3)``."""
        top = max(lmax, bounce_lmax, 0)
        lights = self.lights_sh if self.lights_sh is not None else bases.sh.SHLighting(np.zeros((1, 3)))
        both = bases.sh.SHLighting(np.concatenate([self.residual.at(top), lights.at(top)], axis=1))
        turned = both.rotated(rotation) * self.scale
        return turned[: sh.n_coeffs(lmax), :3], turned[: sh.n_coeffs(max(bounce_lmax, 0)), 3:]

    def scaled(self, factor: float) -> AFLighting:
        return dataclasses.replace(self, scale=self.scale * float(factor))


def _taps(directions: np.ndarray, n: int, filter_: str = "BILINEAR") -> tuple[np.ndarray, np.ndarray]:
    """The visibility lookups of point lights: 4 texels and weights each (NEAREST: the texel the
    direction falls in, with weight 1)."""
    if filter_ == "NEAREST":
        face, i, j, _, _ = cube.direction_to_texel(directions, n)
        index = np.repeat(((face * n + i) * n + j)[:, None], 4, axis=1)
        weight = np.zeros((len(directions), 4))
        weight[:, 0] = 1.0
        return index, weight
    return _bilinear_taps(directions, n)


def _bilinear_taps(directions: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """For each direction the 4 texels around it and their bilinear weights: ``(M, 4)`` flat
    texel indices and weights. A tap beyond the face's edge is the texel its (extended) centre
    falls in on the neighbouring face, so the filter is continuous across edges and corners."""
    face, _, _, x, y = cube.direction_to_texel(directions, n)
    fx, fy = x - 0.5, y - 0.5
    j0, i0 = np.floor(fx).astype(np.int64), np.floor(fy).astype(np.int64)
    tx, ty = fx - j0, fy - i0
    di = np.array([0, 0, 1, 1])
    dj = np.array([0, 1, 0, 1])
    u = -1.0 + 2.0 * (j0[:, None] + dj + 0.5) / n  # (M, 4): the four texel centres, extended
    v = -1.0 + 2.0 * (i0[:, None] + di + 0.5) / n
    a = np.repeat((face // 2)[:, None], 4, axis=1)
    d = np.zeros((len(directions), 4, 3))
    np.put_along_axis(d, a[..., None], np.where(face % 2 == 0, 1.0, -1.0)[:, None, None], axis=2)
    np.put_along_axis(d, np.where(a == 0, 1, 0)[..., None], u[..., None], axis=2)
    np.put_along_axis(d, np.where(a == 2, 1, 2)[..., None], v[..., None], axis=2)
    f2, i2, j2, _, _ = cube.direction_to_texel(d, n)
    index = (f2 * n + i2) * n + j2
    weight = np.where(dj, tx[:, None], 1.0 - tx[:, None]) * np.where(di, ty[:, None], 1.0 - ty[:, None])
    return index, weight


def _haar_lighting(lighting: AFLighting, rotation: float, options: dict, bounce_lmax: int) -> GPULighting:
    """The GPU lighting of the HAAR relight: the approximated map times each texel's solid
    angle as a per-frame texture, and the whole map's SH for the bounces."""
    n = int(options["cube_size"])
    grid = _haar_grid(lighting.image, n, rotation, options)
    texels = np.zeros((6 * n * n, 4), dtype=np.float32)
    texels[:, :3] = grid.texels.reshape(-1, 3) * cube.texel_solid_angles(n).reshape(-1, 1) * lighting.scale
    rows = [[6 * n * n, 0.0, 0.0, 0.0]]
    if bounce_lmax >= 0:
        full = bases.sh.SHLighting(sh.project_equirect(lighting.image, bounce_lmax))
        rows += _rgb_rows(full.rotated(rotation) * lighting.scale)
    return GPULighting(np.asarray(rows, dtype=np.float32), {"haar_tex": texels})


def _split_lights(lighting: AFLighting, rotation: float, limit: int):
    """:meth:`AllFrequency.split_pixel_lights`: the lighting with the per-pixel lights' energy
    taken out of its point lights (their bounced light stays in ``lights_sh``), and the lights
    (their groups, :func:`shadowmap.pixel_lights`) at ``rotation``."""
    found = lighting.lights
    members, (dirs, energy, spread) = _pixel_groups(found, found.rotated(rotation), limit)
    if not members.any():
        return lighting, None
    kept = found.energy.copy()
    kept[members] = 0.0
    without = dataclasses.replace(lighting, lights=dataclasses.replace(found, energy=kept))
    return without, (dirs, energy * lighting.scale, spread)


def _pixel_groups(lights: cube.BrightLights, turned: np.ndarray, limit: int):
    """:func:`shadowmap.pixel_lights` of ``lights`` at their ``turned`` directions."""
    return shadowmap.pixel_lights(turned, lights.energy, lights.spread, lights.share, limit=limit)


def lit_texels(heights, n: int, steps: int | None = None) -> np.ndarray:
    """The texels a light's visibility lookup can read while the lighting turns a full turn about
    Z: ``(6 n^2,)`` bool, the union of the bilinear taps (:func:`_bilinear_taps`) along the circle
    of each height (the z of a light's direction) at ``steps`` azimuths (default ``64 n``, a
    twelfth of the smallest texel: measured, 16 n misses taps where the circle grazes a texel
    with weights under 1e-3, 64 n none in 2e5 random azimuths)."""
    mask = np.zeros(6 * n * n, dtype=bool)
    steps = int(steps or 64 * n)
    azimuth = np.linspace(0.0, 2.0 * np.pi, steps, endpoint=False)
    for z in np.asarray(heights, dtype=np.float64).ravel():
        z = float(np.clip(z, -1.0, 1.0))
        r = np.sqrt(max(0.0, 1.0 - z * z))
        circle = np.stack([r * np.cos(azimuth), r * np.sin(azimuth), np.full(steps, z)], axis=1)
        mask[_bilinear_taps(circle, n)[0].ravel()] = True
    return mask


def _haar_grid(image, n: int, rotation: float, options: dict) -> cube.CubeLighting:
    """The map turned and binned into the grid, approximated by its kept Haar terms (``haar_terms``
    of them, or under 'AUTO' the fewest for a relative error of ``haar_target`` on the grid)."""
    grid = cube.CubeLighting(cube.equirect_to_cube(image, n, angle=rotation))
    terms = options.get("haar_terms", OPTIONS["haar_terms"])
    if terms == "AUTO":
        return grid.approximated(error=float(options.get("haar_target", 0.02)))
    return grid.approximated(int(terms))


@dataclasses.dataclass(frozen=True)
class GridPlan:
    """What a bake traces and stores: the grid size, and for the compact layout the texels with
    rays (and stored bits) of their own and the heights of the lights that chose them."""

    size: int
    fine: np.ndarray | None = None
    heights: tuple = ()
    #: The residual's share of luminance near the horizon (:func:`horizon_share`; 0 unknown).
    horizon: float = 0.0

    def bits(self, coarse: int) -> int:
        """Visibility bits a vertex stores: the whole grid, or the fine texels and the coarse
        grid of ``coarse`` texels a side."""
        return 6 * self.size**2 if self.fine is None else int(self.fine.sum()) + 6 * coarse * coarse


def grid_plan(options: dict, environment) -> GridPlan:
    """The grid of a bake with these (checked) options under ``environment``: compact (the bright
    lights' band at the finest size within :data:`BIT_BUDGET`, the rest from the coarse grid)
    under SPLIT with ``grid_rays`` 'LIGHTS', rays through texel centres and a known environment;
    otherwise every texel of a 32 grid (or the size asked for)."""
    asked = options["cube_size"]
    compact = (
        options["grid_rays"] == "LIGHTS"
        and options["relight"] == "SPLIT"
        and not float(options["jitter"])
        and environment is not None
    )
    if not compact:
        return GridPlan(cube.DEFAULT_SIZE if asked == "AUTO" else int(asked))
    coarse = int(options["coarse_size"])
    sizes = [n for n in COMPACT_SIZES if n > coarse] if asked == "AUTO" else [int(asked)]
    for n in sizes:
        lights, residual = cube.bright_lights(environment, int(options["lights"]), n=n)
        heights = tuple(round(float(z), 6) for z in lights.directions[:, 2])
        fine = lit_texels(heights, n)
        plan = GridPlan(n, fine, heights, horizon_share(residual))
        if plan.bits(coarse) <= BIT_BUDGET or n == sizes[-1]:
            return plan
    raise AssertionError("unreachable")


#: The band about the horizon :func:`horizon_share` weighs (``|z|`` below this: within 11.5
#: degrees above or below it, a fifth of the sphere's area).
HORIZON_BAND = 0.2
#: Above this share of the residual's luminance in the band, 'AUTO' coarse rays are twice as
#: fine. The bundled maps (their residual once the bright lights are out): city 0.07, forest
#: 0.08, sunset 0.23, night 0.27, interior 0.28, sunrise 0.37, studio 0.38, courtyard 0.39.
HORIZON_SHARE = 0.3


def horizon_share(residual) -> float:
    """The share of an equirect map's luminance (times solid angle) within :data:`HORIZON_BAND`
    of the horizon (0 for a black map)."""
    image = np.asarray(residual, dtype=np.float64)
    h, w = image.shape[:2]
    z = sh.equirect_directions(h, 1)[:, 0, 2]
    rows = (image.reshape(h, w, -1)[..., :3] @ cube.LUMINANCE).sum(axis=1) * sh.equirect_solid_angles(h, w)
    total = float(np.maximum(rows, 0.0).sum())
    return float(np.maximum(rows, 0.0)[np.abs(z) < HORIZON_BAND].sum() / total) if total > 0 else 0.0


def coarse_rays(options: dict, plan: GridPlan) -> int:
    """The face size of the rays through the coarse grid's texels in a bake of this grid plan:
    the size asked for, or under 'AUTO' ``coarse_size`` itself (one ray a stored texel) but twice
    as fine where the residual is bright near the horizon (over :data:`HORIZON_SHARE` of it within
    :data:`HORIZON_BAND`: the sky an object's underside sees between itself and the ground, cut
    by the ground's horizon within a coarse texel), within the grid and the residual's
    quadrature. Measured on the adaptive-ground benchmark scene under sunrise: the lower third of
    Suzanne's boxes 0.95 of Cycles' at 8, 0.98 at 16, for 9% more bake; under city twice as fine
    changed 0.03 points for over twice the grid's rays (benchmarks/results/allfreq.md)."""
    coarse, asked = int(options["coarse_size"]), options["coarse_rays"]
    top = min(plan.size // 2, visibility.QUADRATURE_SIZE)
    if asked == "AUTO":
        return min(2 * coarse, top) if plan.horizon > HORIZON_SHARE and plan.fine is not None else coarse
    return max(coarse, min(int(asked), top))


_last_plan: list = []  # [(options and the environment's digest, GridPlan)]


def remembered_grid_plan(options: dict, environment) -> GridPlan:
    """:func:`grid_plan`, remembered for the last environment and options: the up-front GPU
    check asks for it per object and lmax tried, and the bake once more (finding the lights is
    about 25 times the cost of the digest on a 2048 x 1024 map)."""
    if environment is None:
        return grid_plan(options, environment)
    image = np.ascontiguousarray(environment)
    digest = hashlib.blake2b(image.data, digest_size=16).hexdigest()
    key = (tuple(sorted((k, repr(v)) for k, v in options.items())), image.shape, str(image.dtype), digest)
    for known, plan in _last_plan:
        if known == key:
            return plan
    plan = grid_plan(options, environment)
    _last_plan[:] = [(key, plan)]
    return plan


@functools.lru_cache(maxsize=16)
def _slots_cached(n: int, coarse: int, heights: tuple) -> np.ndarray:
    slots = visibility.slot_layout(n, lit_texels(heights, n), coarse)[2]
    slots.setflags(write=False)
    return slots


def stored_slots(options: dict) -> np.ndarray | None:
    """``(6 n^2,)`` the stored bit each texel's lookup reads in a compact bake (None: the whole
    grid is stored, texel ``t`` in bit ``t``)."""
    if options.get("layout") != "COMPACT":
        return None
    heights = tuple(float(z) for z in options.get("light_heights", ()))
    return _slots_cached(int(options["cube_size"]), int(options["coarse_size"]), heights)


def _lights_sh(directions: np.ndarray, energy: np.ndarray, lmax: int) -> np.ndarray:
    """SH coefficients ``((lmax+1)^2, 3)`` of point lights (``sum_m E_m Y(d_m)``)."""
    if len(directions) == 0:
        return np.zeros((sh.n_coeffs(lmax), 3))
    return sh.evaluate_basis(directions, lmax).T @ energy


def _rgb_rows(coeffs: np.ndarray) -> list:
    """SH coefficients ``(k, 3)`` as lighting-block rows (rgb, 0)."""
    return [[*row, 0.0] for row in np.asarray(coeffs, dtype=np.float64)]


def _sh_dot(values: np.ndarray, coeffs: np.ndarray) -> np.ndarray:
    """``T . L`` per vertex in float32 (the stored transfer's precision, as the GPU sums; no
    float64 copy of the transfer): ``(V, 3)`` float64. The residual holds no sun, and the bounce
    transfer is smooth, so no large terms cancel here."""
    coeffs = np.asarray(coeffs, dtype=np.float32)
    if values.ndim == 3:
        return np.einsum("vkc,kc->vc", values, coeffs).astype(np.float64)
    return (values @ coeffs).astype(np.float64)


def _table_light(values, lighting: AFLighting, rotation: float) -> np.ndarray:
    """The bright lights' light from the bake's light-bounce table (:mod:`.light_bounce`),
    every light's energy as found (per-pixel lights' too: only their direct light is drawn per
    pixel), ``(V, 3)`` float64."""
    found = lighting.lights
    energy = found.energy if lighting.bounce_energy is None else lighting.bounce_energy
    heights = values.options.get("bounce_heights", ())
    return light_bounce.lookup(values.light_bounce, heights, found.rotated(rotation), energy * lighting.scale)


def _table_payload(table, defines: dict, textures: dict) -> None:
    """The light-bounce table's defines (``AF_LB_H`` heights, 0: none; ``AF_LB_N`` azimuths)
    and its texture ``lb_tex``, added to a payload's."""
    defines["AF_LB_H"] = "0" if table is None else str(table.shape[1])
    defines["AF_LB_N"] = "4" if table is None else str(table.shape[2])
    if table is not None:
        textures["lb_tex"] = light_bounce.texels(table)


reasons.add_wording(
    {
        "lmax_residual": "lmax {lmax} for the light besides the bright texels (the grid's highest)",
        "samples_grid": "one ray per texel of the grid where its lights turn, none to choose",
    }
)


class AllFrequency(TransferMethod):
    name = "ALL_FREQUENCY"
    label = "All-Frequency"
    description = "Sharp shadows from suns and lamps that turn with the HDRI (cube-map visibility)"
    provides = frozenset({"shadows", "sharp_light"})
    basis = "CUBE"
    #: The grid's stored band is where the lights turn about Z: other turns need a new bake.
    rotation = "Z"
    codec = cube_bits.NAME
    glsl = ("allfreq.glsl",)
    inputs = frozenset({"normals", "albedo", "occluders", "environment"})
    rays = "occluded"
    fixed_rays_reason = "samples_grid"
    order = 40
    enum_number = 4
    OPTIONS = OPTIONS
    #: The residual SH transfer's highest order (:data:`MAX_LMAX`).
    max_lmax = MAX_LMAX
    max_lmax_reason = "lmax_residual"

    gpu_resolution = "a smaller cube_size option"

    def check_options(self, options: dict | None) -> dict:
        return check_options(options)

    def default_lmax(self, environment, environment_name: str, target: float) -> tuple[int, list]:
        # the grid's residual: its highest order (measured best; the storage is fixed)
        return MAX_LMAX, [Reason("lmax_residual", {"lmax": MAX_LMAX, "top": MAX_LMAX})]

    def split_pixel_lights(self, lighting: AFLighting, rotation: float, options: dict | None):
        return _split_lights(lighting, rotation, self.pixel_light_count(options))

    def pixel_light_count(self, options: dict | None) -> int:
        options = check_options(options)
        return int(options["shadow_maps"]) if options["relight"] == "SPLIT" else 0

    def gpu_textures(self, n_vertices: int, settings, channels: int) -> list[int]:
        # gpu_payload's: the grid's bits (as the bake's grid plan will store them), the SH
        # residual (and bounce) coefficients, and under HAAR the per-frame light table
        options = check_options(settings.options)
        plan = remembered_grid_plan(options, settings.environment)
        bits = plan.bits(int(options["coarse_size"]))
        lmax = min(int(settings.lmax), MAX_LMAX)
        width = sh.n_coeffs(lmax) + (sh.n_coeffs(BOUNCE_LMAX) if self.interreflects else 0)  # as compute's
        textures = [
            n_vertices * cube_bits.bit_texels(math.ceil(bits / 32)),
            n_vertices * (channels if self.interreflects else 1) * ((width + 3) // 4),
        ]
        if self.interreflects and options["relight"] == "SPLIT" and options["bounce_azimuths"]:
            textures.append(
                n_vertices * channels * light_bounce.MAX_HEIGHTS * int(options["bounce_azimuths"]) // 4
            )
        return textures + ([1] if options["relight"] == "HAAR" else [])

    # -- baking ----------------------------------------------------------------------------
    def work(self, scene, names, settings) -> int:
        return scene.count(names)

    def _visibility(self, scene, names, settings, tracer, progress, options):
        """Bits and residual SH transfer of each object, and the rays cast."""
        out = {}
        plan = remembered_grid_plan(options, settings.environment)
        options["cube_size"] = plan.size
        options["layout"] = "COMPACT" if plan.fine is not None else "GRID"
        if plan.fine is not None:
            options["light_heights"] = list(plan.heights)
        if options["relight"] == "HAAR" and options["haar_terms"] == "AUTO":
            options["haar_target"] = float(settings.target)
        offset = transfer.default_offset(scene.points)
        total, done = self.work(scene, names, settings), 0
        lmax = min(int(settings.lmax), MAX_LMAX)
        for name in names:
            idx = self.sites(scene, name)

            def report(count, _total, base=done):
                return progress(base + count, total) if progress is not None else False

            words, residual, rays = visibility.cube_visibility(
                scene.points[idx],
                scene.normals[idx],
                n=int(options["cube_size"]),
                lmax=lmax,
                occluded=tracer.occluded,
                rays_per_texel=int(options["rays_per_texel"]),
                jitter=float(options["jitter"]),
                fine=plan.fine,
                coarse=int(options["coarse_size"]),
                coarse_rays=coarse_rays(options, plan),
                offset=offset,
                progress=report,
                threads=settings.threads,
            )
            done += len(idx)
            out[name] = (words, residual, rays)
        return out, lmax

    def compute(self, scene, names, settings, *, tracer, progress) -> dict:
        options = check_options(settings.options)
        start = time.perf_counter()
        vis, lmax = self._visibility(scene, names, settings, tracer, progress, options)
        seconds = time.perf_counter() - start
        out = {}
        for name in names:
            words, residual, rays = vis[name]
            values = cube_bits.AFValues(words, residual, None, int(options["cube_size"]), lmax, -1, options)
            share = len(words) / max(1, scene.count(names))
            out[name] = Transfer(
                self.name, lmax, values, samples=0, rays=rays, seconds=seconds * share, options=options
            )
        return out

    # -- relighting ------------------------------------------------------------------------
    def lighting_key(self, lmax: int, options: dict | None = None) -> tuple:
        options = check_options(options)
        return (self.basis, min(int(lmax), MAX_LMAX), str(options["cube_size"]), int(options["lights"]))

    def project(self, image, lmax: int, options: dict | None = None) -> AFLighting:
        options = check_options(options)
        n = options["cube_size"]
        n = grid_plan(options, image).size if n == "AUTO" else int(n)  # as a bake under this map
        lights, residual = cube.bright_lights(image, int(options["lights"]), n=n)
        return AFLighting(
            lights,
            bases.sh.SHLighting(sh.project_equirect(residual, min(int(lmax), MAX_LMAX))),
            image,
            lights_sh=bases.sh.SHLighting(_lights_sh(lights.directions, lights.energy, LIGHTS_SH_LMAX)),
            bounce_energy=np.array(lights.energy, dtype=np.float64),
        )

    def _direct_split(self, values, lighting: AFLighting, rotation: float, normals) -> np.ndarray:
        dirs = lighting.lights.rotated(rotation)
        if len(dirs) == 0:
            return np.zeros((len(values), 3))
        index, weight = _taps(dirs, values.size, values.options.get("filter", OPTIONS["filter"]))
        slots = stored_slots(values.options)
        flat = index.ravel() if slots is None else slots[index.ravel()]
        picked = values.words_by_index[flat >> 5]  # (4 M, V): whole rows, no per-vertex gather
        bits = ((picked >> (flat & 31).astype(np.uint32)[:, None]) & np.uint32(1)).astype(np.float32)
        seen = np.einsum("mkv,mk->vm", bits.reshape(len(dirs), 4, -1), weight.astype(np.float32))  # (V, M)
        cosine = np.maximum(np.asarray(normals, dtype=np.float32) @ dirs.T.astype(np.float32), 0.0)
        return (seen * cosine).astype(np.float64) @ (lighting.lights.energy * lighting.scale)

    def _direct_haar(
        self, values, lighting: AFLighting, rotation: float, normals, chunk: int = 2048
    ) -> np.ndarray:
        n = values.size
        grid = _haar_grid(lighting.image, n, rotation, values.options)
        radiance = grid.texels.reshape(-1, 3) * lighting.scale
        centres = cube.face_directions(n).reshape(-1, 3)
        solid = cube.texel_solid_angles(n).ravel()
        out = np.zeros((len(values), 3))
        for lo in range(0, len(values), chunk):
            bits = visibility.unpack_bits(values.words[lo : lo + chunk], 6 * n * n)
            weight = bits * np.maximum(np.asarray(normals[lo : lo + chunk]) @ centres.T, 0.0) * solid
            out[lo : lo + chunk] = weight @ radiance
        return out

    def relight(self, values, lighting, *, rotation: float = 0.0, view=None, surface: dict) -> np.ndarray:
        normals = surface["normals"]
        if values.options.get("relight", OPTIONS["relight"]) == "HAAR":
            light = self._direct_haar(values, lighting, rotation, normals)
            if values.bounce is not None:  # all the light's bounces through the bounce transfer
                full = bases.sh.SHLighting(sh.project_equirect(lighting.image, values.bounce_lmax))
                light += _sh_dot(values.bounce, full.rotated(rotation) * lighting.scale)
        else:
            light = self._direct_split(values, lighting, rotation, normals)
            residual, lights = lighting.sh_pair(rotation, values.lmax, values.bounce_lmax)
            # with bounces, the lights' bounced light too (the residual's is in its transfer)
            coeffs = np.concatenate([residual, lights]) if values.bounce is not None else residual
            light += _sh_dot(values.sh_joined, coeffs)
            if values.light_bounce is not None:  # their first bounce, exact (light_bounce.py)
                light += _table_light(values, lighting, rotation)
        return np.maximum(surface["albedo"] / np.pi * light, 0.0).astype(np.float32)

    # -- the GPU ----------------------------------------------------------------------------
    def gpu_payload(self, values) -> GPUPayload:
        bit_data, sh_data = cube_bits.texels(values)
        options = {**OPTIONS, **values.options}
        haar = options["relight"] == "HAAR"
        n_res = sh.n_coeffs(values.lmax)
        n_bounce = sh.n_coeffs(values.bounce_lmax) if values.bounce_lmax >= 0 else 0
        defines = {
            "AF_BIT_TEXELS": str(cube_bits.bit_texels(values.words.shape[1])),
            "AF_SIZE": str(values.size),
            "AF_NRES": str(n_res),
            "AF_NBOUNCE": str(n_bounce),
            "AF_SH_GROUPS": str((n_res + n_bounce + 3) // 4),
            "AF_CHANNELS": str(values.channels),
            "AF_MAX_LIGHTS": str(MAX_LIGHTS),
        }
        if haar:
            defines["AF_HAAR"] = "1"
        textures = {"bits_tex": bit_data, "sh_tex": sh_data}
        _table_payload(None if haar else values.light_bounce, defines, textures)
        rows = 1 + n_bounce + (0 if haar else 4 * MAX_LIGHTS + n_res)
        return self.payload(
            defines=defines,
            textures=textures,
            lighting_vec4=rows,
            frame_textures=("haar_tex",) if haar else (),
        )

    def gpu_lighting(self, lighting: AFLighting, rotation: float, lmax: int, options: dict | None = None):
        options = check_options(options)
        lmax = min(int(lmax), MAX_LMAX)
        bounce_lmax = int(options.get("bounce_lmax", min(BOUNCE_LMAX, lmax))) if self.interreflects else -1
        if options["relight"] == "HAAR":
            return _haar_lighting(lighting, rotation, options, bounce_lmax)
        rows = []
        turned = lighting.lights.rotated(rotation)
        dirs = turned[:MAX_LIGHTS]
        energy = lighting.lights.energy[:MAX_LIGHTS] * lighting.scale
        rows.append([len(dirs), 0.0, 0.0, 0.0])
        if len(dirs):
            index, weight = _taps(dirs, int(options["cube_size"]), options["filter"])
            slots = stored_slots(options)
            index = index if slots is None else slots[index]
        else:
            index, weight = np.zeros((0, 4)), np.zeros((0, 4))
        members, groups = _pixel_groups(lighting.lights, turned, int(options["shadow_maps"]))
        members = members[:MAX_LIGHTS]
        table = light_bounce.slots(options.get("bounce_heights", ()), dirs) + 1  # 0: in no table
        for m in range(MAX_LIGHTS):
            if m < len(dirs):
                rows += [
                    [*dirs[m], float(table[m])],  # w: 1 + its light-bounce table height
                    [*energy[m], 1.0 if members[m] else 0.0],  # w: drawn per pixel
                    list(index[m].astype(np.float64)),
                    list(weight[m]),
                ]
            else:
                rows += [[0.0] * 4] * 4
        residual, lights = lighting.sh_pair(rotation, lmax, bounce_lmax)
        rows += _rgb_rows(residual)
        if bounce_lmax >= 0:
            rows += _rgb_rows(lights)
        rows = np.asarray(rows, dtype=np.float32)
        if not members.any():
            return rows
        return GPULighting(rows, pixel_lights=(groups[0], groups[1] * lighting.scale, groups[2]))

    def summary(self, record: dict) -> str:
        options = record.get("codec_meta", {}).get("options", {})
        size = options.get("cube_size", OPTIONS["cube_size"])
        text = f"{self.label.lower()}, 6x{size}x{size} grid, {bands(record.get('lmax'))}"
        heights = options.get("light_heights")
        if options.get("layout") == "COMPACT" and heights is not None:
            text += f" where its {len(heights)} light" + (" turns" if len(heights) == 1 else "s turn")
        return text + (", " + bounce_words(record) if self.interreflects else "")


class AllFrequencyInterreflected(AllFrequency):
    name = "ALL_FREQUENCY_INTERREFLECTED"
    label = "All-Frequency Interreflected"
    description = "All-frequency shadows plus diffuse bounces between surfaces (bounced light in SH)"
    provides = frozenset({"shadows", "bounces", "sharp_light"})
    rays = "intersect"
    uses_samples = True  # the rays of the bounce pass (the grid's are one per texel)
    scope = "SCENE"
    interreflects = True
    order = 50
    enum_number = 5

    def work(self, scene, names, settings) -> int:
        return scene.count(names) + len(scene.points)  # the grid pass, then the gathering pass

    def compute(self, scene, names, settings, *, tracer, progress) -> dict:
        options = check_options(settings.options)
        start = time.perf_counter()
        total = self.work(scene, names, settings)
        first = scene.count(names)

        def grid_part(done, _total):
            return progress(done, total) if progress is not None else False

        def bounce_part(done, _total):
            return progress(first + done, total) if progress is not None else False

        vis, lmax = self._visibility(scene, names, settings, tracer, grid_part, options)
        bounce_lmax = BOUNCE_LMAX
        options["bounce_lmax"] = bounce_lmax
        counter = raytrace.RayCounter(tracer.intersect)
        terms: list = []
        gathered, source_gather, table_rays = self._light_table(
            scene, settings, options, tracer, bounce_lmax, tick=lambda _done, _total: bounce_part(0, 1)
        )
        transfer.interreflected_transfer(
            scene.points,
            scene.normals,
            scene.triangles,
            scene.albedo,
            max(lmax, bounce_lmax),
            intersect=counter,
            samples=max(1, int(settings.samples)),
            bounces=settings.bounces,
            bounce_threshold=settings.bounce_threshold,
            progress=bounce_part,
            threads=settings.threads,
            bounce_terms=terms,
            memory=settings.memory,
            source_gather=source_gather,
        )
        table = gathered[0] if gathered else None  # (P, H N, C)
        if table is None:
            options["bounce_heights"] = []
        bounced = np.sum(terms[1:], axis=0) if len(terms) > 1 else np.zeros_like(terms[0])  # (P, n, C)
        if _one_channel(bounced) and (table is None or _one_channel(table)):
            bounced = bounced[..., :1]
            table = None if table is None else table[..., :1]  # the shader reads both alike
        seconds = time.perf_counter() - start
        out = {}
        for name in names:
            idx = self.sites(scene, name)
            words, direct, rays = vis[name]
            own = bounced[idx]  # (V, n, C)
            n_res = sh.n_coeffs(lmax)
            residual = (
                direct[:, :, None] + own[:, :n_res] if own.shape[2] == 3 else direct + own[:, :n_res, 0]
            )
            bounce = own[:, : sh.n_coeffs(bounce_lmax)]
            bounce = bounce if bounce.shape[2] == 3 else bounce[:, :, 0]
            values = cube_bits.AFValues(
                words,
                residual.astype(np.float32),
                bounce.astype(np.float32),
                int(options["cube_size"]),
                lmax,
                bounce_lmax,
                options,
                light_bounce=_own_table(table, idx, len(options["bounce_heights"])),
            )
            share = len(idx) / max(1, len(scene.points))
            out[name] = Transfer(
                self.name,
                lmax,
                values,
                samples=int(settings.samples),
                bounces=len(terms) - 1,
                rays=rays + int((counter.rays + table_rays[0]) * share),
                seconds=seconds * len(idx) / max(1, first),
                options=options,
            )
        return out

    def _light_table(self, scene, settings, options, tracer, bounce_lmax, tick=None):
        """What the bounce pass needs for the bright lights' exact first bounce
        (:mod:`.light_bounce`): the list its table arrives in, the ``source_gather`` argument
        (None: no table) and the shadow rays it cast (a one-item list, filled when it runs).
        ``tick(done, total)``: progress while its shadow rays are cast (its cancel stops them)."""
        gathered, rays = [], [0]
        azimuths = int(options["bounce_azimuths"])
        if options["relight"] != "SPLIT" or not azimuths or settings.environment is None:
            return gathered, None, rays
        lights, _ = cube.bright_lights(
            settings.environment, int(options["lights"]), n=int(options["cube_size"])
        )
        heights = light_bounce.table_heights(lights)
        if not heights:
            return gathered, None, rays
        options["bounce_heights"] = list(heights)
        dirs = light_bounce.directions(heights, azimuths)
        offset = transfer.default_offset(scene.points)

        def make(t0):
            values, rays[0] = light_bounce.source_values(
                scene.points, scene.normals, t0, dirs, sh.n_coeffs(bounce_lmax), tracer.occluded, offset,
                progress=tick,
            )  # fmt: skip
            return values

        return gathered, (make, gathered), rays


def _one_channel(values) -> bool:
    """Whether ``(..., C)`` values hold one channel, or three equal ones."""
    return values.shape[-1] == 1 or (
        np.array_equal(values[..., 0], values[..., 1]) and np.array_equal(values[..., 0], values[..., 2])
    )


def _own_table(table, idx, heights: int):
    """An object's rows of the scene's light-bounce table, ``(V, H, N)`` (grey) or ``(V, H, N,
    3)`` float32; None without a table."""
    if table is None or not heights:
        return None
    own = table[idx].reshape(len(idx), heights, -1, table.shape[2])
    return np.ascontiguousarray(own[..., 0] if own.shape[3] == 1 else own, dtype=np.float32)


AF = register(AllFrequency())
AF_INTERREFLECTED = register(AllFrequencyInterreflected())
