"""Adaptive transfer (prt_addon/adaptive.py): refined where the light varies, conforming, within
its limits, and its error measure what it says for every rotation of the lighting."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import box_on_floor

from prt_addon import adaptive, raytrace, sh, transfer
from prt_addon.scene import SceneArrays


def sky(lmax=6, seed=2):
    """An SH sky brighter above (a sun-ish lobe and some structure)."""
    rng = np.random.default_rng(seed)
    coeffs = rng.normal(scale=0.2, size=(sh.n_coeffs(lmax), 3))
    coeffs[0] += 3.0
    coeffs[2] += 2.0  # brighter towards +Z
    return coeffs


def ground_under_box(lift=0.0):
    """box_on_floor: a 4-vertex floor (2 triangles) under a unit box (standing on it, or
    ``lift`` above it: then its shadow is soft everywhere, with no contact line)."""
    vertices, triangles, normals = box_on_floor()
    vertices = vertices.copy()
    vertices[4:, 2] += lift
    return vertices, triangles, normals


def ground_scene(vertices, triangles, normals):
    """:func:`ground_under_box`'s arrays as a scene of two objects, Floor and Box, albedo 0.5."""
    return SceneArrays(
        vertices,
        normals,
        triangles,
        {"albedo": np.full((len(triangles), 3), 0.5)},
        {"Floor": (0, 4), "Box": (4, 12)},
    )


def probe_for(vertices, triangles, lmax=4, lights=None):
    tracer = raytrace.EmbreeOccluder(vertices, triangles)
    return adaptive.Probe(
        sky(lmax), lmax, tracer.occluded, transfer.default_offset(vertices), lights=lights, threads=2
    )


def refine_floor(limits=None, target=0.05, lights=None, lmax=4, lift=0.0):
    limits = adaptive.Limits() if limits is None else limits
    vertices, triangles, normals = ground_under_box(lift)
    probe = probe_for(vertices, triangles, lmax, lights)
    floor = triangles[:2]
    result = adaptive.refine(vertices[:4], normals[:4], floor, probe, target=target, limits=limits)
    return result, probe, vertices[:4], normals[:4], floor


def refined_positions(result, points):
    return np.einsum("vk,vkd->vd", result.weights, np.asarray(points)[result.sources])


def assert_conforming(points, triangles):
    """Every edge is in at most two triangles, and no vertex lies inside another's edge."""
    edges = np.sort(
        np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]]), axis=1
    )
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert counts.max() <= 2
    unique = np.unique(edges, axis=0)
    a, b = points[unique[:, 0]], points[unique[:, 1]]
    for k, (p, q) in enumerate(zip(a, b, strict=True)):
        d = q - p
        t = (points - p) @ d / max(d @ d, 1e-30)
        on = np.linalg.norm(points - (p + t[:, None] * d), axis=1) < 1e-9 * max(1.0, np.linalg.norm(d))
        inside = on & (t > 1e-9) & (t < 1 - 1e-9)
        assert not inside.any(), f"T-junction on edge {unique[k]}"


def test_a_ground_of_two_triangles_is_refined_where_the_box_shadows_it_and_stays_conforming():
    result, probe, points, normals, floor = refine_floor()
    assert result.added > 20 and result.stopped in ("converged", "smallest edge")
    refined = refined_positions(result, points)
    np.testing.assert_allclose(refined[: result.original], points)  # the sites come first
    assert_conforming(refined, result.triangles)
    # corners' barycentric coordinates reproduce their vertices, in their source triangles
    corners = np.einsum("tck,tkd->tcd", result.corner_weights, points[floor[result.triangle_source]])
    np.testing.assert_allclose(corners, refined[result.triangles], atol=1e-12)
    # winding kept: every refined triangle faces up as the floor does
    p = refined[result.triangles]
    assert (np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])[:, 2] > 0).all()
    # vertices gather under and around the box, not in the open corners of the floor
    new = refined[result.original :]
    near = np.linalg.norm(new[:, :2] - [1.0, 0.0], axis=1) < 1.6
    assert near.mean() > 0.7


def test_refining_brings_the_interpolation_error_under_the_target_between_the_vertices():
    """Against the probe itself at random points of the refined triangles (not the points the
    refinement tested): the relative RMS of interpolating is under the target, and was not. The
    box floats (a contact line is a jump no finite mesh interpolates: refined down to the
    smallest edge, it stays a band that narrow)."""
    target = 0.05
    result, probe, points, normals, floor = refine_floor(target=target, lift=0.3)
    assert result.stopped == "converged"
    rng = np.random.default_rng(7)

    def interpolation_error(vertices, vertex_normals, triangles, source, corner_weights):
        values = probe.values(vertices, vertex_normals)
        scale = math.sqrt(np.mean(np.sum(probe.scaled(probe.values(points, normals)) ** 2, axis=1)))
        t = rng.integers(0, len(triangles), size=1500)
        u = rng.dirichlet([1.0, 1.0, 1.0], size=len(t))
        bary = np.einsum("nc,nck->nk", u, corner_weights[t])
        corners = floor[source[t]]
        at = np.einsum("nk,nkd->nd", bary, points[corners])
        up = np.tile([0.0, 0.0, 1.0], (len(t), 1))
        exact = probe.values(at, up)
        interpolated = np.einsum("nc,ncd->nd", u, values[triangles[t]])
        return float(np.sqrt(np.mean(np.sum(probe.scaled(exact - interpolated) ** 2, axis=1)))) / scale

    eye = np.repeat(np.eye(3)[None], 2, axis=0)
    before = interpolation_error(points, normals, floor, np.arange(2), eye)
    refined = refined_positions(result, points)
    after = interpolation_error(
        refined, np.tile([0.0, 0.0, 1.0], (len(refined), 1)), result.triangles, result.triangle_source,
        result.corner_weights,
    )  # fmt: skip
    print(f"interpolation error before {before:.1%}, after {after:.2%} ({result.added} vertices)")
    assert before > 3 * target and after < target


LUMINANCE = np.array([0.2126, 0.7152, 0.0722])  # Rec. 709, as the probe weighs light


def test_the_error_measure_is_the_rms_over_every_rotation_of_the_lighting():
    """``sqrt(sum_l |dT_l|^2 P_l / (2l + 1))`` (``P_l``: the band power of the lighting's
    luminance, the unit the sharp lights are weighed in) against the RMS of the luminance of
    ``dT . R L`` over random rotations R (Monte Carlo, 4000 rotations: within 4%)."""
    lmax = 4
    vertices, triangles, _ = ground_under_box()
    probe = probe_for(vertices, triangles, lmax)
    rng = np.random.default_rng(3)
    delta = rng.normal(size=(1, sh.n_coeffs(lmax)))
    light = sky(lmax)
    samples = []
    for _ in range(4000):
        q, r = np.linalg.qr(rng.normal(size=(3, 3)))
        q = q * np.sign(np.diag(r))
        q = q if np.linalg.det(q) > 0 else -q
        turned = sh.rotation_matrix(q, lmax) @ light
        samples.append(float(np.sum((delta @ turned @ LUMINANCE) ** 2)))
    measured = math.sqrt(float(np.mean(samples)))
    predicted = float(np.linalg.norm(probe.scaled(delta)))
    assert measured == pytest.approx(predicted, rel=0.04)


def test_the_probe_is_the_closed_form_where_nothing_occludes_and_brute_force_where_it_does():
    vertices, triangles, normals = ground_under_box()
    lmax = 3
    probe = probe_for(vertices, triangles, lmax)
    open_sky = probe_for(np.full((3, 3), 1e6) + np.eye(3), np.array([[0, 1, 2]]), lmax)
    rng = np.random.default_rng(4)
    points = np.column_stack([rng.uniform(-1.9, 1.9, 40), rng.uniform(-1.9, 1.9, 40), np.zeros(40)])
    up = np.tile([0.0, 0.0, 1.0], (40, 1))
    np.testing.assert_allclose(open_sky.values(points, up), transfer.unshadowed_exact(up, lmax), atol=1e-12)
    # brute force: the same directions, every ray tested one by one
    tracer = raytrace.EmbreeOccluder(vertices, triangles)
    offset = transfer.default_offset(vertices)
    d = probe.directions
    basis = sh.evaluate_basis(d, lmax)
    expected = transfer.unshadowed_exact(up, lmax)
    for i, p in enumerate(points):
        cos = d @ up[i]
        for j in np.flatnonzero(cos > 0):
            origin = (p + offset * up[i]).astype(np.float32)[None]
            if tracer.occluded(origin, d[j : j + 1].astype(np.float32))[0]:
                expected[i] -= 4 * math.pi / len(d) * cos[j] * basis[j]
    np.testing.assert_allclose(probe.values(points, up), expected, atol=1e-9)


def test_limits_stop_the_refinement_and_say_which():
    budget = adaptive.refine  # noqa: F841  (the module's entry point, named for the reader)
    small, *_ = refine_floor(adaptive.Limits(budget=10))
    assert small.added <= 10 and small.stopped == "budget" and small.error > 0
    coarse, *_ = refine_floor(adaptive.Limits(min_edge=1.5))
    refined = refined_positions(coarse, refine_floor()[2])
    edges = np.concatenate(
        [coarse.triangles[:, [0, 1]], coarse.triangles[:, [1, 2]], coarse.triangles[:, [2, 0]]]
    )
    assert np.linalg.norm(refined[edges[:, 0]] - refined[edges[:, 1]], axis=1).min() >= 1.5 - 1e-9
    assert coarse.stopped == "smallest edge" and coarse.error > 0
    none, *_ = refine_floor(adaptive.Limits(budget=0))
    assert none.added == 0 and none.stopped == "budget"


def test_a_long_thin_triangle_keeps_its_shape_as_it_is_refined():
    """Longest-edge splitting: no refined angle below half the original's smallest."""
    points = np.array([[-2.0, -0.05, 0.0], [2.0, -0.05, 0.0], [0.3, 0.05, 0.0]])
    normals = np.tile([0.0, 0.0, 1.0], (3, 1))
    blocker = np.array([[0.0, -1, 0.3], [0.2, -1, 0.3], [0.2, 1, 0.3], [0.0, 1, 0.3]])
    scene_points = np.concatenate([points, blocker])
    scene_tris = np.array([[0, 1, 2], [3, 4, 5], [3, 5, 6]])
    probe = probe_for(scene_points, scene_tris, 3)
    result = adaptive.refine(points, normals, scene_tris[:1], probe, target=0.05, limits=adaptive.Limits())
    assert result.added > 0

    def min_angle(p, tris):
        a, b, c = p[tris[:, 0]], p[tris[:, 1]], p[tris[:, 2]]
        angles = []
        for x, y, z in ((a, b, c), (b, c, a), (c, a, b)):
            u, v = y - x, z - x
            cos = np.einsum("ij,ij->i", u, v) / (np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1))
            angles.append(np.arccos(np.clip(cos, -1, 1)))
        return float(np.min(angles))

    refined = refined_positions(result, points)
    assert min_angle(refined, result.triangles) >= 0.5 * min_angle(points, np.array([[0, 1, 2]])) - 1e-9
    assert_conforming(refined, result.triangles)


def test_flat_shaded_corners_split_by_position_so_no_crack_opens_between_faces():
    """Two faces that share an edge by position but not by vertices (flat shading) split it
    together: the refined surface has no T-junction across them."""
    vertices, triangles, normals = ground_under_box()
    floor = vertices[:4]
    points = np.concatenate([floor[[0, 1, 2]], floor[[0, 2, 3]]])  # six vertices: no sharing
    tris = np.array([[0, 1, 2], [3, 4, 5]])
    up = np.tile([0.0, 0.0, 1.0], (6, 1))
    probe = probe_for(vertices, triangles, 4)
    result = adaptive.refine(points, up, tris, probe, target=0.05, limits=adaptive.Limits())
    assert result.added > 0
    assert_conforming(refined_positions(result, points), result.triangles)


def test_a_shadow_edge_along_a_mesh_edge_and_a_3e4_sun_refine_finitely():
    """A roof over half the ground, under a 3e4 sun at the zenith (among the lights, on a sky
    of about 1): its shadow's edge lies exactly along the ground's diagonal, a mesh edge. The
    refinement stays finite and conforming, and what it leaves interpolates the light far
    better (the ambiguous vertices on the edge are the hard part)."""
    vertices, triangles, normals = ground_under_box()
    floor = vertices[:4]
    roof = np.array([[-3.0, -3.0, 1.0], [9.0, 9.0, 1.0], [9.0, -9.0, 1.0]])  # over y < x
    points = np.concatenate([floor, roof])
    tris = np.array([[0, 1, 2], [0, 2, 3], [4, 6, 5]])
    sun = (np.array([[0.0, 0.0, 1.0]]), np.array([[3e4, 3e4, 3e4]]))
    tracer = raytrace.EmbreeOccluder(points, tris)
    probe = adaptive.Probe(sky(4), 4, tracer.occluded, transfer.default_offset(points), lights=sun, threads=2)
    before = adaptive.detail_error(floor, normals[:4], tris[:2], probe)
    result = adaptive.refine(floor, normals[:4], tris[:2], probe, target=0.02, limits=adaptive.Limits())
    assert result.rounds <= adaptive.MAX_ROUNDS and np.isfinite(result.weights).all()
    assert 0 < result.added <= adaptive.DEFAULT_BUDGET
    positions = refined_positions(result, floor)
    assert_conforming(positions, result.triangles)
    up = np.tile([0.0, 0.0, 1.0], (len(positions), 1))
    after = adaptive.detail_error(positions, up, result.triangles, probe, seed=5)
    # the vertices on the edge are in the shadow (their sun ray grazes the roof's edge): the strip
    # of triangles along it that stays half wrong is narrowed until what is left is within the
    # target in RMS (or down to the smallest edge, which it says)
    assert result.stopped in ("converged", "smallest edge") and before > 0.5, (before, result.stopped)
    assert after < 1.5 * 0.02, after


def test_apply_replaces_the_refined_objects_and_renumbers_the_others():
    vertices, triangles, normals = ground_under_box()
    albedo = np.zeros((len(triangles), 3))
    albedo[:2] = 0.2
    albedo[2:] = 0.7
    loops = np.arange(len(triangles) * 3).reshape(-1, 3)
    scene = SceneArrays(
        vertices,
        normals,
        triangles,
        {"albedo": albedo},
        {"Floor": (0, 4), "Box": (4, 12)},
        triangle_loops=loops,
    )
    result, *_ = refine_floor()
    refined = adaptive.apply(scene, {"Floor": result})
    lo, hi = refined.ranges["Floor"]
    assert (lo, hi) == (0, 4 + result.added) and refined.ranges["Box"] == (hi, hi + 8)
    np.testing.assert_allclose(refined.points[hi:], vertices[4:])  # the box, moved along
    box = refined.triangles[(refined.triangles[:, 0] >= hi)]
    np.testing.assert_allclose(refined.points[box], vertices[triangles[2:]])  # same box triangles
    floor = refined.triangles[:, 0] < hi
    assert floor.sum() == len(result.triangles)
    assert (refined.albedo[floor] == 0.2).all() and (refined.albedo[~floor] == 0.7).all()
    np.testing.assert_array_equal(refined.triangle_loops[floor], loops[:2][result.triangle_source])
    assert adaptive.apply(scene, {}) is scene


def test_a_bake_with_detail_stores_the_refined_vertices_and_fingerprints_the_artists_mesh():
    from prt_addon import pipeline

    vertices, triangles, normals = ground_under_box()
    scene = ground_scene(vertices, triangles, normals)
    request = pipeline.Request(
        ["Floor"], method="SHADOWED", lmax=3, samples=64, limits={"Floor": (200, 0.0)}, target=0.05
    )
    outcome = pipeline.run(scene, request, raytrace.EmbreeOccluder)
    refinement = outcome.refinements["Floor"]
    assert 0 < refinement.added <= 200
    assert outcome.encoded["Floor"].n_vertices == 4 + refinement.added  # the refined vertices
    record = outcome.records["Floor"]
    assert record.detail["original"] == 4 and record.detail["added"] == refinement.added
    # staleness compares the mesh the artist has: the fingerprint is the unrefined object's
    assert record.geometry_hash == scene.object_fingerprint("Floor")
    assert record.local_hash == scene.local_hashes.get("Floor", "")
    reasons = outcome.plan.groups[0].reasons["Floor"]["detail"]
    assert reasons[0].code == "detail_refined" and reasons[0].values["added"] == refinement.added


def sun_sky(h=64, w=128):
    """A sky of 0.3 and a sun of 3e4 at about 50 degrees (rows are elevation from the top)."""
    image = np.full((h, w, 3), 0.3)
    image[14:16, 40:42] = 3e4
    return image


def test_auto_finds_a_4_vertex_ground_shadowed_by_sampling_it_by_area():
    """The ground's 4 corners are all lit; its pilot's points spread by area see the shadow."""
    from prt_addon import auto, pipeline

    vertices, triangles, normals = ground_under_box(lift=0.3)
    scene = ground_scene(vertices, triangles, normals)
    tracer = raytrace.EmbreeOccluder(vertices, triangles)
    corners = adaptive.Probe(sh.project_equirect(sun_sky(), 6), 6, tracer.occluded, 1e-4)
    lit = np.linalg.norm(corners.scaled(corners.values(vertices[:4], normals[:4])), axis=1)
    unshadowed = np.linalg.norm(corners.scaled(transfer.unshadowed_exact(normals[:4], 6)), axis=1)
    np.testing.assert_allclose(lit, unshadowed, rtol=0.02)  # every corner sees the sun, nearly all the sky
    idx, points, _ = auto._pilot_points(vertices, normals, triangles, 0, 4, auto.PILOT_VERTICES)
    assert list(idx) == [0, 1, 2, 3] and len(points) == auto.PILOT_VERTICES
    request = pipeline.Request(["Floor"], environment=sun_sky(), adaptive=False, target=0.05)
    outcome = pipeline.run(scene, request, raytrace.EmbreeOccluder)
    choice = outcome.plan.choices["Floor"]
    assert choice.method != "UNSHADOWED", choice.text("method")
    # the shadow on the ground changes its light by about a third (its corners alone: 2.5%)
    assert choice.measures["shadow_effect"] > 0.15


@pytest.mark.parametrize("bad", [(-1, 0.0), (10, -0.5), (10, float("nan")), 5, ("many", 0.0), (1, 2, 3)])
def test_bad_limits_are_refused_naming_the_object(bad):
    from prt_addon import pipeline

    with pytest.raises(ValueError, match="object 'Floor'"):
        pipeline.Request(["Floor"], limits={"Floor": bad})


def _grid_floor(n=41, half=2.0):
    """An n x n vertex floor (z = 0) of side 2 * half, its triangles and up normals."""
    x = np.linspace(-half, half, n)
    gx, gy = np.meshgrid(x, x, indexing="ij")
    points = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(n * n)])
    k = np.arange(n * n).reshape(n, n)
    a, b, c, d = k[:-1, :-1].ravel(), k[1:, :-1].ravel(), k[1:, 1:].ravel(), k[:-1, 1:].ravel()
    triangles = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    return points, triangles, np.tile([0.0, 0.0, 1.0], (n * n, 1))


def _grid_under_box():
    """_grid_floor under a unit box floating 0.05 above it: the floor, its triangles and normals,
    and an occluder of both with their ray offset."""
    floor, floor_tris, up = _grid_floor()
    box, box_tris, _ = box_on_floor()
    box = box[4:] + [0.0, 0.0, 0.05]
    scene_points = np.concatenate([floor, box])
    scene_tris = np.concatenate([floor_tris, box_tris[2:] - 4 + len(floor)])
    tracer = raytrace.EmbreeOccluder(scene_points, scene_tris)
    return floor, floor_tris, up, tracer, transfer.default_offset(scene_points)


class _Counting(adaptive.Probe):
    probed = 0

    def measure(self, points, normals, progress=None):
        type(self).probed += len(points)
        return super().measure(points, normals, progress)


TARGET = 0.01  # fine enough that neither run stops before its budget


def test_a_fine_mesh_near_its_budget_probes_the_most_promising_edges_only(monkeypatch):
    """A 41 x 41 floor under a box with a budget of 40: a round probes at most PROBE_SURPLUS
    edges per vertex it may add, so far fewer points than probing every suspect edge, and the
    40 vertices still go where the light bends (what is left about as much as without the cap)."""
    floor, floor_tris, up, tracer, offset = _grid_under_box()
    results = {}
    for surplus in (adaptive.PROBE_SURPLUS, 10**9):
        monkeypatch.setattr(adaptive, "PROBE_SURPLUS", surplus)
        _Counting.probed = 0
        probe = _Counting(sky(4), 4, tracer.occluded, offset, threads=2)
        result = adaptive.refine(
            floor, up, floor_tris, probe, target=TARGET, limits=adaptive.Limits(budget=40)
        )
        results[surplus] = (result, _Counting.probed)
    (capped, capped_probed), (whole, whole_probed) = results.values()
    assert 0 < capped.added <= 40 and 0 < whole.added <= 40
    assert capped.stopped == whole.stopped == "budget"
    assert capped_probed < 0.5 * whole_probed, (capped_probed, whole_probed)
    assert capped.error <= 1.25 * whole.error, (capped.error, whole.error)


def _split_one_by_one(mesh, edges, tri_edges, marked, lengths):
    """The reference for adaptive._split's triangles: each touched triangle split in a loop,
    its longest edge's midpoint joined to the opposite corner and to the other split edges'."""
    new_of_edge = np.full(len(edges), -1, dtype=np.int64)
    chosen = np.flatnonzero(marked)
    new_of_edge[chosen] = len(mesh.points) + np.arange(len(chosen))
    triangles, weights, parents = [], [], []
    for t, (tri, bary, ids) in enumerate(zip(mesh.triangles, mesh.corner_weights, tri_edges, strict=True)):
        if not marked[ids].any():
            continue
        r = int(np.argmax(lengths[ids] - 1e-12 * ids))
        v = [tri[(r + k) % 3] for k in range(3)]
        b = [bary[(r + k) % 3] for k in range(3)]
        e = [ids[(r + k) % 3] for k in range(3)]
        m, mb = new_of_edge[e[0]], 0.5 * (b[0] + b[1])
        children = []
        q, s = new_of_edge[e[1]], new_of_edge[e[2]]
        if q >= 0:
            qb = 0.5 * (b[1] + b[2])
            children += [((m, v[1], q), (mb, b[1], qb)), ((m, q, v[2]), (mb, qb, b[2]))]
        else:
            children.append(((m, v[1], v[2]), (mb, b[1], b[2])))
        if s >= 0:
            sb = 0.5 * (b[2] + b[0])
            children += [((v[0], m, s), (b[0], mb, sb)), ((s, m, v[2]), (sb, mb, b[2]))]
        else:
            children.append(((v[0], m, v[2]), (b[0], mb, b[2])))
        for corners, corner_weights in children:
            triangles.append(corners)
            weights.append(np.stack(corner_weights))
            parents.append(t)
    return np.array(triangles), np.array(weights), np.array(parents)


def test_the_vectorised_split_makes_the_triangles_a_loop_over_them_makes():
    """adaptive._split (every touched triangle at once) against splitting them one by one, on a
    grid floor with random marks made conforming: the same children, corners and parents."""
    floor, floor_tris, up = _grid_floor()
    rng = np.random.default_rng(5)
    for round_ in range(3):
        mesh = adaptive._Mesh(floor, up, floor_tris)
        for _ in range(round_ + 1):  # later rounds split an already split mesh
            edges, tri_edges = adaptive._edges(mesh.triangles)
            lengths = np.linalg.norm(mesh.points[edges[:, 0]] - mesh.points[edges[:, 1]], axis=1)
            marked = adaptive._closure(mesh, edges, tri_edges, rng.random(len(edges)) < 0.05, lengths)
            expected = _split_one_by_one(mesh, edges, tri_edges, marked, lengths)
            before = len(mesh.triangles)

            def midpoints(chosen, mesh=mesh, edges=edges):
                ends = edges[chosen]
                points = 0.5 * (mesh.points[ends[:, 0]] + mesh.points[ends[:, 1]])
                return (
                    points,
                    mesh.normals[ends[:, 0]],
                    mesh.sources[ends[:, 0]],
                    mesh.weights[ends[:, 0]],
                    points,
                )

            kept, parents = adaptive._split(mesh, edges, tri_edges, marked, lengths, [], midpoints)
            new = mesh.triangles[int(kept.sum()) :]
            assert np.array_equal(new, expected[0])
            assert np.array_equal(mesh.corner_weights[int(kept.sum()) :], expected[1])
            assert np.array_equal(parents, expected[2])
            assert len(mesh.triangles) == before - int((~kept).sum()) + len(new)
        assert_conforming(mesh.points, mesh.triangles)


def test_every_new_vertex_is_the_midpoint_of_the_edge_it_splits():
    """A 41 x 41 floor under a box, refined with budgets small and large: edges the closure or a
    missing inside marks, never probed before, get their own midpoint (they once took the last
    probed point's, a vertex metres away that drew bridges across the mesh), so every triangle's
    corners are the vertices it names and every vertex lies on the floor."""
    floor, floor_tris, up, tracer, offset = _grid_under_box()
    for budget in (40, 400):
        probe = adaptive.Probe(sky(4), 4, tracer.occluded, offset, threads=2)
        result = adaptive.refine(
            floor, up, floor_tris, probe, target=TARGET, limits=adaptive.Limits(budget=budget)
        )
        assert 0 < result.added <= budget
        refined = refined_positions(result, floor)
        corners = np.einsum("tck,tkd->tcd", result.corner_weights, floor[floor_tris[result.triangle_source]])
        np.testing.assert_allclose(corners, refined[result.triangles], atol=1e-12)
        assert np.abs(refined[:, 2]).max() < 1e-12 and np.abs(refined[:, :2]).max() <= 2.0 + 1e-12
        assert_conforming(refined, result.triangles)


def test_only_long_triangles_are_probed_inside_and_a_fine_floor_still_converges(monkeypatch):
    """An 81 x 81 floor (edges 1/113 of its size) under a box: no triangle is longer than
    SCREEN_LENGTH_SHARE of the floor, so its edges' midpoints tell and none is probed inside;
    the refinement still brings what is left under the target's DETAIL_SHARE. A 2-triangle
    ground's long triangles are probed inside (a shadow no midpoint sees)."""
    seen = []
    original = adaptive._inside_error

    def recording(mesh, probe, values, fresh, *args):
        corners = mesh.points[mesh.triangles[fresh]]
        seen.append(np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=2).max(axis=1))
        return original(mesh, probe, values, fresh, *args)

    monkeypatch.setattr(adaptive, "_inside_error", recording)
    floor, floor_tris, up = _grid_floor(n=81)
    box, box_tris, _ = box_on_floor()
    box = box[4:] + [0.0, 0.0, 0.05]
    tracer = raytrace.EmbreeOccluder(
        np.concatenate([floor, box]), np.concatenate([floor_tris, box_tris[2:] - 4 + len(floor)])
    )
    probe = adaptive.Probe(sky(4), 4, tracer.occluded, transfer.default_offset(floor), threads=2)
    result = adaptive.refine(floor, up, floor_tris, probe, target=0.003, limits=adaptive.Limits(budget=20000))
    screen = adaptive.SCREEN_LENGTH_SHARE * float(np.linalg.norm(np.ptp(floor, axis=0)))
    assert result.added > 0 and result.error <= adaptive.DETAIL_SHARE * 0.003
    assert float(np.ptp(floor, axis=0).max()) / 80 * math.sqrt(2) < screen  # every triangle short
    assert sum(len(lengths) for lengths in seen) == 0  # so none was probed inside
    coarse = refine_floor(target=0.05)[0]
    assert coarse.added > 0 and len(np.concatenate(seen)) > 0
    assert all((lengths > adaptive.SCREEN_LENGTH_SHARE * 4 * math.sqrt(2)).all() for lengths in seen)


def test_the_pool_holds_at_least_what_the_refined_objects_methods_ask(monkeypatch):
    """A method's ``detail_pool`` raises the automatic pool (glossy asks for 8192: its
    reflections' visibility is the vertices'); the default floor holds otherwise."""
    from prt_addon import methods, pipeline
    from prt_addon.methods.glossy import DETAIL_POOL

    assert methods.get("GLOSSY").detail_pool == DETAIL_POOL > adaptive.DEFAULT_BUDGET
    vertices, triangles, normals = ground_under_box()
    scene = ground_scene(vertices, triangles, normals)
    monkeypatch.setattr(adaptive, "DEFAULT_BUDGET", 100)
    added = {}
    for asked in (0, 300):
        monkeypatch.setattr(type(methods.get("SHADOWED")), "detail_pool", asked)
        request = pipeline.Request(
            ["Floor"], method="SHADOWED", lmax=3, samples=64, adaptive=True, target=0.001
        )
        outcome = pipeline.run(scene, request, raytrace.EmbreeOccluder)
        detail = outcome.plan.groups[0].reasons["Floor"]["detail"]
        pooled = [r for r in detail if r.code == "detail_pool"]
        assert pooled and pooled[0].values["pool"] == max(100, asked)  # spent: the target is tiny
        added[asked] = outcome.refinements["Floor"].added
    assert added[0] <= 100 < added[300] <= 300
