"""Shading normals from normal maps (prt_addon/normals.py) against closed forms and a scan.

Named tolerances: the closed forms agree to float64 round-off (1e-12); the scan's angle step is
pi / 200000 (1.6e-5 rad), so the bent normal agrees with it to 3e-5.
"""

import numpy as np
import pytest

from prt_addon import normals

SCAN_ATOL = 3e-5
FLOAT32_ATOL = 2e-5  # float32 inputs; the bend amplifies their round-off at views 1e-3 off grazing


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def test_a_tangent_space_texel_is_read_in_the_corner_frame():
    rng = np.random.default_rng(0)
    n = _unit(rng.normal(size=(50, 3)))
    t = _unit(np.cross(n, rng.normal(size=(50, 3))))
    sign = np.where(rng.random(50) < 0.5, -1.0, 1.0)
    local = _unit(rng.normal(size=(50, 3)) * [0.5, 0.5, 1.0] + [0.0, 0.0, 1.2])
    color = 0.5 * local + 0.5
    # unit at corners; inside a triangle the interpolated frame is used as it is (MikkTSpace)
    got = normals.tangent_space(color, n, t, sign)
    b = sign[:, None] * np.cross(n, t)
    want = _unit(local[:, :1] * t + local[:, 1:2] * b + local[:, 2:3] * n)
    np.testing.assert_allclose(got, want, atol=1e-12)
    got = normals.tangent_space(color, 0.9 * n, 0.8 * t, sign)
    b = sign[:, None] * np.cross(0.9 * n, 0.8 * t)
    want = _unit(local[:, :1] * 0.8 * t + local[:, 1:2] * b + local[:, 2:3] * 0.9 * n)
    np.testing.assert_allclose(got, want, atol=1e-12)
    # the unperturbed texel (0.5, 0.5, 1) is the surface normal, whatever the frame's sign
    flat = normals.tangent_space(np.tile([0.5, 0.5, 1.0], (50, 1)), n, t, -sign)
    np.testing.assert_allclose(flat, n, atol=1e-12)


@pytest.mark.parametrize("strength", [0.0, 0.3, 1.0, 2.5, -1.0])
def test_strength_blends_towards_the_surface_normal_as_blender_does(strength):
    rng = np.random.default_rng(1)
    n = _unit(rng.normal(size=(20, 3)))
    t = _unit(np.cross(n, [0.3, 0.1, 0.9]))
    color = 0.5 * _unit(rng.normal(size=(20, 3)) + [0, 0, 2.0]) + 0.5
    full = normals.tangent_space(color, n, t, np.ones(20), 1.0)
    got = normals.tangent_space(color, n, t, np.ones(20), strength)
    s = max(strength, 0.0)
    np.testing.assert_allclose(got, _unit(n + s * (full - n)), atol=1e-12)
    obj = normals.object_space(color, n, strength)
    np.testing.assert_allclose(obj, _unit(n + s * (_unit(2.0 * color - 1.0) - n)), atol=1e-12)


def test_degenerate_frames_and_non_finite_texels_give_the_surface_normal():
    n = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    t = np.zeros((3, 3))  # a degenerate UV triangle: no tangent
    color = np.array([[0.5, 0.5, 0.5], [np.nan, 0.5, 1.0], [0.5, 0.5, 1.0]])
    got = normals.tangent_space(color, n, t, np.ones(3))
    assert np.isfinite(got).all()
    np.testing.assert_allclose(got, n, atol=1e-12)
    tiny = normals.tangent_space(
        np.tile([0.9, 0.5, 0.6], (3, 1)), 1e-30 * n, 1e-30 * np.roll(n, 1, 0), np.ones(3)
    )
    assert np.isfinite(tiny).all() and np.allclose(np.linalg.norm(tiny, axis=1), 1.0)


def _cases(count, seed):
    rng = np.random.default_rng(seed)
    ng = np.tile([0.0, 0.0, 1.0], (count, 1))
    n = _unit(rng.normal(size=(count, 3)))  # many of them below the horizon
    i = rng.normal(size=(count, 3))
    i[:, 2] = np.abs(i[:, 2])
    i[: count // 4, 2] *= 1e-3  # grazing views
    return n, ng, _unit(i)


def test_valid_reflection_leaves_the_reflection_just_above_the_surface_and_valid_normals_alone():
    n, ng, i = _cases(4000, 2)
    got = normals.valid_reflection(n, ng, i)
    r = 2.0 * (got * i).sum(1)[:, None] * got - i
    threshold = np.minimum(0.9 * i[:, 2], 0.01)
    assert (r[:, 2] >= threshold - 1e-9).all()
    before = 2.0 * (n * i).sum(1) * (n * ng).sum(1) - i[:, 2]
    valid = before >= threshold
    assert 0.2 < valid.mean() < 0.8
    np.testing.assert_array_equal(got[valid], n[valid])
    # the bent ones lie where Cycles puts them: between Ng and N's side, on the threshold
    bent = ~valid
    np.testing.assert_allclose(r[bent, 2], threshold[bent], atol=1e-9)
    assert (got[bent, 2] >= -1e-12).all()
    np.testing.assert_allclose(np.linalg.norm(got, axis=1), 1.0, atol=1e-12)


def test_valid_reflection_equals_the_scan_from_the_geometric_normal():
    n, ng, i = _cases(400, 3)
    got = normals.valid_reflection(n, ng, i)
    for k in range(0, 400, 7):
        want = normals.valid_reflection_reference(n[k], ng[k], i[k])
        np.testing.assert_allclose(got[k], want, atol=SCAN_ATOL)


def test_valid_reflection_takes_float32_and_a_tilted_surface():
    n, ng, i = _cases(300, 4)
    rot = np.linalg.qr(np.random.default_rng(5).normal(size=(3, 3)))[0]
    got32 = normals.valid_reflection(
        (n @ rot.T).astype(np.float32), (ng @ rot.T).astype(np.float32), (i @ rot.T).astype(np.float32)
    )
    np.testing.assert_allclose(got32, normals.valid_reflection(n, ng, i) @ rot.T, atol=FLOAT32_ATOL)
