"""prt_addon.frames: the rotations a moved bake is relit with, and the reach test."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import box_on_floor

from prt_addon import frames, raytrace, sh
from prt_addon.bases.sh import SHLighting
from prt_addon.scene import SceneArrays


def rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def matrix(rotation, translation=(0.0, 0.0, 0.0), scale=1.0):
    m = np.eye(4)
    m[:3, :3] = scale * rotation
    m[:3, 3] = translation
    return m


def test_rotation_parts_and_angles():
    m0 = matrix(rz(0.3), (1, 2, 3), scale=2.5)
    m1 = matrix(rz(1.1), (-4, 0, 1), scale=2.5)
    np.testing.assert_allclose(frames.rotation_part(m0), rz(0.3), atol=1e-12)  # scale removed
    assert frames.z_angle(frames.relative_rotation(m0, m1)) == pytest.approx(0.8)
    assert frames.z_angle(rx(0.2)) is None
    assert frames.effective_rotation(0.5, None) == 0.5
    assert frames.effective_rotation(0.5, rz(0.8)) == pytest.approx(1.3)
    q = frames.effective_rotation(0.5, rx(0.2))
    np.testing.assert_allclose(q, rz(0.5) @ rx(0.2), atol=1e-12)
    assert frames.effective_rotation(0.5, rz(0.8) @ rx(0.2), z_only=True) == pytest.approx(1.3, abs=0.05)
    np.testing.assert_allclose(frames.to_bake_frame(m0, m1) @ m1, m0, atol=1e-12)


def test_a_lookup_rotation_in_sh_is_the_light_seen_through_it():
    """SHLighting.rotated(Q) against the function itself: L_b(d) = L(Q d), checked at points."""
    rng = np.random.default_rng(3)
    lmax = 5
    light = SHLighting(rng.normal(size=(sh.n_coeffs(lmax), 3)))
    q = rz(0.7) @ rx(-1.1)
    turned = light.rotated(q)
    dirs = rng.normal(size=(64, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    got = sh.evaluate_basis(dirs, lmax) @ turned
    want = sh.evaluate_basis(dirs @ q.T, lmax) @ light.coeffs
    np.testing.assert_allclose(got, want, atol=1e-10)
    np.testing.assert_allclose(light.rotated(rz(0.4)), light.rotated(0.4), atol=1e-12)  # the Mapping sense


def test_reach_finds_the_floor_under_the_box_and_nothing_for_a_lone_one():
    vertices, triangles, normals = box_on_floor()
    far = vertices[4:] + [40.0, 0.0, 5.0]  # a copy of the box far above and away
    points = np.concatenate([vertices, far])
    tris = np.concatenate([triangles, triangles[2:] + 8])
    scene = SceneArrays(
        points,
        np.concatenate([normals, normals[4:]]),
        tris,
        {"albedo": np.full((len(tris), 3), 0.5)},
        {"Floor": (0, 4), "Box": (4, 12), "Far": (12, 20)},
    )
    assert frames.others_in_reach(scene, "Box", raytrace.EmbreeOccluder) == ["Floor"]
    assert frames.others_in_reach(scene, "Floor", raytrace.EmbreeOccluder) == ["Box"]
    assert frames.others_in_reach(scene, "Far", raytrace.EmbreeOccluder) == []
