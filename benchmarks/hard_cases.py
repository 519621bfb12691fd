"""Numerical stability on hard cases: what happens, with figures (engine only, Embree).

Each case is a function returning its figures; ``tests/test_hard_cases.py`` asserts on them and
``python benchmarks/hard_cases.py`` (or ``./dev run benchmarks/hard_cases.py``) writes
benchmarks/results/hard_cases.md.

Scene: a 4 x 4 floor with a unit box on it (tests/helpers.box_on_floor); receivers are 64 points
on the floor around the box, normals up, several of them in the box's shadow from the sun.
Lighting: a synthetic equirectangular map, 512 x 256, sky 0.3 everywhere and a 3 x 3-pixel sun
of 3e4 (about 170 times the sky's irradiance on the floor). The reference is independent of SH
and of our sampling: per receiver, a ray through the centre of every map pixel,
``E = sum_p L_p V(w_p) max(0, n . w_p) dOmega_p``.
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path[:0] = [ROOT, os.path.join(ROOT, "tests")]

from prt_addon import raytrace, sh, transfer, windowing  # noqa: E402

SUN = 3.0e4
SKY = 0.3
MAP_SIZE = (256, 512)


def box_on_floor():
    from helpers import box_on_floor as scene

    return scene()


def sun_and_sky(sun_row: int = 70, sun_col: int = 300):
    """(H, W, 3) map: sky 0.3 and a 3 x 3-pixel sun of 3e4 centred at (sun_row, sun_col)."""
    image = np.full((*MAP_SIZE, 3), SKY, dtype=np.float32)
    image[sun_row - 1 : sun_row + 2, sun_col - 1 : sun_col + 2] = SUN
    return image


def receivers(count: int = 64, seed: int = 3):
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-1.8, 1.8, size=(count * 3, 2))
    outside = ~((np.abs(xy[:, 0] - 1.0) < 0.55) & (np.abs(xy[:, 1]) < 0.55))  # not under the box
    xy = xy[outside][:count]
    return np.concatenate([xy, np.zeros((len(xy), 1))], axis=1), np.tile([0.0, 0.0, 1.0], (len(xy), 1))


def brute_force_irradiance(points, normals, image, occluded, offset):
    """The independent reference: one ray per map pixel per receiver."""
    height, width = image.shape[:2]
    directions = sh.equirect_directions(height, width).reshape(-1, 3)
    weights = sh.equirect_solid_angles(height, width)
    weights = np.broadcast_to(weights.reshape(height, -1), (height, width)).reshape(-1)
    radiance = image.reshape(-1, 3).astype(np.float64)
    out = np.zeros((len(points), 3))
    for i, (p, n) in enumerate(zip(points, normals, strict=True)):
        cosine = directions @ n
        up = cosine > 0
        origins = np.repeat((p + offset * n)[None].astype(np.float32), up.sum(), axis=0)
        blocked = np.asarray(occluded(origins, directions[up].astype(np.float32)), dtype=bool)
        w = (cosine[up] * weights[up])[~blocked]
        out[i] = w @ radiance[up][~blocked]
    return out


def relative_rms(value, reference):
    return float(np.linalg.norm(value - reference) / np.linalg.norm(reference))


def case_sun(lmaxes=(2, 4, 8, 12, 20), samples: int = 4096):
    """Sun of 3e4 next to a sky of 0.3: error of shadowed PRT per lmax, raw and deringed."""
    vertices, triangles, _ = box_on_floor()
    occluder = raytrace.EmbreeOccluder(vertices, triangles)
    points, normals = receivers()
    offset = transfer.default_offset(vertices)
    image = sun_and_sky()
    reference = brute_force_irradiance(points, normals, image, occluder.occluded, offset)
    top = max(lmaxes)
    start = time.perf_counter()
    values = transfer.transfer_vectors(
        points, normals, top, samples=samples, occluded=occluder.occluded, offset=offset
    )
    seconds = time.perf_counter() - start
    coeffs = sh.project_equirect(image, top)
    # the lit floor seen from every direction: where ringing shows as negative light
    sphere = windowing.fibonacci_sphere(4096)
    rows = []
    for lmax in lmaxes:
        k = sh.n_coeffs(lmax)
        raw = values[:, :k].astype(np.float64) @ coeffs[:k]
        window = windowing.dering_window(coeffs[:k])
        deringed_coeffs = windowing.apply_window(coeffs[:k], window)
        deringed = values[:, :k].astype(np.float64) @ deringed_coeffs
        radiance_raw = sh.reconstruct(coeffs[:k], sphere)
        radiance_deringed = sh.reconstruct(deringed_coeffs, sphere)
        rows.append(
            {
                "lmax": lmax,
                "rmse_raw": relative_rms(raw, reference),
                "rmse_clamped": relative_rms(np.maximum(raw, 0.0), reference),
                "rmse_deringed": relative_rms(np.maximum(deringed, 0.0), reference),
                "negative_receivers": int((raw < 0).any(axis=1).sum()),
                "min_irradiance_raw": float(raw.min()),
                "min_radiance_raw": float(radiance_raw.min()),
                "min_radiance_deringed": float(radiance_deringed.min()),
                "finite": bool(np.isfinite(raw).all() and np.isfinite(deringed).all()),
            }
        )
    return {
        "rows": rows,
        "receivers": len(points),
        "seconds_lmax_top": seconds,
        "samples": samples,
        "reference_mean": float(reference.mean()),
        "shadowed_receivers": int((reference[:, 0] < 10).sum()),
    }


def case_float32(lmaxes=(8, 20), samples: int = 1024):
    """float32 transfer (what the mesh attributes store) against float64, under the sun map."""
    vertices, triangles, _ = box_on_floor()
    occluder = raytrace.EmbreeOccluder(vertices, triangles)
    points, normals = receivers()
    coeffs = sh.project_equirect(sun_and_sky(), max(lmaxes))
    rows = []
    for lmax in lmaxes:
        kwargs = dict(samples=samples, occluded=occluder.occluded, seed=5)
        t64 = transfer.transfer_vectors(points, normals, lmax, dtype=np.float64, **kwargs)
        t32 = transfer.transfer_vectors(points, normals, lmax, **kwargs)
        k = sh.n_coeffs(lmax)
        e64 = t64 @ coeffs[:k]
        e32 = t32.astype(np.float64) @ coeffs[:k]
        e32_math = (t32 @ coeffs[:k].astype(np.float32)).astype(
            np.float64
        )  # float32 arithmetic too (the GPU)
        scale = np.abs(e64).max()
        rows.append(
            {
                "lmax": lmax,
                "max_rel_storage": float(np.abs(e32 - e64).max() / scale),
                "max_rel_float32_math": float(np.abs(e32_math - e64).max() / scale),
                "dtype": str(t32.dtype),
            }
        )
    return {"rows": rows}


def case_scales(scales=(1e-3, 1e3), samples: int = 512):
    """The same scene at 1e-3 and 1e3 of its size: transfer must not change (offsets scale)."""
    vertices, triangles, _ = box_on_floor()
    points, normals = receivers()
    base = transfer.transfer_vectors(
        points, normals, 4, samples=samples, occluded=raytrace.EmbreeOccluder(vertices, triangles).occluded
    )
    rows = []
    for scale in scales:
        scaled = transfer.transfer_vectors(
            points * scale,
            normals,
            4,
            samples=samples,
            occluded=raytrace.EmbreeOccluder(vertices * scale, triangles).occluded,
        )
        rows.append(
            {
                "scale": scale,
                "max_abs_difference": float(np.abs(scaled - base).max()),
                "relative_difference": relative_rms(scaled, base),
            }
        )
    return {"rows": rows}


def case_degenerate(samples: int = 256):
    """Zero-area, collinear and repeated-vertex triangles and bad normals: no NaN, and the good
    vertices' transfer is unchanged by the degenerate triangles in the occluder."""
    vertices, triangles, _ = box_on_floor()
    points, normals = receivers(16)
    extra = np.array(
        [[0, 0, 0.5], [0, 0, 0.5], [0, 0, 0.5], [0.1, 0.1, 0.3], [0.2, 0.2, 0.3], [0.3, 0.3, 0.3]]
    )
    first = len(vertices)
    bad_triangles = np.array([[first, first + 1, first + 2], [first + 3, first + 4, first + 5], [0, 0, 1]])
    all_vertices = np.concatenate([vertices, extra])
    all_triangles = np.concatenate([triangles, bad_triangles])
    clean = transfer.transfer_vectors(
        points, normals, 4, samples=samples, occluded=raytrace.EmbreeOccluder(vertices, triangles).occluded
    )
    with_bad = transfer.transfer_vectors(
        points,
        normals,
        4,
        samples=samples,
        occluded=raytrace.EmbreeOccluder(all_vertices, all_triangles).occluded,
    )
    bad_normals = np.array([[0.0, 0.0, 0.0], [np.nan, 0.0, 1.0], [np.inf, 0.0, 0.0], [0.0, 0.0, 1e-30]])
    bad_points = np.zeros((4, 3))
    odd = transfer.transfer_vectors(
        bad_points,
        bad_normals,
        4,
        samples=samples,
        occluded=raytrace.EmbreeOccluder(vertices, triangles).occluded,
    )
    return {
        "max_difference_from_degenerate_triangles": float(np.abs(with_bad - clean).max()),
        "finite": bool(np.isfinite(with_bad).all() and np.isfinite(odd).all()),
        "bad_normal_rows_zero": bool((odd[:3] == 0).all()),
    }


def main() -> None:
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from common import machine, write

    sun = case_sun()
    f32 = case_float32()
    scales = case_scales()
    degenerate = case_degenerate()
    lines = [
        "# Numerical stability on hard cases",
        "",
        f"Machine: {machine()}. Command: `./dev run benchmarks/hard_cases.py` (engine only; the same",
        "cases are asserted by tests/test_hard_cases.py).",
        "",
        f"## A sun of {SUN:g} next to a sky of {SKY:g}",
        "",
        f"{sun['receivers']} receivers on a floor beside a unit box ({sun['shadowed_receivers']} in the box's sun"
        f" shadow), shadowed transfer with {sun['samples']} rays (lmax 20 bake: {sun['seconds_lmax_top']:.2f} s),"
        " against a brute-force reference (one ray per map pixel). Relative RMSE of the irradiance;"
        " radiance of the lighting itself over 4,096 directions.",
        "",
        "| lmax | raw | clamped at 0 (what is shown) | deringed, clamped | receivers with negative raw | min raw irradiance | min raw radiance | min deringed radiance |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in sun["rows"]:
        lines.append(
            f"| {r['lmax']} | {100 * r['rmse_raw']:.1f}% | {100 * r['rmse_clamped']:.1f}% | {100 * r['rmse_deringed']:.1f}% |"
            f" {r['negative_receivers']} | {r['min_irradiance_raw']:.1f} | {r['min_radiance_raw']:.0f} | {r['min_radiance_deringed']:.2f} |"
        )
    lines += [
        "",
        "What happens: a sun is a delta to SH, so the lighting rings (negative lobes, the 'min raw radiance'",
        "column) and so does its shadow edge: the raw lit result goes below 0 on a few receivers in the sun's",
        "shadow (column 5). What the artist sees is never negative: the PRT shader and",
        "`api.relight` clamp at 0 (the 'clamped' column is exactly what is shown). Deringing",
        "(`windowing.dering_window`) makes the lighting itself non-negative; its cost is the difference of",
        "the last two error columns. No value is NaN or infinite at any lmax.",
        "",
        "## float32 against float64 transfer (the sun map)",
        "",
        "| lmax | max relative difference, float32 storage | also float32 arithmetic (as the GPU) |",
        "|---:|---:|---:|",
    ]
    for r in f32["rows"]:
        lines.append(f"| {r['lmax']} | {r['max_rel_storage']:.1e} | {r['max_rel_float32_math']:.1e} |")
    lines += [
        "",
        "## Tiny and huge scenes",
        "",
        "| scale | max abs transfer difference from scale 1 | relative |",
        "|---:|---:|---:|",
    ]
    for r in scales["rows"]:
        lines.append(f"| {r['scale']:g} | {r['max_abs_difference']:.1e} | {r['relative_difference']:.1e} |")
    lines += [
        "",
        "## Degenerate triangles and bad normals",
        "",
        f"Adding a zero-area, a collinear and a repeated-vertex triangle to the occluder changes the other"
        f" vertices' transfer by {degenerate['max_difference_from_degenerate_triangles']:.1e} (max abs);"
        f" all values finite: {degenerate['finite']}; vertices with zero, NaN or infinite normals get a zero"
        f" transfer vector: {degenerate['bad_normal_rows_zero']}. In Blender (tests/test_bake.py) loose"
        " vertices, slivers and an inside-out cube bake without NaN in every mode.",
        "",
    ]
    print(write("hard_cases.md", "\n".join(lines)))


if __name__ == "__main__":
    main()
