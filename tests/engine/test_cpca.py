"""CPCA (prt_addon.methods.glossy.cpca): exact where the data allow it, the relighting path equal to the
reconstruction, the error target met by the first candidate that meets it."""

from __future__ import annotations

import numpy as np
import pytest

from prt_addon.methods.glossy import cpca


def _subspace_data(rng, clusters=5, dim=3, d=25, per=200):
    """Rows that lie exactly on ``clusters`` affine subspaces of dimension ``dim``."""
    rows = []
    for _ in range(clusters):
        centre = rng.normal(size=d) * 10.0
        basis = np.linalg.qr(rng.normal(size=(d, dim)))[0].T
        rows.append(centre + rng.normal(size=(per, dim)) @ basis)
    return np.concatenate(rows).astype(np.float32)


def _smooth_rows(rng, v, d):
    """Smooth-ish rows ``(V, D)`` float32: 24 latent factors, a nonlinear mix of three angles
    (their cosines and sines at frequencies 1 to 4), like transfer over a mesh."""
    t = rng.uniform(0, 2 * np.pi, size=(v, 3))
    feats = np.concatenate(
        [np.cos(k * t) for k in range(1, 5)] + [np.sin(k * t) for k in range(1, 5)], axis=1
    )
    return (feats @ rng.normal(size=(24, d))).astype(np.float32)


def test_exact_on_clustered_subspaces():
    x = _subspace_data(np.random.default_rng(0))
    model = cpca.fit(x, 5, 3)
    assert np.abs(model.reconstruct() - x).max() < 1e-3 * np.abs(x).max()
    # orthonormal bases
    gram = np.einsum("kid,kjd->kij", model.bases, model.bases)
    np.testing.assert_allclose(gram, np.broadcast_to(np.eye(3), gram.shape), atol=1e-5)


def test_all_vectors_reproduce_the_rows():
    x = np.random.default_rng(1).normal(size=(300, 16)).astype(np.float32)
    model = cpca.fit(x, 4, 16)
    np.testing.assert_allclose(model.reconstruct(), x, atol=1e-4)


def test_apply_is_the_reconstruction_dotted_with_the_light():
    rng = np.random.default_rng(2)
    x = rng.normal(size=(500, 25)).astype(np.float32)
    model = cpca.fit(x, 8, 4)
    light = rng.normal(size=(25, 3))
    np.testing.assert_allclose(model.apply(light), model.reconstruct() @ light, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(
        model.apply(light[:, 0]), model.reconstruct() @ light[:, 0], rtol=1e-4, atol=1e-4
    )


def test_shading_error_against_a_direct_sum():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(400, 9))
    model = cpca.fit(x, 2, 2)
    probes = rng.normal(size=(9, 5))
    approx = model.reconstruct().astype(np.float64)
    num = sum(((approx[v] - x[v]) @ probes[:, p]) ** 2 for v in range(len(x)) for p in range(5))
    den = sum((x[v] @ probes[:, p]) ** 2 for v in range(len(x)) for p in range(5))
    assert cpca.shading_error(x, model, probes) == pytest.approx(np.sqrt(num / den), rel=1e-6)


def test_more_clusters_and_vectors_reduce_the_error():
    rng = np.random.default_rng(4)
    x = _smooth_rows(rng, 4000, 49)
    probes = rng.normal(size=(49, 8))
    errors = [
        cpca.shading_error(x, cpca.fit(x, k, n), probes) for k, n in ((1, 4), (16, 4), (16, 12), (64, 12))
    ]
    assert errors == sorted(errors, reverse=True)
    assert errors[-1] < 0.5 * errors[0]


def test_choose_stops_at_the_first_candidate_within_the_target():
    rng = np.random.default_rng(5)
    x = (
        _subspace_data(rng, clusters=12, dim=6, d=36, per=150)
        + rng.normal(size=(1800, 36)).astype(np.float32) * 0.01
    )
    probes = rng.normal(size=(36, 6))
    model, err, tried = cpca.choose(x, probes, 0.01)
    assert err <= 0.01 and tried[-1][2] == err
    assert all(e > 0.01 for _, _, e in tried[:-1])
    assert (model.n_clusters, model.n_vectors) == tried[-1][:2]


def test_bad_input_is_refused_and_fits_are_deterministic():
    x = np.random.default_rng(6).normal(size=(200, 9)).astype(np.float32)
    bad = x.copy()
    bad[3, 2] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        cpca.fit(bad, 4, 2)
    with pytest.raises(ValueError, match="shape"):
        cpca.fit(np.zeros((0, 9)), 4, 2)
    a, b = cpca.fit(x, 8, 3, seed=7), cpca.fit(x, 8, 3, seed=7)
    np.testing.assert_array_equal(a.cluster, b.cluster)
    np.testing.assert_array_equal(a.weights, b.weights)
    small = cpca.fit(x[:3], 10, 20)  # more clusters than rows, more vectors than dimensions
    assert small.n_clusters == 3 and small.n_vectors == 9
    np.testing.assert_allclose(small.reconstruct(), x[:3], atol=1e-5)


def test_a_fit_in_the_rows_global_subspace_lifts_back_to_the_same_reconstruction():
    """Rows on 5 affine 3-dimensional subspaces of a 2500-dimensional space (a rank-20 span): the
    randomized range finder's subspace holds them to round-off, the fit of their projections
    lifted back reconstructs them as the fit of the rows themselves does, with orthonormal
    bases; a rank below the span loses what it leaves out."""
    rng = np.random.default_rng(4)
    x = _subspace_data(rng, d=2500, per=120)
    space = cpca.subspace(x, 32, seed=1)
    np.testing.assert_allclose(space.basis @ space.basis.T, np.eye(len(space.basis)), atol=1e-4)
    truncated = space.as_model(x).reconstruct()
    assert np.abs(truncated - x).max() < 1e-3 * np.abs(x).max()
    lifted = space.lift(cpca.fit(space.project(x), 5, 3))
    direct = cpca.fit(x, 5, 3)
    scale = np.abs(x).max()
    assert np.abs(lifted.reconstruct() - x).max() < 2e-3 * scale
    assert np.abs(direct.reconstruct() - x).max() < 2e-3 * scale
    gram = np.einsum("kid,kjd->kij", lifted.bases, lifted.bases)
    np.testing.assert_allclose(gram, np.broadcast_to(np.eye(3), gram.shape), atol=1e-4)
    small = cpca.subspace(x, 8, seed=1)
    assert np.linalg.norm(small.as_model(x).reconstruct() - x) > 100.0 * np.linalg.norm(truncated - x)


def test_clustering_on_the_top_directions_fits_as_clustering_on_the_rows():
    """Rows on 5 affine 3-dimensional subspaces of a 2500-dimensional space, clustered on their
    projection on 16 top principal directions (``cluster_rows``): exact as the fit clustered on
    the rows themselves; a fit started from its clusters (``assign``) the same; bad clustering
    rows or starting clusters are refused."""
    rng = np.random.default_rng(8)
    x = _subspace_data(rng, d=2500, per=120)
    top = cpca.subspace(x, 16, seed=1).project(x)
    model = cpca.fit(x, 5, 3, cluster_rows=top)
    scale = np.abs(x).max()
    assert np.abs(model.reconstruct() - x).max() < 2e-3 * scale
    again = cpca.fit(x, 5, 3, assign=model.cluster)
    np.testing.assert_array_equal(again.cluster, model.cluster)
    assert np.abs(again.reconstruct() - x).max() < 2e-3 * scale
    with pytest.raises(ValueError, match="clustering rows"):
        cpca.fit(x, 5, 3, cluster_rows=top[:10])
    with pytest.raises(ValueError, match="cluster indices"):
        cpca.fit(x, 5, 3, assign=np.full(len(x), 5))


def test_clustering_on_the_top_directions_costs_little_on_smooth_data():
    """Smooth transfer-like rows (a few latent factors mixed nonlinearly, rank 24, 2401 wide):
    clustered on their 8 top principal directions the shading error is within 10% of clustering
    on the rows (measured 4.7% above it)."""
    rng = np.random.default_rng(4)
    x = _smooth_rows(rng, 3000, 2401)
    probes = rng.normal(size=(2401, 8))
    top = cpca.subspace(x, 8, seed=1).project(x)
    direct = cpca.shading_error(x, cpca.fit(x, 32, 4), probes)
    projected = cpca.shading_error(x, cpca.fit(x, 32, 4, cluster_rows=top), probes)
    assert projected <= 1.1 * direct, (projected, direct)
