"""Glossy transfer for the Principled BSDF: interreflected diffuse SH vectors plus per-vertex
transfer matrices of the self-shadowed incident light, relit toward a view through the
specular lobe (Sloan, Kautz and Snyder 2002, section 6), the matrices compressed by clustered
PCA (Sloan et al. 2003).

- Diffuse: :mod:`.interreflected`'s transfer (bounces as the bake asks), weighted at relighting
  by ``(1 - metallic)(1 - max_rgb E_dielectric(mu_o))`` (the specular layer on top).
- Specular: ``T`` (incident light through self-shadowing, and what the occluders' diffuse
  surfaces reflect into the blocked directions) at the glossy band limit (``options['glossy_lmax']``; 'AUTO' takes the lowest
  at which the roughest-to-sharpest material's lobe keeps its response to the World's light
  within the bake's target, :func:`.brdf.band_limit`, capped at :data:`AUTO_LMAX_CAP`),
  packed and compressed by CPCA to the smallest storage whose error on ``T L`` over the World's
  light at 8 rotations is within half the target.
- Relighting: per cluster the CPU applies the mean and basis matrices to the rotated light, a
  vertex sums its weights, and the lobe of :func:`.brdf.lobe_table` is evaluated about
  the view's reflection (:mod:`.matrices`).

The package (the Principled BSDF's lobes are :mod:`prt_addon.principled`): :mod:`.matrices` (transfer matrices,
view terms), :mod:`.cpca` (clustered PCA), :mod:`.glossy_cpca` (the codec), :mod:`.specular`
(the 'specular' effect Auto measures), ``glossy.glsl``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
import weakref

import numpy as np

from ... import prefilter, raytrace, reasons, sh, transfer, windowing
from ... import principled as brdf
from ...bases.sh import SHLighting
from ...progress import report as progress_report
from ...reasons import Reason
from .. import register
from ..allfreq.cube_bits import bit_texels, bits_as_texels
from ..diffuse import IRRADIANCE_GLSL, SHVectorMethod
from ..diffuse.interreflected import scene_transfer
from ..protocol import GPULighting, GPUPayload, Transfer, bands
from . import bounces, cpca, glossy_cpca, specular, turns
from . import matrices as gt
from . import sharp as sharp_mod
from .glossy_cpca import GlossyValues
from .turns import block_texels

__all__ = ["Glossy", "specular", "SPECULAR", "AUTO_LMAX_CAP", "AUTO_LMAX_MIN", "MAX_LMAX", "SHARP_ROUGHNESS"]

#: The specular inputs per row (after Base Color), as ``bridge.materials.DEFAULT_SPECULAR``.
SPECULAR = ("metallic", "roughness", "ior", "specular_ior_level", "tint_r", "tint_g", "tint_b")
#: What a vertex without a material gets: Blender's default grey and no specular layer (Cycles
#: draws a slot without a material as a plain diffuse surface).
DEFAULT_ALBEDO = (0.8, 0.8, 0.8)
DEFAULT_SPECULAR = (0.0, 0.5, 1.5, 0.0, 1.0, 1.0, 1.0)
#: The highest band limit 'AUTO' takes for the matrices ((lmax + 1)^4 floats a vertex before
#: compression), and the highest allowed by hand.
AUTO_LMAX_CAP = 6
#: Materials below this roughness (or below what the band limit holds, where that is rougher)
#: reflect the World through the prefiltered lookup alone, shadowed by the bits, and the scene
#: through the SH lobe at their roughness or the band limit's sharpest, whichever is rougher
#: (.sharp). Chosen against Cycles: gold Suzanne at 0.4 is closer so than through the SH lobe
#: (metal_split.md, glossy_cycles.md), so is the WaterBottle's body at 0.35 in F12
#: (gltf_model.md); at 0.6 the lookup was three times worse than the SH lobe.
SHARP_ROUGHNESS = 0.45
#: The adaptive detail pool a glossy bake has at least (``TransferMethod.detail_pool``): its
#: reflections' visibility is each vertex's, interpolated to the pixels, so detail shows in every
#: reflection. Measured on the glTF WaterBottle under forest.exr (2,549 vertices, F12 against
#: Cycles at 256 samples, `benchmarks/gltf_model.py`): the default pool of 4,096 left 24% / 21%
#: relative RMSE and 14% / 11% median error, 8,192 18% / 19% and 10% / 8.5%, 16,384 20% / 19%
#: and 9% / 8%. Its bake, in one run of each on a quiet machine: 36.3 s unrefined, 33.1 s with
#: 4,096, 36.5 s with 8,192, 56.6 s with 16,384 (the benchmark's own: 43.2 s before, 52.0 s).
DETAIL_POOL = 8192
#: The lowest band limit 'AUTO' takes: the matrices carry the shadowing as well as the lobe, and
#: below 4 bands the shadows in the reflections blur away (measured against Cycles: gold at
#: roughness 0.8 under sunset.exr at glossy lmax 2, which the lobe alone asks for, missed by
#: 17.4%, more than the diffuse bake's 16.8%).
AUTO_LMAX_MIN = 4
MAX_LMAX = 8
#: CPCA (clusters, vectors) tried, cheapest storage first for the mesh at hand.
CPCA_CANDIDATES = ((1, 4), (8, 4), (16, 8), (32, 8), (64, 8), (64, 16), (128, 16), (256, 16), (256, 24))

OPTIONS = {
    "glossy_lmax": "AUTO",  # band limit of the transfer matrices, or 'AUTO'
    "cpca_target": "AUTO",  # relative error of T L the compression may add ('AUTO': half the bake's target)
    "sharp_reflections": True,  # the World looked up per pixel, alone below SHARP_ROUGHNESS (.sharp)
    "diffuse_regions": True,  # regions whose specular part is under the target: drawn diffuse
}


reasons.add_wording(
    {
        "glossy_regions": (
            "object {object!r}: {glossy} of its {regions} material regions get glossy transfer; the others are"
            " drawn diffuse (their specular reflection changes them by at most {effect:.1%}, under {limit:.1%})"
        ),
        "glossy_lmax_auto": (
            "glossy band limit {lmax}: the roughest-to-sharpest lobe (roughness {roughness:.2f}) keeps its"
            " response within {error:.1%} of the target {target:.1%}"
        ),
        "glossy_lmax_capped": (
            "glossy band limit {lmax} (the most Auto takes; roughness {roughness:.2f} would need more: lobe"
            " error {error:.1%})"
        ),
        "glossy_lmax_floor": (
            "glossy band limit {lmax}, the fewest Auto takes: the lobe alone needs {needed}, but the matrices"
            " carry the shadows in the reflections too"
        ),
        "glossy_lmax_diffuse_order": "glossy band limit {lmax}: the bake's lmax (bounced light is known to it)",
        "cpca_chosen": (
            "{clusters} clusters x {vectors} vectors: the smallest storage whose shading error ({error:.2%})"
            " is within {target:.1%}; {before_mb:.1f} MB of matrices stored in {after_mb:.2f} MB"
        ),
        "cpca_missed": (
            "{clusters} clusters x {vectors} vectors, the largest tried, still add {error:.2%} (target"
            " {target:.1%}); {before_mb:.1f} MB of matrices stored in {after_mb:.2f} MB"
        ),
        "roughness_clamped": (
            "object {object!r}: roughness {roughness:.2f} is sharper than glossy lmax {lmax} holds; it is"
            " drawn as roughness {clamped:.2f} (sharp reflections are off)"
        ),
        "sharp_reflections": (
            "roughness {roughness:.2f}: the World's reflection is a prefiltered lookup where the"
            " lobe points, shadowed by {grid} x {grid} visibility bits a cube face; the scene's"
            " reflection at its own roughness or {clamped:.2f} (what glossy lmax {lmax} holds),"
            " whichever is rougher"
        ),
    }
)


#: The environments prefiltered so far: id(image) -> (weak reference to it, its levels).
_LEVELS: dict = {}


def prefiltered_environment(image) -> prefilter.Prefiltered:
    """The environment ``image`` ``(H, W, 3)`` prefiltered for sharp reflections
    (:func:`prefilter.prefilter`, non-finite and negative pixels as 0), made once per image
    array: a sharp bake makes it (in its worker, at the end of its compute) so that the first
    draw finds it made. Thread-safe in effect (a race makes it twice, never wrong)."""
    ident = id(image)
    entry = _LEVELS.get(ident)
    if entry is not None and entry[0]() is image:
        return entry[1]
    clean = np.nan_to_num(np.asarray(image, dtype=np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    levels = prefilter.prefilter(np.maximum(clean, 0.0))
    try:
        ref = weakref.ref(image, lambda _ref, ident=ident: _LEVELS.pop(ident, None))
    except TypeError:  # not weakly referable (a list): not kept
        return levels
    _LEVELS[ident] = (ref, levels)
    return levels


@dataclasses.dataclass(frozen=True)
class GlossyLighting(SHLighting):
    """The World for glossy relighting: its SH coefficients (:class:`SHLighting`) and, made on
    first need and shared by its scaled copies, the environment prefiltered for sharp
    reflections (:func:`prefilter.prefilter`)."""

    image: np.ndarray | None = dataclasses.field(default=None, repr=False, compare=False)
    scale: float = 1.0
    cache: dict = dataclasses.field(default_factory=dict, repr=False, compare=False)

    def scaled(self, factor: float) -> GlossyLighting:
        return GlossyLighting(self.coeffs * float(factor), self.image, self.scale * float(factor), self.cache)

    def prefiltered_texels(self) -> tuple[np.ndarray, np.ndarray]:
        """The levels for the GPU (cached): every level's texels row by row, one after another
        ``(N, 4)`` float32 (rgb), and per level ``(offset, width, height, roughness)``."""
        key = ("texels", self.scale)
        if key not in self.cache:
            levels = self.prefiltered()
            parts, info, offset = [], [], 0
            for level, r in zip(levels.levels, levels.roughness, strict=True):
                h, w = level.shape[:2]
                part = np.zeros((h * w, 4), dtype=np.float32)
                part[:, :3] = level.reshape(-1, 3)
                parts.append(part)
                info.append((offset, w, h, r))
                offset += h * w
            self.cache[key] = (np.concatenate(parts), np.array(info, dtype=np.float32))
        return self.cache[key]

    def prefiltered(self) -> prefilter.Prefiltered:
        if self.image is None:
            raise ValueError("sharp reflections need the World's image; this lighting has none")
        if "levels" not in self.cache:
            self.cache["levels"] = prefiltered_environment(self.image)
        key = ("scaled", self.scale)
        if key not in self.cache:
            levels = self.cache["levels"]
            self.cache[key] = prefilter.Prefiltered(
                tuple((level * np.float32(self.scale)).astype(np.float32) for level in levels.levels),
                levels.roughness,
            )
        return self.cache[key]

    @staticmethod
    def lookup_rotation(rotation) -> np.ndarray:
        """``Q`` ``(3, 3)``: the World seen toward ``d`` is the image toward ``Q d`` (a Mapping
        node's Z rotation in radians, or a lookup rotation as :meth:`SHLighting.rotated` takes)."""
        if np.ndim(rotation) == 2:
            return np.asarray(rotation, dtype=np.float64)
        return sh.mapping_node_rotation(float(rotation)).T


def principled(row) -> brdf.Principled:
    """A material row (Base Color, then :data:`SPECULAR`) as :class:`.brdf.Principled`."""
    return brdf.Principled.from_row(row)


def _triangle_rows(scene) -> np.ndarray:
    """Each triangle's material row: Base Color, then :data:`SPECULAR` ``(T, 10)`` float64."""
    albedo = np.asarray(scene.surface["albedo"], dtype=np.float64)
    inputs = scene.surface.get("specular")
    if inputs is None:  # a scene gathered without specular inputs: a new Principled BSDF's
        inputs = np.tile(DEFAULT_SPECULAR, (len(albedo), 1))
    return np.concatenate([albedo, np.asarray(inputs, dtype=np.float64)], axis=1)


def _vertex_materials(scene, idx, *, albedo: bool = False) -> tuple:
    """Each vertex's material row (that of the first triangle using it) as indices into the
    unique rows: ``(V,) int32``, ``(M, 10)`` float64; with ``albedo``, also each row's mean
    Base Color over its vertices ``(M, 3)`` (the rows themselves are lobes: a textured Base
    Color's is left out)."""
    rows = _triangle_rows(scene)
    tris = scene.triangles
    first = np.full(len(scene.points), len(tris), dtype=np.int64)
    np.minimum.at(first, tris.ravel(), np.repeat(np.arange(len(tris)), 3))
    owner = first[idx]
    fallback = np.concatenate([DEFAULT_ALBEDO, DEFAULT_SPECULAR])  # a vertex of no triangle
    padded = np.concatenate([rows, fallback[None]])
    picked = brdf.lobe_rows(padded[owner])  # a textured Base Color: one lobe per material
    unique, inverse = np.unique(np.round(picked, 6), axis=0, return_inverse=True)
    inverse = inverse.reshape(-1).astype(np.int32)
    if not albedo:
        return inverse, unique
    count = np.maximum(np.bincount(inverse, minlength=len(unique)), 1)
    colour = padded[owner][:, :3]
    means = np.stack([np.bincount(inverse, weights=colour[:, c], minlength=len(unique)) for c in range(3)], 1)
    return inverse, unique, means / count[:, None]


def _probe_lights(environment, lmax: int) -> np.ndarray:
    """``(n, 3 R)`` SH lights CPCA's error is measured under, rotation by rotation with its 3
    colour channels side by side: the World's at 8 rotations, or a sky and 8 suns without one
    (white)."""
    if environment is not None:
        coeffs = sh.project_equirect(environment, lmax)
        cols = [sh.rotation_matrix_z(k * np.pi / 4, lmax) @ coeffs for k in range(8)]
        return np.concatenate(cols, axis=1)
    dirs = transfer.hemisphere_fibonacci(8)
    out = sh.evaluate_basis(dirs, lmax).T * 10.0
    out[0] += 2.0 * math.sqrt(math.pi)
    return np.repeat(out, 3, axis=1)


def _matrix_probes(lights: np.ndarray, n: int) -> np.ndarray:
    """``(n n, n P)``: the linear map from a row-major flattened ``n x n`` matrix to its
    products ``T L`` with each probe light."""
    p = lights.shape[1]
    out = np.zeros((n, n, n, p))
    out[np.arange(n), :, np.arange(n), :] = lights[None, :, :]
    return out.reshape(n * n, n * p)


def bounce_rows(points, triangles, albedo, diffuse):
    """``bounced(prim, u, v, directions)`` for :func:`.matrices.transfer_matrices`: the
    SH transfer of the radiance a hit sends back, ``albedo / pi`` times the diffuse transfer
    interpolated at the hit, ``(N, n)`` where every albedo is grey and the transfer scalar, else
    per channel ``(N, n, 3)`` (the matrices are then per channel too); 0 on the back of a
    triangle, as the diffuse bounces. ``albedo`` ``(T, 3)``: what each triangle reflects
    (:func:`prt_addon.principled.bounce_albedo`: a metal its specular colour). The returned
    callable's ``channels`` says which (1 or 3), its ``width`` ``n``. A corner the diffuse transfer says sees almost
    no light while another corner does (one sunk inside another surface) is left out of the
    interpolation (:func:`.bounces.lit_weights`)."""
    tris = np.asarray(triangles, dtype=np.int64)
    p = np.asarray(points, dtype=np.float64)
    face = np.cross(p[tris[:, 1]] - p[tris[:, 0]], p[tris[:, 2]] - p[tris[:, 0]])
    rho = np.asarray(albedo, dtype=np.float64).reshape(-1, 3) / math.pi  # (T, 3)
    t = np.asarray(diffuse, dtype=np.float64)
    grey = t.ndim == 2 and (len(rho) == 0 or float(np.ptp(rho, axis=1).max()) <= 1e-9)
    seen = np.maximum((t[:, 0] if t.ndim == 2 else t[:, 0].mean(axis=1)) if len(t) else np.zeros(0), 0.0)

    black = ~(rho > 0.0).any(axis=1) if len(rho) else np.zeros(0, dtype=bool)  # reflects nothing

    def bounced(prim, u, v, directions):
        prim = np.asarray(prim, dtype=np.int64)
        shape = (len(prim), t.shape[1]) if grey else (len(prim), t.shape[1], 3)
        out = np.zeros(shape, dtype=np.float32)
        front = np.einsum("ij,ij->i", np.asarray(directions, dtype=np.float64), face[prim]) < 0.0
        keep = np.flatnonzero(front & ~black[prim])  # the others' rows are 0: not made
        if not len(keep):
            return out
        hit, corners = prim[keep], tris[prim[keep]]
        uk, vk = np.asarray(u)[keep], np.asarray(v)[keep]
        bary = bounces.lit_weights(np.stack([1.0 - uk - vk, uk, vk], axis=1), seen[corners])
        if t.ndim == 3:  # (N, n, 3): rho per channel times its transfer
            rows = np.einsum("nk,nkic->nic", bary, t[corners]) * rho[hit][:, None, :]
        elif grey:
            rows = np.einsum("nk,nki->ni", bary, t[corners]) * rho[hit, :1]
        else:
            rows = np.einsum("nk,nki->ni", bary, t[corners])[:, :, None] * rho[hit][:, None, :]
        out[keep] = rows
        return out

    bounced.channels = 1 if grey else 3
    bounced.width = t.shape[1]
    return bounced


#: Vertices the compression error is measured on (a fixed random subset of larger meshes).
ERROR_ROWS = 4096


def apply_packed(packed: np.ndarray, lights: np.ndarray) -> np.ndarray:
    """``T L`` of packed matrices ``(V, C n n)`` (``C`` 1: one matrix; 3: one per colour
    channel, channel-major) under the lights ``(n, 3 R)`` (:func:`_probe_lights`' layout; a
    scalar matrix applies to every column): ``(V, n, 3 R)`` float64."""
    light = np.asarray(lights, dtype=np.float64)
    n = len(light)
    channels = packed.shape[1] // (n * n)
    mats = np.asarray(packed, dtype=np.float64).reshape(-1, channels, n, n)
    if channels == 1:
        return mats[:, 0] @ light
    per = light.reshape(n, -1, 3)
    out = np.stack([mats[:, c] @ per[:, :, c] for c in range(3)], axis=-1)
    return out.reshape(len(mats), n, 3 * per.shape[1])


def matrix_error(
    packed: np.ndarray, model: cpca.CPCA, lights: np.ndarray, rows: np.ndarray, exact=None, floor: float = 0.0
) -> float:
    """Relative RMSE of ``T L`` over the lights ``(n, 3 R)`` between the matrices ``packed``
    ``(V, C n n)`` and their CPCA reconstruction, on the vertices ``rows``: for scalar
    matrices the same as :func:`.cpca.shading_error` with :func:`_matrix_probes`, without
    multiplying by its zeros. ``exact``: ``apply_packed(packed[rows], lights)`` when the caller
    has it (one CPCA choice measures many fits on the same rows). ``floor``: a squared norm
    added to the exact products' (the light the matrices leave to the lookups,
    :func:`open_light`)."""
    exact = apply_packed(packed[rows], lights) if exact is None else exact
    approx = apply_packed(model.reconstruct(rows), lights)
    total = math.sqrt(float(np.sum(exact * exact)) + float(floor))
    return float(np.linalg.norm(approx - exact) / max(total, 1e-300))


#: Directions (a Fibonacci sphere) of :func:`open_light`'s quadrature.
OPEN_DIRECTIONS = 2048


def open_light(normals: np.ndarray, lights: np.ndarray, lmax: int, *, chunk: int = 2048) -> np.ndarray:
    """``(V,)`` float64: per unit normal ``(V, 3)``, the squared norm over the lights ``(n, 3 R)``
    of the light that reaches an unoccluded vertex, ``sum_p integral over n . w > 0 of L_p(w)^2
    dw`` (the SH lights evaluated on :data:`OPEN_DIRECTIONS` directions). For a vertex whose
    matrix holds the blocked directions' light alone (the World through the lookup), this is the
    light its matrix is measured against: a matrix error relative to the blocked light alone
    would spend clusters on light the lookups outweigh."""
    directions = windowing.fibonacci_sphere(OPEN_DIRECTIONS)
    values = sh.evaluate_basis(directions, lmax) @ np.asarray(lights, dtype=np.float64)  # (D, P)
    power = (values * values).sum(axis=1) * (4.0 * np.pi / OPEN_DIRECTIONS)  # (D,)
    normals = np.asarray(normals, dtype=np.float64)
    out = np.empty(len(normals))
    for s in range(0, len(normals), chunk):
        out[s : s + chunk] = (normals[s : s + chunk] @ directions.T > 0.0) @ power
    return out


def _open_norms(normals, alone, lights, lmax: int) -> np.ndarray:
    """:func:`compress`'s ``open_norms`` for matrices at ``normals`` ``(V, 3)``: the
    :func:`open_light` of the rows ``alone`` ``(V,)`` (their World through the lookup alone),
    zero elsewhere."""
    out = np.zeros(len(alone))
    if np.any(alone):
        out[alone] = open_light(normals[alone], lights, lmax)
    return out


def compress(
    packed: np.ndarray, lights: np.ndarray, target: float, seed: int = 0, checkpoint=None, open_norms=None
):
    """CPCA of packed matrices at the smallest total storage (weights plus tables) whose error
    on ``T L`` over the lights ``(n, P)`` is within ``target`` (:func:`matrix_error` on up to
    :data:`ERROR_ROWS` vertices; the largest candidate when none is): ``(model, error,
    tried)``, ``tried`` the ``(clusters, vectors, error)`` fitted.

    Where storing every matrix whole (a cluster per vertex, no vectors: exact) is smaller than
    the largest candidate, as on a small mesh, it replaces the candidates larger than it.

    ``open_norms`` ``(V,)``: per vertex, light its matrix leaves to the lookups
    (:func:`open_light`, zero where the matrix holds all its light); the error is relative to
    the exact products and that light together.

    ``checkpoint()``, when given, is called before each fit (a cancelled bake raises there)."""
    v, d = packed.shape

    def storage(kn):
        return v * (4 * kn[1] + 4) + 4 * kn[0] * (kn[1] + 1) * d

    sized = sorted({(min(k, v), min(n, d)) for k, n in CPCA_CANDIDATES}, key=lambda kn: (storage(kn), kn))
    whole = (v, 0)
    if storage(whole) < storage(sized[-1]):  # exact and smaller than the larger candidates
        sized = [kn for kn in sized if storage(kn) < storage(whole)] + [whole]
    # bisection over the candidates by storage (the error falls as storage grows, not strictly:
    # the answer is a candidate within the target with none cheaper among those tried)
    tried, fits = [], {}
    rows = np.arange(v)
    if v > ERROR_ROWS:
        rows = np.sort(np.random.default_rng(seed).choice(v, ERROR_ROWS, replace=False))
    exact = apply_packed(packed[rows], lights)  # every fit is measured on these rows
    floor = 0.0 if open_norms is None else float(np.sum(np.asarray(open_norms, dtype=np.float64)[rows]))
    space, directions = _fit_space(packed, lights, target, rows, seed, checkpoint, exact, floor)
    data = packed if space is None else space.project(packed)
    # k-means on the rows' top principal directions (cpca.fit's cluster_rows), where known
    clustering = None
    if directions is not None:
        clustering = directions.project(packed)[:, :CLUSTER_RANK] if space is None else data[:, :CLUSTER_RANK]

    def fitted(i):
        """A fit of candidate ``i``: a larger fit's truncation where one has its clusters and
        more vectors and that is within the target (the leading vectors of each cluster's PCA
        are the smaller fit's, up to the refinement's moves), else a fit started from that
        fit's clusters, else from k-means."""
        k, n = sized[i]
        larger = [fits[j][0] for j in sorted(fits) if sized[j][0] == k and sized[j][1] > n]
        if larger:
            big = larger[0]
            cut = cpca.CPCA(
                means=big.means,
                bases=np.ascontiguousarray(big.bases[:, :n]),
                cluster=big.cluster,
                weights=np.ascontiguousarray(big.weights[:, :n]),
            )
            error = matrix_error(packed, cut, lights, rows, exact, floor)
            if error <= target:
                return cut, error
            model = cpca.fit(data, k, n, seed=seed, assign=big.cluster)
        else:
            model = cpca.fit(data, k, n, seed=seed, cluster_rows=clustering)
        model = model if space is None else space.lift(model)
        return model, matrix_error(packed, model, lights, rows, exact, floor)

    def attempt(i):
        if i not in fits:
            if checkpoint is not None:
                checkpoint()
            if sized[i] == whole:
                model = cpca.CPCA(
                    means=np.ascontiguousarray(packed, dtype=np.float32),
                    bases=np.zeros((v, 0, d), dtype=np.float32),
                    cluster=np.arange(v, dtype=np.int32),
                    weights=np.zeros((v, 0), dtype=np.float32),
                )
                fits[i] = (model, matrix_error(packed, model, lights, rows, exact, floor))
            else:
                fits[i] = fitted(i)
            tried.append((fits[i][0].n_clusters, fits[i][0].n_vectors, fits[i][1]))
        return fits[i][1] <= target

    lo, hi = 0, len(sized) - 1
    if not attempt(hi):
        return (*fits[hi], tried)
    while lo < hi:
        mid = (lo + hi) // 2
        if attempt(mid):
            hi = mid
        else:
            lo = mid + 1
    return (*fits[hi], tried)


#: Rows at least this long are fitted in a global subspace (:func:`_fit_space`): its top
#: directions to this rank at most (one randomized range finder), the fewest of them (from
#: :data:`SUBSPACE_MIN` up, doubling) whose truncation alone costs at most a third of the target.
SUBSPACE_ABOVE = 2048
SUBSPACE_RANK = 768
SUBSPACE_MIN = 192
#: Long rows are clustered (k-means, before the refinement) on their projection on this many
#: top principal directions (``cpca.fit``'s ``cluster_rows``). Measured on gold Suzanne's
#: matrices (7,958 x 7,203, roughness 0.4 under forest.exr): 256 clusters' k-means 18 times
#: faster, the fits' error within 0.3% of clustering on the rows themselves.
CLUSTER_RANK = 192


def _fit_space(packed, lights, target: float, rows, seed: int, checkpoint, exact=None, floor: float = 0.0):
    """``(space, directions)``: the global subspace CPCA is fitted in (:class:`.cpca.Subspace`),
    or None where the rows are short, the mesh small, or no rank up to :data:`SUBSPACE_RANK`
    keeps the truncation within a third of ``target`` (the fit's error adds to it in
    quadrature): fitted as they are; ``directions`` the top principal directions found (None
    where none were sought), which the clustering reads whether or not the fit is in them."""
    v, d = packed.shape
    top = min(SUBSPACE_RANK, min(v, d) // 2)
    if d < SUBSPACE_ABOVE or top < SUBSPACE_MIN:
        return None, None
    if checkpoint is not None:
        checkpoint()
    space = cpca.subspace(packed, top, seed=seed, power_iterations=0)
    rank, probed = SUBSPACE_MIN, packed[rows]  # the truncation measured on the error rows only
    while True:
        part = cpca.Subspace(space.mean, space.basis[:rank])
        error = matrix_error(probed, part.as_model(probed), lights, np.arange(len(rows)), exact, floor)
        if error <= target / 3.0:
            return part, space
        if rank >= len(space.basis):
            return None, space
        rank = min(2 * rank, len(space.basis))


def _compressed(
    matrices: np.ndarray, lights: np.ndarray, target: float, checkpoint, keep=None, open_norms=None
) -> tuple:
    """:func:`compress` of one object's matrices ``(V', n, n)`` or ``(V', 3, n, n)``: ``(model,
    its reasons, the options it resolves)``; ``keep`` ``(V,)`` bool: the vertices the rows are
    of, the others given none (:func:`.cpca.spread`); ``open_norms``: :func:`compress`'s."""
    v = len(matrices)
    model, error, _ = compress(
        matrices.reshape(v, -1), lights, target, checkpoint=checkpoint, open_norms=open_norms
    )
    fitted = model.n_clusters  # what the reasons say: the zero cluster of spread() is no fit
    if keep is not None:
        model = cpca.spread(model, keep)
    sizes = {
        "before_mb": 4.0 * matrices.size / 1e6,
        "after_mb": (len(model.cluster) * model.nbytes_per_vertex + model.table_nbytes) / 1e6,
        "clusters": int(fitted),
        "vectors": int(model.n_vectors),
        "error": float(error),
        "target": float(target),
    }
    reasons = [Reason("cpca_chosen" if error <= target else "cpca_missed", sizes)]
    record = {
        "cpca_target": float(target),
        "cpca_error": float(error),
        "clusters": int(fitted),
        "vectors": int(model.n_vectors),
        "matrices_mb": sizes["before_mb"],
        "compressed_mb": sizes["after_mb"],
    }
    return model, reasons, record


def transferred(model: cpca.CPCA, light: np.ndarray, n: int) -> np.ndarray:
    """``T L`` per vertex ``(V, n, 3)`` float64 from the compressed matrices (one per vertex, or
    one per vertex and colour channel): each cluster's mean and basis matrices applied to
    ``light`` ``(n, 3)`` once, then each vertex's weights."""
    k, nv, _ = model.bases.shape
    light = np.asarray(light, dtype=np.float64)[:n]
    means = apply_packed(model.means, light)  # (K, n, 3)
    bases = apply_packed(model.bases.reshape(k * nv, model.means.shape[1]), light).reshape(k, nv, n, 3)
    out = means[model.cluster]
    if nv:
        order = np.argsort(model.cluster, kind="stable")
        bounds = np.searchsorted(model.cluster[order], np.arange(k + 1))
        for c in range(k):
            members = order[bounds[c] : bounds[c + 1]]
            if len(members):
                out[members] += (
                    model.weights[members].astype(np.float64) @ bases[c].reshape(nv, -1)
                ).reshape(-1, n, 3)
    return out


def stacked_tables(model: cpca.CPCA, n: int) -> np.ndarray:
    """The cluster tables for :meth:`Glossy.gpu_lighting`'s products: every mean and basis
    matrix's rows stacked and transposed, ``(n, K (n' + 1) n)`` float32, or ``(3, n, ...)`` for
    matrices per colour channel."""
    k, nv = model.n_clusters, model.n_vectors
    channels = model.means.shape[1] // (n * n)
    stacked = np.concatenate(
        [model.means.reshape(k, 1, -1), model.bases.reshape(k, nv, model.means.shape[1])], axis=1
    ).reshape(k * (nv + 1), channels, n, n)
    stacked = stacked.transpose(1, 0, 2, 3).reshape(channels, -1, n).transpose(0, 2, 1)
    return np.ascontiguousarray(stacked[0] if channels == 1 else stacked, dtype=np.float32)


def material_texels(materials, lmax: int, sharp=None, alone=None) -> tuple[np.ndarray, int, int, int]:
    """The shader's ``material_tex`` (``glossy.glsl`` has the layout): the
    view-cosine grid, the lobe's local directions, and per material row and cosine its albedo,
    Metallic, dielectric albedo and zonal weights, then with ``sharp`` (:class:`GlossyValues`'
    own roughness per material, or -1) the lookups' turns from ``R`` toward the normal at that
    roughness and at the SH lobe's (:attr:`brdf.LobeTable.lookup_turn`), the albedo at that
    roughness and the roughness, the SH lobe's roughness in the first zonal weight's fourth
    component, and in
    the dielectric albedo's fourth component ``alone`` (1 where the World is the lookup alone). Returns
    the texels and the texel counts per material and cosine, of the grid, and of the
    directions."""
    tables = [brdf.row_lobe_table(tuple(float(x) for x in row), lmax) for row in materials]
    directions = brdf.lobe_directions(lmax)
    n_dirs = len(directions)
    m_texels = 2 + n_dirs * (lmax + 1) + 2 * (sharp is not None)
    rows = np.zeros((len(tables), len(brdf.MU_GRID), m_texels, 4), dtype=np.float32)
    for m, table in enumerate(tables):
        rows[m, :, 0, :3] = table.albedo
        rows[m, :, 0, 3] = materials[m, 3]
        rows[m, :, 1, :3] = table.dielectric
        if alone is not None:  # 1: the World is the lookup alone, 0: the lookup adds detail (.sharp)
            rows[m, :, 1, 3] = float(alone[m])
        rows[m, :, 2 : 2 + n_dirs * (lmax + 1), :3] = table.weights.reshape(
            len(brdf.MU_GRID), n_dirs * (lmax + 1), 3
        )
        if sharp is not None:
            rows[m, :, 2, 3] = materials[m, 4]  # the SH lobe's roughness (.sharp.blocked_scale)
            rows[m, :, -1, 3] = sharp[m]
            rows[m, :, -2, 1] = table.lookup_turn  # the mean direction does not depend on lmax
            if sharp[m] >= 0.0:  # its own roughness's lookup: where it reads, its albedo
                row = tuple(float(x) for x in materials[m])
                own = brdf.row_lobe_table(row[:4] + (float(sharp[m]),) + row[5:], 0)
                rows[m, :, -2, 0] = own.lookup_turn  # (.sharp.lookup_reflect)
                rows[m, :, -1, :3] = own.albedo
    mu_texels = math.ceil(len(brdf.MU_GRID) / 4)
    grid = np.zeros(4 * mu_texels, dtype=np.float32)
    grid[: len(brdf.MU_GRID)] = brdf.MU_GRID
    header = np.zeros((mu_texels + n_dirs, 4), dtype=np.float32)
    header[:mu_texels] = grid.reshape(-1, 4)
    header[mu_texels:, :3] = directions
    return np.concatenate([header, rows.reshape(-1, 4)]), m_texels, mu_texels, n_dirs


def auto_glossy_lmax(materials: np.ndarray, power, target: float, asked) -> tuple[int, float]:
    """The matrices' band limit for these material rows and lighting band powers, and the
    lobe's truncation error there (normal view; NaN when set by hand)."""
    if asked != "AUTO":
        return int(asked), float("nan")
    roughness = float(np.min(materials[:, 4])) if len(materials) else 0.5
    return brdf.band_limit(roughness, power, target, lmax_cap=AUTO_LMAX_CAP)


def band_powers(environment) -> np.ndarray:
    """The lighting's band powers to band 24 (:func:`.brdf.band_power`), or those
    of a white-noise light without an environment."""
    if environment is None:
        return np.ones(25) * (2 * np.arange(25) + 1)
    return brdf.band_power(sh.project_equirect(environment, 24))


def regions_for(name: str, rows: np.ndarray, albedo, settings, options, coeffs=None) -> tuple:
    """Which of an object's material rows (regions) get glossy transfer, the rows as drawn, and
    the reason: ``(modelled (M,) bool, rows (M, 10), reasons)``.

    Where some regions need their specular reflection and others do not
    (:func:`.specular.glossy_regions`, under the World), the others are drawn as diffuse
    transfer draws them: their rows lose the specular layer (Metallic and Specular IOR Level 0),
    and their vertices hold no matrices. Every region is modelled when all or none need it, with
    ``diffuse_regions`` off, or without a World to measure under. ``albedo`` ``(M, 3)``: each
    row's mean Base Color, which the measure weighs the specular part against; ``coeffs``: the
    World in SH to :data:`.matrices.EFFECT_LMAX` when the caller has it.
    """
    modelled = np.ones(len(rows), dtype=bool)
    if not options["diffuse_regions"] or len(rows) < 2 or settings.environment is None:
        return modelled, rows, []
    coeffs = sh.project_equirect(settings.environment, gt.EFFECT_LMAX) if coeffs is None else coeffs
    measured = np.asarray(rows, dtype=np.float64).copy()
    measured[:, :3] = albedo
    need, effect = specular.glossy_regions(measured, coeffs, settings.target)
    if need.all() or not need.any():
        return modelled, rows, []
    drawn = rows.copy()
    drawn[~need, 3] = 0.0  # Metallic
    drawn[~need, 6] = 0.0  # Specular IOR Level: no specular layer
    values = {
        "object": name,
        "glossy": int(need.sum()),
        "regions": len(rows),
        "effect": float(np.nanmax(effect[~need], initial=0.0)),
        "limit": specular.GLOSSY_SHARE * float(settings.target),
    }
    return need, drawn, [Reason("glossy_regions", values)]


@dataclasses.dataclass
class _ObjectPlan:
    """What one object's glossy bake models: each vertex's material row, the rows as drawn
    (clamped to the band limit, diffuse regions without their specular layer), each row's own
    roughness where it reflects through sharp lookups (else -1), which rows are modelled, the
    band limit and the reasons."""

    material: np.ndarray
    rows: np.ndarray
    own: np.ndarray
    alone: np.ndarray
    modelled: np.ndarray
    lmax: int
    lobe_error: float
    why: list
    warnings: list
    regions: list

    @classmethod
    def of(cls, name, scene, idx, settings, options, power, coeffs=None) -> _ObjectPlan:
        material, rows, albedo = _vertex_materials(scene, idx, albedo=True)
        modelled, rows, regions = regions_for(name, rows, albedo, settings, options, coeffs)
        lmax, lobe_error, clamped, own_rows, alone_rows, why, warnings = band_limit_for(
            name, rows[modelled], power, settings, options
        )
        rows = rows.copy()
        rows[modelled] = clamped
        own = np.full(len(rows), -1.0)
        own[modelled] = own_rows
        alone = np.zeros(len(rows), dtype=bool)
        alone[modelled] = alone_rows
        return cls(material, rows, own, alone, modelled, lmax, lobe_error, why, warnings, regions)

    def lookups(self) -> tuple:
        """``(looks, beyond, grid)``: the vertices that look the World up (:mod:`.sharp`), those
        of them whose World is the lookup alone (their matrices: the blocked light alone), and
        the bits' grid: the finer where any is (the bits shadow the sharp reflection itself), the
        coarser where the lookups only add what is finer than the vertices."""
        own = self.own[self.material]
        looks = (own >= 0.0) & self.modelled[self.material]
        beyond = looks & self.alone[self.material]
        return looks, beyond, sharp_mod.GRID if beyond.any() else sharp_mod.ROUGH_GRID


def _sharp_words(scene, idx, sharp_vertex, tracer, offset, threads, grid) -> tuple:
    """``(words (V, W) uint32 or None, rays)``: the visibility bits on the ``6 x grid x grid``
    cube of the vertices that look the World up (:mod:`.sharp`), zero elsewhere."""
    if not sharp_vertex.any():
        return None, 0
    traced, rays = sharp_mod.trace(
        scene.points[idx[sharp_vertex]],
        scene.normals[idx[sharp_vertex]],
        tracer.occluded,
        n=grid,
        offset=offset,
        threads=threads,
    )
    words = np.zeros((len(idx), traced.shape[1]), dtype=np.uint32)
    words[sharp_vertex] = traced
    return words, rays


def band_limit_for(name: str, rows: np.ndarray, power, settings, options) -> tuple:
    """An object's glossy band limit and its reasons, with its material rows clamped to the
    sharpest roughness that band limit holds: ``(lmax, lobe_error, rows, own, alone, reasons,
    warnings)``, ``own`` ``(M,)`` each row's own roughness, its lookups' (:mod:`.sharp`), where
    those are on, else -1, ``alone`` ``(M,)`` the rows below :data:`SHARP_ROUGHNESS` (or what
    the band limit holds, where that is rougher) whose World is the lookup alone; with the
    lookups off a clamped row gets a warning naming the object."""
    asked = options["glossy_lmax"]
    lmax, lobe_error = auto_glossy_lmax(rows, power, settings.target, asked)
    sharpest = float(rows[:, 4].min()) if len(rows) else 0.5
    if lmax > int(settings.lmax):  # bounced light is known to the diffuse order
        lmax = int(settings.lmax)
        why = [Reason("glossy_lmax_diffuse_order", {"lmax": lmax})]
    elif asked != "AUTO":
        why = [Reason("user")]
    elif lmax < min(AUTO_LMAX_MIN, int(settings.lmax)):
        floor_lmax = min(AUTO_LMAX_MIN, int(settings.lmax))
        why = [Reason("glossy_lmax_floor", {"lmax": floor_lmax, "needed": lmax})]
        lmax = floor_lmax
    else:
        code = "glossy_lmax_auto" if lobe_error <= settings.target else "glossy_lmax_capped"
        why = [
            Reason(
                code,
                {"lmax": lmax, "roughness": sharpest, "error": lobe_error, "target": settings.target},
            )
        ]
    warnings = []
    lookups = bool(options.get("sharp_reflections", True))
    floor = brdf.min_roughness(lmax)
    edge = max(floor, SHARP_ROUGHNESS)
    # every row looks the World up per pixel at its own roughness (.sharp): the lookup alone
    # below the edge, what is finer than the vertices over the SH lobe above it
    own = rows[:, 4].astype(np.float64).copy() if lookups else np.full(len(rows), -1.0)
    alone = (rows[:, 4] < edge - 1e-6) if lookups else np.zeros(len(rows), dtype=bool)
    clamp = rows[:, 4] < floor - 1e-6
    values = {"object": name, "roughness": sharpest, "lmax": lmax, "clamped": floor}
    if clamp.any():
        rows = rows.copy()
        rows[clamp, 4] = floor
    if alone.any():
        why.append(Reason("sharp_reflections", {**values, "grid": sharp_mod.GRID}))
    elif clamp.any():
        warnings.append(Reason("roughness_clamped", values))
        why.append(Reason("roughness_clamped", values))
    return lmax, lobe_error, rows, own, alone, why, warnings


class Glossy(SHVectorMethod):
    name = "GLOSSY"
    label = "Glossy"
    description = (
        "Interreflected diffuse plus glossy reflections of the Principled BSDF (Metallic, Roughness)"
    )
    provides = frozenset({"shadows", "bounces", "specular"})
    codec = glossy_cpca.NAME
    glsl = (IRRADIANCE_GLSL, "glossy.glsl")
    inputs = frozenset({"normals", "albedo", "specular", "occluders", "environment"})
    rays = "intersect"
    uses_samples = True
    scope = "SCENE"
    interreflects = True
    view_dependent = True
    detail_pool = DETAIL_POOL
    order = 60
    enum_number = 6
    OPTIONS = OPTIONS

    def check_options(self, options: dict | None) -> dict:
        merged = super().check_options(options)
        lmax = merged["glossy_lmax"]
        if lmax != "AUTO" and (isinstance(lmax, str) or not 0 <= int(lmax) <= MAX_LMAX):
            raise ValueError(f"glossy_lmax must be 'AUTO' or 0 to {MAX_LMAX}, got {lmax!r}")
        target = merged["cpca_target"]
        if target != "AUTO" and (isinstance(target, str) or not 0.0 < float(target) < 1.0):
            raise ValueError(f"cpca_target must be 'AUTO' or between 0 and 1, got {target!r}")
        for key in ("sharp_reflections", "diffuse_regions"):
            if not isinstance(merged[key], bool):
                raise ValueError(f"{key} must be True or False, got {merged[key]!r}")
        return merged

    def work(self, scene, names, settings) -> int:
        return len(scene.points) + scene.count(names)

    def compute(self, scene, names, settings, *, tracer, progress) -> dict:
        start = time.perf_counter()
        options = self.check_options(settings.options)
        total = self.work(scene, names, settings)
        first = len(scene.points)

        def diffuse_progress(done, _total):
            return progress(done, total) if progress is not None else False

        counter = raytrace.RayCounter(tracer.intersect)
        # every surface bounces what its whole BSDF reflects (a metal its specular colour)
        triangle_rows = _triangle_rows(scene)
        reflects = brdf.bounce_albedo(triangle_rows)
        full, energies = scene_transfer(scene, settings, counter, diffuse_progress, albedo=reflects)
        diffuse_rays, diffuse_seconds = counter.rays, time.perf_counter() - start
        offset = transfer.default_offset(scene.points)
        target = 0.5 * settings.target if options["cpca_target"] == "AUTO" else float(options["cpca_target"])
        out, done = {}, 0
        power = band_powers(settings.environment)
        coeffs = (
            None
            if settings.environment is None
            else sh.project_equirect(settings.environment, gt.EFFECT_LMAX)
        )
        plans = {
            n: _ObjectPlan.of(n, scene, self.sites(scene, n), settings, options, power, coeffs) for n in names
        }
        # a metal occluder reflects the light reaching it along a blocked direction (.bounces)
        top = max(p.lmax for p in plans.values())
        blocked = bounces.BlockedLight(scene, triangle_rows, reflects, full, top, bounce_rows)
        for name in names:
            idx = self.sites(scene, name)
            plan = plans[name]
            material, rows, own, lmax = plan.material, plan.rows, plan.own, plan.lmax
            glossy = plan.modelled[material]  # the vertices that hold matrices
            looks, beyond, grid = plan.lookups()
            start = time.perf_counter()
            counter = raytrace.RayCounter(tracer.intersect)

            def report(count, _total, base=first + done):
                return progress(base + count, total) if progress is not None else False

            bounced = None if settings.bounces == 0 else blocked.for_sites(
                idx[glossy], samples=max(1, int(settings.samples)), offset=offset, threads=settings.threads,
                intersect=counter, cancelled=lambda: report(0, 0),
            )  # fmt: skip
            matrices, _ = gt.transfer_matrices(
                scene.points[idx[glossy]], scene.normals[idx[glossy]], lmax, samples=max(1, int(settings.samples)),
                offset=offset, progress=report, threads=settings.threads, intersect=counter, bounced=bounced,
                direct=~beyond[glossy],  # the World by the lookup alone: the blocked light alone
            )  # fmt: skip
            words, sharp_rays = _sharp_words(scene, idx, looks, tracer, offset, settings.threads, grid)
            counter.rays += sharp_rays
            done += len(idx)
            checkpoint = functools.partial(progress_report, report, len(idx), total)
            lights = _probe_lights(settings.environment, lmax)
            opened = _open_norms(scene.normals[idx[glossy]], beyond[glossy], lights, lmax)
            model, compression, record = _compressed(matrices, lights, target, checkpoint, glossy, opened)
            resolved = dict(
                options, **record, glossy_lmax=int(lmax),
                lobe_error=None if math.isnan(plan.lobe_error) else float(plan.lobe_error),
                sharp=words is not None,  # its materials look the World up (.sharp)
            )  # fmt: skip
            share = len(idx) / max(1, len(scene.points))  # of the diffuse pass
            out[name] = Transfer(
                self.name, settings.lmax,
                GlossyValues(full[idx], model, material, rows, lmax, sharp=own, alone=plan.alone, words=words, grid=grid),
                samples=settings.samples, bounces=len(energies) - 1, rays=int(diffuse_rays * share) + counter.rays,
                seconds=diffuse_seconds * share + time.perf_counter() - start, bounce_energy=energies, options=resolved,
                reasons={
                    "glossy_lmax": plan.why, "compression": compression,
                    **({"regions": plan.regions} if plan.regions else {}),
                },
                warnings=plan.warnings,
            )  # fmt: skip
        if settings.environment is not None and any(t.values.words is not None for t in out.values()):
            prefiltered_environment(settings.environment)  # the first draw finds it made
        return out

    # -- relighting ------------------------------------------------------------------------
    def _order(self, lmax: int, options: dict | None) -> int:
        glossy_lmax = (options or {}).get("glossy_lmax", 0)
        return max(int(lmax), int(glossy_lmax) if glossy_lmax != "AUTO" else 0)

    def project(self, image, lmax: int, options: dict | None = None):
        lighting = super().project(image, self._order(lmax, options), options)
        return GlossyLighting(lighting.coeffs, np.asarray(image, dtype=np.float32))

    def lighting_key(self, lmax: int, options: dict | None = None) -> tuple:
        return super().lighting_key(self._order(lmax, options), options)

    def relight(self, values, lighting, *, rotation: float = 0.0, view=None, surface: dict) -> np.ndarray:
        if view is None:
            raise ValueError("glossy transfer needs a view point (api.relight passes the scene camera)")
        nd = values.diffuse.shape[1]
        lmax_d = math.isqrt(nd) - 1
        top = max(lmax_d, values.lmax)
        light = lighting.rotated(rotation, top)
        diffuse = np.asarray(values.diffuse, dtype=np.float64)
        irr = np.einsum("vkc,kc->vc", diffuse, light[:nd]) if diffuse.ndim == 3 else diffuse @ light[:nd]
        tables = [brdf.row_lobe_table(tuple(float(x) for x in row), values.lmax) for row in values.materials]
        terms = gt.view_terms(surface["normals"], surface["positions"], view, tables, values.material)
        metallic = values.materials[values.material, 3].astype(np.float64)
        weight = (1.0 - metallic)[:, None] * (1.0 - terms["dielectric"].max(axis=1, keepdims=True))
        radiance = np.asarray(surface["albedo"], dtype=np.float64) * weight / np.pi * np.maximum(irr, 0.0)
        n = sh.n_coeffs(values.lmax)
        specular = gt.specular_from_radiance(transferred(values.model, light, n), terms)
        if values.words is not None:  # the blocked part covers the sharp lobe's blocked share
            specular *= sharp_mod.blocked_scales(values, terms, surface["normals"])[:, None]
        radiance += np.maximum(specular, 0.0)
        if values.words is not None:  # the lookup-alone World, the sum clamped as the shader does
            radiance = np.maximum(
                radiance + sharp_mod.reflections(values, lighting, rotation, terms, surface["normals"]), 0.0
            )
        return radiance.astype(np.float32)

    # -- GPU ------------------------------------------------------------------------------
    def gpu_payload(self, values) -> GPUPayload:
        """Textures of ``glossy.glsl`` (its header has the layouts): the diffuse vectors as
        :meth:`~..diffuse.SHVectorMethod.vector_layout` lays them out, the vertices' clusters
        and weights, the materials' tables; ``state`` holds the cluster tables stacked and
        transposed, ``(n, K (n' + 1) n)`` float32 (row ``i`` of each mean or vector matrix is a
        column), or ``(3, n, K (n' + 1) n)`` for matrices per colour channel, which
        :meth:`gpu_lighting`'s ``per_object`` applies to each rotation's light."""
        defines, textures, rows = self.vector_layout(np.asarray(values.diffuse, dtype=np.float32))
        model, lmax = values.model, int(values.lmax)
        n = sh.n_coeffs(lmax)
        nv = model.n_vectors
        v_texels = 1 + math.ceil(nv / 4)
        vertex = np.zeros((len(values), 4 * v_texels), dtype=np.float32)
        vertex[:, 0] = model.cluster
        vertex[:, 1] = values.material
        vertex[:, 4 : 4 + nv] = model.weights
        sharp = values.words is not None and bool((values.sharp >= 0).any())
        material_tex, m_texels, mu_texels, n_dirs = material_texels(
            values.materials, lmax, values.sharp if sharp else None, values.alone if sharp else None
        )
        defines.update(
            {
                "GS_N": str(n),
                "GS_LMAX": str(lmax),
                "GS_NV": str(nv),
                "GS_VTEXELS": str(v_texels),
                "GS_MTEXELS": str(m_texels),
                "GS_NMU": str(len(brdf.MU_GRID)),
                "GS_MU_TEXELS": str(mu_texels),
                "GS_K": str(n_dirs),
                "GS_BLOCK": str(block_texels(n)),
            }
        )
        textures.update({"vertex_tex": vertex.reshape(-1, 4), "material_tex": material_tex})
        frame = ()
        if sharp:  # the sharp materials' visibility bits and the prefiltered World's levels
            defines.update(sharp_mod.gpu_defines(values, rows))
            textures["sharp_tex"] = bits_as_texels(values.words)
            frame = ("prefiltered_tex",)
            rows += sharp_mod.LIGHTING_ROWS
        return self.payload(
            defines=defines,
            textures=textures,
            lighting_vec4=rows,
            frame_textures=frame,
            object_textures=("cluster_tex",),
            pixel_specular=sharp,  # the sharp reflections' lookups per pixel (glossy.glsl)
            state=stacked_tables(model, n),
            albedo_linear=False,  # the specular lobe is not scaled by the base colour
        )

    def gpu_lighting(self, lighting, rotation: float, lmax: int, options: dict | None = None) -> GPULighting:
        """The diffuse rows (as :class:`SHVectorMethod`), per object its cluster tables applied
        to the rotated light (``cluster_tex``); with sharp materials (``options['sharp']``)
        :func:`.sharp.gpu_lighting`'s rows and levels."""
        light = lighting.rotated(rotation, self._order(lmax, options))
        nd = sh.n_coeffs(lmax)
        sharp = bool((options or {}).get("sharp"))
        rows = np.zeros((nd + (sharp_mod.LIGHTING_ROWS if sharp else 0), 4), dtype=np.float32)
        rows[:nd, :3] = light[:nd]
        textures, frame_key = {}, None
        if sharp:
            textures, frame_key = sharp_mod.gpu_lighting(lighting, rotation, rows[nd:])
        light32 = np.ascontiguousarray(light, dtype=np.float32)

        def per_object(payload) -> dict:
            # payload.state: (n, rows) or (3, n, rows), the light's rows times it
            return {"cluster_tex": turns.cluster_texels(payload.state, light32)}

        return GPULighting(rows, textures, per_object=per_object, key=light32.tobytes(), frame_key=frame_key)

    def gpu_textures(self, n_vertices: int, settings, channels: int) -> list[int]:
        # gpu_payload's: the diffuse vectors, each vertex's cluster and weights (at most the
        # largest compression CPCA may choose), and the material and cluster tables (small);
        # where sharp reflections may be drawn, each vertex's visibility bits (known only once
        # the materials are: counted whenever the option is on) and the prefiltered World
        vectors = max(nv for _, nv in CPCA_CANDIDATES)
        diffuse = super().gpu_textures(n_vertices, settings, channels)  # the SH vectors'
        textures = [*diffuse, n_vertices * (1 + math.ceil(vectors / 4)), 1, 1]
        if self.check_options(settings.options)["sharp_reflections"]:
            textures += [n_vertices * bit_texels(6 * sharp_mod.GRID * sharp_mod.GRID // 32), 1]
        return textures

    def summary(self, record: dict) -> str:
        return summary_of(super().summary(record), record.get("options") or {})  # with its bounces


def summary_of(text: str, options: dict) -> str:
    """The bake summary's glossy part after the diffuse one's ``text``: the glossy band limit and
    how the matrices are stored."""
    if options.get("glossy_lmax") is not None:
        text += f", {bands(options['glossy_lmax'])} glossy"
    if options.get("clusters"):
        if options.get("vectors"):
            text += (
                f", reflections compressed to {options['clusters']} clusters of {options['vectors']} vectors"
            )
        else:
            text += ", reflections stored whole"  # each vertex its own matrix: exact, smaller here
    return text


METHOD = register(Glossy())
