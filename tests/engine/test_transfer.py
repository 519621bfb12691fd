"""Diffuse transfer vectors against closed forms and brute-force occlusion (engine only)."""

import math

import numpy as np
import pytest
from helpers import box_on_floor

from prt_addon import raytrace, sh, transfer, windowing
from prt_addon.progress import Cancelled, report


def relative_l2(a, b):
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def test_unshadowed_closed_form_is_the_clamped_cosine_projection():
    """A_l Y(n) against direct quadrature of max(0, n . w) Y(w)."""
    normals = windowing.fibonacci_sphere(7)
    exact = transfer.unshadowed_exact(normals, 6)
    nodes, weights = np.polynomial.legendre.leggauss(200)
    phi = 2 * np.pi * (np.arange(400) + 0.5) / 400
    z = np.repeat(nodes, 400)
    s = np.sqrt(1 - z * z)
    d = np.stack([s * np.cos(np.tile(phi, 200)), s * np.sin(np.tile(phi, 200)), z], 1)
    w = np.repeat(weights, 400) * (2 * np.pi / 400)
    quad = (np.maximum(0, normals @ d.T) * w) @ sh.evaluate_basis(d, 6)
    np.testing.assert_allclose(exact, quad, atol=2e-5)


@pytest.mark.parametrize("lmax", [2, 4, 8])
def test_monte_carlo_unshadowed_converges_to_the_closed_form(lmax):
    normals = windowing.fibonacci_sphere(300)
    exact = transfer.unshadowed_exact(normals, lmax)
    errors = [
        relative_l2(transfer.transfer_vectors(normals, normals, lmax, samples=s, visibility=False), exact)
        for s in (256, 1024, 4096)
    ]
    assert errors[0] < 0.02 and errors[2] < errors[0] / 4, errors  # faster than 1/sqrt(N)


def wall_scene(scale=1.0):
    """A large vertical wall in the plane x = 0.01 (blocks every direction with x > 0 from the origin)."""
    big = 1e3
    v = np.array([[0.01, -big, -big], [0.01, big, -big], [0.01, big, big], [0.01, -big, big]]) * scale
    return v, np.array([[0, 1, 2], [0, 2, 3]])


def quarter_sphere_reference(lmax):
    """int over {x < 0, z > 0} of z Y(w) dw by fine quadrature."""
    nodes, weights = np.polynomial.legendre.leggauss(300)
    z, wz = 0.5 * (nodes + 1), 0.5 * weights  # z in (0, 1)
    phi = np.pi / 2 + np.pi * (np.arange(600) + 0.5) / 600  # x = cos(phi) < 0
    zz = np.repeat(z, 600)
    s = np.sqrt(1 - zz * zz)
    d = np.stack([s * np.cos(np.tile(phi, 300)), s * np.sin(np.tile(phi, 300)), zz], 1)
    w = np.repeat(wz, 600) * (np.pi / 600)
    return (zz * w) @ sh.evaluate_basis(d, lmax)


def test_shadowed_transfer_behind_a_wall_matches_quadrature():
    vertices, triangles = wall_scene()
    occluder = raytrace.EmbreeOccluder(vertices, triangles)
    points = np.zeros((64, 3))
    normals = np.tile([0.0, 0.0, 1.0], (64, 1))
    t = transfer.transfer_vectors(points, normals, 4, samples=4096, occluded=occluder.occluded)
    reference = quarter_sphere_reference(4)
    assert relative_l2(t.mean(axis=0), reference) < 0.003
    assert relative_l2(t[0], reference) < 0.02


def test_embree_and_brute_force_occlusion_give_the_same_transfer():
    rng = np.random.default_rng(4)
    vertices = rng.uniform(-1, 1, size=(30, 3))
    triangles = rng.integers(0, 30, size=(20, 3))
    points = rng.uniform(-0.5, 0.5, size=(6, 3))
    normals = rng.normal(size=(6, 3))
    occluder = raytrace.EmbreeOccluder(vertices, triangles)
    fast = transfer.transfer_vectors(points, normals, 3, samples=128, occluded=occluder.occluded)
    slow = transfer.transfer_vectors(
        points,
        normals,
        3,
        samples=128,
        occluded=lambda o, d: raytrace.occluded_reference(vertices, triangles, o, d),
    )
    np.testing.assert_allclose(fast, slow, atol=1e-3 * np.abs(slow).max())


@pytest.mark.parametrize("scale", [1e-3, 1e3])
def test_transfer_is_the_same_at_tiny_and_huge_scales(scale):
    """A box on a floor: transfer is scale invariant, so the bake must be too (offset scales)."""
    floor = np.array([[-2, -2, 0], [2, -2, 0], [2, 2, 0], [-2, 2, 0.0]])
    box = np.array([[x, y, z] for z in (0, 1) for y in (-0.5, 0.5) for x in (-0.5, 0.5)], dtype=float) + [
        1.0,
        0,
        0,
    ]
    vertices = np.concatenate([floor, box])
    faces = [[0, 1, 2], [0, 2, 3]]
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    for a, b, c, d in quads:
        faces += [[4 + a, 4 + b, 4 + c], [4 + a, 4 + c, 4 + d]]
    triangles = np.array(faces)
    rng = np.random.default_rng(9)
    points = np.concatenate([rng.uniform(-1.5, 0.2, size=(40, 2)), np.zeros((40, 1))], 1)  # on the floor
    normals = np.tile([0.0, 0.0, 1.0], (40, 1))
    base = transfer.transfer_vectors(
        points, normals, 4, samples=512, occluded=raytrace.EmbreeOccluder(vertices, triangles).occluded
    )
    scaled = transfer.transfer_vectors(
        points * scale,
        normals,
        4,
        samples=512,
        occluded=raytrace.EmbreeOccluder(vertices * scale, triangles).occluded,
    )
    assert np.abs(base - transfer.unshadowed_exact(normals, 4)).max() > 0.05  # the box does shadow
    np.testing.assert_allclose(scaled, base, atol=2e-3)


def test_bad_normals_give_zero_transfer_not_nan():
    points = np.zeros((3, 3))
    normals = np.array([[0, 0, 0], [np.nan, 0, 1], [0, 0, 1.0]])
    t = transfer.transfer_vectors(points, normals, 2, samples=64, visibility=False)
    assert np.isfinite(t).all()
    assert np.all(t[:2] == 0) and np.abs(t[2]).max() > 0


def test_cancel_and_bad_arguments():
    normals = windowing.fibonacci_sphere(50)
    with pytest.raises(Cancelled):
        transfer.transfer_vectors(
            normals, normals, 2, samples=16, visibility=False, progress=lambda done, total: True, chunk=8
        )
    with pytest.raises(ValueError, match="needs an occlusion query"):
        transfer.transfer_vectors(normals, normals, 2)
    with pytest.raises(ValueError, match="samples must be positive"):
        transfer.transfer_vectors(normals, normals, 2, samples=0, visibility=False)


def test_irradiance_from_transfer_matches_the_lighting_path():
    """Unshadowed transfer dotted with lighting equals SH irradiance at the normal."""
    normals = windowing.fibonacci_sphere(20)
    lighting = np.random.default_rng(1).normal(size=(25, 3))
    lighting[0] += 5
    via_transfer = transfer.unshadowed_exact(normals, 4) @ lighting
    via_irradiance = sh.reconstruct(sh.irradiance(lighting), normals)
    np.testing.assert_allclose(via_transfer, via_irradiance, atol=1e-12)
    assert math.isclose(sh.clamped_cosine_zonal(0)[0], math.pi)


def interreflection_reference(points, normals, triangles, albedo, sets, assignment, offset, bounces, lmax):
    """Loop-by-loop gathering with brute-force intersection in float64: the slow reference."""
    shadowed = np.zeros((len(points), sh.n_coeffs(lmax)))
    a, b, c = (points[triangles[:, i]] for i in range(3))
    face_normal = np.cross(b - a, c - a)
    records = []
    for v in range(len(points)):
        dirs = sets[assignment[v]]
        for w in dirs:
            cos = float(normals[v] @ w)
            if cos <= 0:
                continue
            prim, bu, bv = raytrace.intersect_reference(
                points, triangles, (points[v] + offset * normals[v])[None], w[None].astype(np.float32)
            )
            if prim[0] < 0:  # bounce 0, projected in float64
                shadowed[v] += 4 * np.pi / len(dirs) * cos * sh.evaluate_basis(w[None], lmax)[0]
            if prim[0] >= 0 and w @ face_normal[prim[0]] < 0:
                records.append((v, prim[0], bu[0], bv[0], 4 * np.pi / len(dirs) * cos))
    total = np.repeat(shadowed[:, :, None], 3, axis=2)
    previous = total.copy()
    for _ in range(bounces):
        current = np.zeros_like(total)
        for v, t, bu, bv, coef in records:
            corners = triangles[t]
            interp = (
                (1 - bu - bv) * previous[corners[0]] + bu * previous[corners[1]] + bv * previous[corners[2]]
            )
            current[v] += coef * albedo[t] / np.pi * interp
        total += current
        previous = current
    return shadowed, total


@pytest.mark.parametrize("dense_cells", [None, 7])
def test_interreflection_matches_the_loop_reference(dense_cells, monkeypatch):
    # 7 cells: every block too large to build dense, so the sorted sums and the row slices run
    if dense_cells is not None:
        monkeypatch.setattr(transfer, "DENSE_CELLS", dense_cells)
    vertices, triangles, normals = box_on_floor()
    albedo = np.tile([0.8, 0.5, 0.2], (len(triangles), 1))
    occ = raytrace.EmbreeOccluder(vertices, triangles)

    def bake(bounces):
        return transfer.interreflected_transfer(
            vertices,
            normals,
            triangles,
            albedo,
            2,
            intersect=occ.intersect,
            samples=64,
            bounces=bounces,
            n_sets=2,
            threads=1,
        )

    result, energies = bake(2)
    t0 = bake(0)[0][:, :, 0]  # the shadowed transfer the bounces start from
    sets = transfer.sample_sets(64, 2, 0)
    assignment = np.random.default_rng(1).integers(0, 2, size=len(vertices))
    shadowed, reference = interreflection_reference(
        vertices, normals, triangles, albedo, sets, assignment, transfer.default_offset(vertices), 2, 2
    )
    # the float32 projection and products against float64 loops
    np.testing.assert_allclose(t0, shadowed, atol=1e-6 * np.abs(shadowed).max())
    np.testing.assert_allclose(result, reference, atol=2e-5 * np.abs(reference).max())
    assert len(energies) == 3 and energies[1] > energies[2] > 0
    # colour: the red albedo (0.8) bounces more light than the blue one (0.2)
    assert np.abs(result[:, :, 0] - t0).sum() > 3 * np.abs(result[:, :, 2] - t0).sum()


def test_automatic_bounces_stop_when_a_bounce_adds_little():
    vertices, triangles, normals = box_on_floor()
    occ = raytrace.EmbreeOccluder(vertices, triangles)
    dark = np.full((len(triangles), 3), 0.05)
    _, energies = transfer.interreflected_transfer(
        vertices, normals, triangles, dark, 2, intersect=occ.intersect, samples=64
    )
    assert len(energies) == 2 and energies[1] < 0.01  # the first bounce adds < 1%: stop after it
    bright = np.full((len(triangles), 3), 0.95)
    _, more = transfer.interreflected_transfer(
        vertices, normals, triangles, bright, 2, intersect=occ.intersect, samples=64
    )
    assert len(more) > 2
    assert all(b < a for a, b in zip(more[1:], more[2:], strict=False))


def test_blas_is_single_threaded_during_a_bake_and_restored_after():
    from prt_addon import blas

    before = blas.openblas_threads()
    a = np.random.default_rng(0).normal(size=(300, 300))
    expected = a @ a
    with blas.single_threaded():
        if before is not None:  # numpy uses OpenBLAS here (the pinned wheels do)
            assert blas.openblas_threads() == 1
        np.testing.assert_allclose(a @ a, expected, rtol=0, atol=1e-10)  # summation order may differ
    assert blas.openblas_threads() == before


def test_frames_map_z_to_the_normal_and_rows_rotate_like_the_full_matrix():
    rng = np.random.default_rng(6)
    normals = rng.normal(size=(40, 3))
    normals /= np.linalg.norm(normals, axis=1)[:, None]
    normals[:2] = [[0, 0, 1.0], [0, 0, -1.0]]  # the poles of the Euler angles
    angles, frames = transfer.frame_rotations(normals, rng.uniform(0, 2 * np.pi, 40))
    np.testing.assert_allclose(frames[:, :, 2], normals, atol=1e-14)
    np.testing.assert_allclose(
        np.einsum("vij,vkj->vik", frames, frames), np.tile(np.eye(3), (40, 1, 1)), atol=1e-14
    )
    assert np.all(np.linalg.det(frames) > 0.999999)
    coeffs = rng.normal(size=(40, 81))
    fast = transfer.rotate_rows(coeffs, angles, 8)
    slow = np.stack([sh.rotation_matrix(frames[i], 8) @ coeffs[i] for i in range(40)])
    np.testing.assert_allclose(fast, slow, atol=1e-13)


def test_hemisphere_fibonacci_is_uniform_on_the_upper_hemisphere():
    d = transfer.hemisphere_fibonacci(4096)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-15)
    assert d[:, 2].min() > 0
    assert abs(d[:, 2].mean() - 0.5) < 1e-3  # uniform in solid angle: mean z is 1/2
    assert np.abs(d[:, :2].mean(axis=0)).max() < 1e-3


def test_bounce_norms_are_exact_and_need_no_float64_copy_of_a_channel():
    import tracemalloc

    rng = np.random.default_rng(4)
    per_channel = rng.normal(size=(3, 100_000, 49)).astype(np.float32)  # as a bounce holds it
    expected = float(np.sqrt(np.sum(per_channel.astype(np.float64) ** 2)))
    tracemalloc.start()
    got = transfer._norm(per_channel)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert got == pytest.approx(expected, rel=1e-12)
    assert peak < 20e6  # one channel in float64 would be 39 MB; slices of about a million values
    assert transfer._norm(np.zeros((0, 9, 1), dtype=np.float32)) == 0.0


def bumpy_terrain(n):
    """An ``n`` x ``n`` grid of sine hills on [-1, 1]^2 that shadows and lights itself:
    (vertices, triangles, area-weighted vertex normals)."""
    x, y = np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, n))
    vertices = np.stack([x.ravel(), y.ravel(), (0.25 * np.sin(4 * x) * np.cos(3 * y)).ravel()], axis=1)
    i = np.arange(n - 1)[:, None] * n + np.arange(n - 1)[None, :]
    quads = np.stack([i, i + 1, i + n + 1, i + n], axis=-1).reshape(-1, 4)
    triangles = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    a, b, c = (vertices[triangles[:, k]] for k in range(3))
    face = np.cross(b - a, c - a)
    normals = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(normals, triangles[:, k], face)
    return vertices, triangles, normals / np.linalg.norm(normals, axis=1)[:, None]


class _CountingIntersect:
    def __init__(self, intersect):
        self.intersect, self.rays = intersect, 0

    def __call__(self, origins, directions):
        self.rays += len(origins)  # threads: += on an int is not atomic, so run these on one thread
        return self.intersect(origins, directions)


@pytest.mark.parametrize("coloured", [False, True], ids=["grey", "coloured"])
def test_interreflection_traced_again_each_bounce_equals_the_kept_operator(coloured):
    vertices, triangles, normals = bumpy_terrain(24)
    albedo = np.tile([0.9, 0.6, 0.3] if coloured else [0.8] * 3, (len(triangles), 1))
    occ = raytrace.EmbreeOccluder(vertices, triangles)

    def bake(memory):
        counter = _CountingIntersect(occ.intersect)
        result, energies = transfer.interreflected_transfer(
            vertices, normals, triangles, albedo, 4, intersect=counter, samples=64, bounces=3,
            n_sets=4, chunk=32, threads=1, memory=memory,
        )  # fmt: skip
        return np.array(result), energies, counter.rays

    kept, kept_energies, first_pass = bake(None)  # the whole operator kept, float32 snapshot
    snapshot = kept.shape[0] * kept.shape[1] * (3 if coloured else 1) * 2  # float16 bytes
    rays = {}
    for memory in (0, snapshot + 60_000):  # nothing kept; some blocks kept, the rest traced again
        got, energies, rays[memory] = bake(memory)
        # three bounces, each gathering from a float16 snapshot: 3 roundings of 2^-11 at most
        np.testing.assert_allclose(got, kept, rtol=0, atol=3 * 2.0**-11 * np.abs(kept).max())
        np.testing.assert_allclose(energies, kept_energies, rtol=1e-2)
    assert rays[0] == 4 * first_pass  # the ray pass, then every ray once more per bounce
    assert first_pass < rays[snapshot + 60_000] < rays[0]


@pytest.mark.parametrize("coloured", [False, True], ids=["grey", "coloured"])
def test_interreflection_memory_stays_within_its_budget(coloured):
    import tracemalloc

    vertices, triangles, normals = bumpy_terrain(110)  # 12,100 vertices
    occ = raytrace.EmbreeOccluder(vertices, triangles)
    albedo = np.tile([0.9, 0.6, 0.3] if coloured else [0.8] * 3, (len(triangles), 1))
    channels = 3 if coloured else 1
    snapshot = channels * len(vertices) * 49 * 2  # float16
    some = snapshot + 1_000_000  # a part of the operator kept
    peaks = {}
    # a first, unmeasured bake: what the first call of a process builds once and keeps (tables,
    # caches) would otherwise count in whichever measured bake comes first
    transfer.interreflected_transfer(
        vertices, normals, triangles, albedo, 6, intersect=occ.intersect, samples=32, bounces=2,
        chunk=64, threads=2, memory=0,
    )  # fmt: skip
    # one thread: with two, when their tasks' buffers overlap moves the peak by about 1 MB, as
    # much as the part of the operator kept, under load
    for memory in (None, 0, some):
        tracemalloc.start()
        result, _ = transfer.interreflected_transfer(
            vertices, normals, triangles, albedo, 6, intersect=occ.intersect, samples=32, bounces=2,
            chunk=64, threads=1, memory=memory,
        )  # fmt: skip
        _, peaks[memory] = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        stored = result.base.nbytes  # the result, padded as stored
        assert stored == channels * len(vertices) * 64 * 4
    # beside the result and the budget: the bake's own tables (float32 normals, albedo, the
    # tasks), about the scene's size, and up to two threads' tasks (their blocks' sums per
    # channel, about 1.3 MB a channel measured); a copy of the result would not fit in it
    scene = vertices.nbytes + triangles.nbytes + albedo.nbytes
    fixed = 2 * scene + 2_000_000 * channels
    assert peaks[0] < stored + snapshot + fixed
    assert peaks[0] + 400_000 < peaks[some] < stored + some + fixed  # some of the operator kept
    assert peaks[None] > peaks[some] + 1_000_000  # the whole operator: what the budget bounds


def test_interreflection_progress_never_moves_back_and_a_cancel_stops_a_bounce():
    vertices, triangles, normals = bumpy_terrain(20)
    occ = raytrace.EmbreeOccluder(vertices, triangles)
    albedo = np.full((len(triangles), 3), 0.8)
    calls = []

    def bake(progress):
        return transfer.interreflected_transfer(
            vertices, normals, triangles, albedo, 2, intersect=occ.intersect, samples=32, bounces=3,
            chunk=16, threads=1, memory=0, progress=progress,
        )  # fmt: skip

    bake(lambda done, total: calls.append((done, total)))
    done = [d for d, _ in calls]
    assert done == sorted(done) and calls[-1] == (len(vertices), len(vertices))
    assert done[len(done) // 4] < len(vertices) // 2  # the bounces traced again are counted too
    seen = []
    with pytest.raises(Cancelled):  # cancelled in the second bounce traced again
        bake(lambda done, total: seen.append(done) or len(seen) > len(calls) // 2)
    assert len(seen) == len(calls) // 2 + 1


def test_batches_start_at_most_two_tasks_a_worker_ahead_of_their_results():
    import threading
    import time

    lock, started, handed, ahead = threading.Lock(), [0], [0], []

    def run(task):
        with lock:
            started[0] += 1
            ahead.append(started[0] - handed[0])
        return task * task

    def on_result(task, result):
        time.sleep(0.002)  # a slow consumer: the workers would run ahead without the window
        handed[0] += 1
        assert result == task * task

    transfer.run_batches(run, list(range(60)), 3, on_result)
    assert handed[0] == 60 and max(ahead) <= 2 * 3 + 1
    with pytest.raises(Cancelled):  # a cancel in on_result drops the tasks not yet started
        transfer.run_batches(
            run, list(range(60)), 2, lambda task, result: report(lambda d, t: task == 5, 0, 1)
        )
    assert started[0] < 60 + 5 + 1 + 2 * 2 + 1


def test_tracers_without_hit_normals_gather_the_same_light():
    """The front test from Embree's geometric normals equals the one from the triangle table
    (what a tracer giving plain (prim, u, v), the BVH fallback, uses)."""
    vertices, triangles, normals = box_on_floor()
    occ = raytrace.EmbreeOccluder(vertices, triangles)
    albedo = np.tile([0.8, 0.5, 0.2], (len(triangles), 1))

    def plain(origins, directions):
        prim, u, v = occ.intersect(origins, directions)
        return prim, u, v

    results = [
        transfer.interreflected_transfer(
            vertices,
            normals,
            triangles,
            albedo,
            2,
            intersect=tracer,
            samples=64,
            bounces=2,
            n_sets=2,
            threads=1,
        )[0]
        for tracer in (occ.intersect, plain)
    ]
    assert getattr(occ.intersect(vertices[:1], normals[:1]), "ng", None) is not None
    np.testing.assert_array_equal(results[0], results[1])
