"""Clustered principal component analysis of per-vertex transfer (Sloan, Hall, Hart and Snyder,
"Clustered Principal Components for Precomputed Radiance Transfer", SIGGRAPH 2003).

Each vertex's transfer ``x`` (a row of length ``D``: an SH vector, or a packed glossy matrix)
is approximated in its cluster ``k`` as ``x ~ mean_k + sum_i w_i basis_k,i``. Relighting a
cluster is then linear: the CPU applies each cluster's mean and basis to the lighting once per
rotation (``K (n' + 1)`` products) and a vertex sums its ``n'`` weights.

The fit here:

1. k-means (Lloyd) on the rows, seeded from a deterministic sample of them, distances by one
   matrix product per pass (``|x|^2 - 2 x . c + |c|^2``); long rows may be clustered on their
   projection on a few top principal directions instead (``cluster_rows``), the refinement
   below measuring in the rows themselves;
2. per cluster, PCA of its rows (eigenvectors of the ``D x D`` scatter, or of the Gram matrix
   when the cluster has fewer rows than ``D``);
3. Sloan's refinement: each vertex moves to the cluster whose mean and basis reconstruct it
   best, among its few nearest means (the full search is ``K`` times the cost and moves almost
   nothing more), then the bases are refitted; repeated a few times.

Long rows (glossy matrices per colour channel, ``D = 3 n^2``) may be fitted in a global
subspace first (:func:`subspace`, :class:`Subspace`): their projections on the top principal
directions, the fitted model lifted back.

:func:`shading_error` measures what the codec costs where it matters, the relit result: the
relative RMSE of ``x . L`` over probe lightings (for example the bundled HDRIs' SH vectors).

Shapes: ``X`` is ``(V, D)`` float32 or float64; results are float32 except the error figures.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import math
import os

import numpy as np

from ... import blas

__all__ = ["CPCA", "Subspace", "subspace", "fit", "shading_error", "choose", "spread", "CANDIDATES"]

#: (clusters, vectors) tried by :func:`choose`, in order of per-vertex storage then tables.
CANDIDATES = (
    (1, 4),
    (16, 4),
    (64, 4),
    (64, 8),
    (256, 8),
    (256, 12),
    (256, 16),
    (256, 24),
    (512, 24),
)


@dataclasses.dataclass
class CPCA:
    """A fitted CPCA model.

    Attributes
    ----------
    means : (K, D) float32
    bases : (K, n', D) float32
        Orthonormal rows per cluster (zero rows where a cluster has fewer members than ``n'``).
    cluster : (V,) int32
    weights : (V, n') float32
    """

    means: np.ndarray
    bases: np.ndarray
    cluster: np.ndarray
    weights: np.ndarray

    @property
    def n_clusters(self) -> int:
        return len(self.means)

    @property
    def n_vectors(self) -> int:
        return self.bases.shape[1]

    def reconstruct(self, rows: np.ndarray | None = None) -> np.ndarray:
        """``(V, D)`` float32 rows back (``rows``: a subset of vertex indices)."""
        idx = np.arange(len(self.cluster)) if rows is None else np.asarray(rows)
        k = self.cluster[idx]
        out = self.means[k].astype(np.float32)
        if self.n_vectors:  # one GEMM per cluster, not a gathered (V, n', D) array
            order = np.argsort(k, kind="stable")
            bounds = np.searchsorted(k[order], np.arange(self.n_clusters + 1))
            for c in range(self.n_clusters):
                members = order[bounds[c] : bounds[c + 1]]
                if len(members):
                    out[members] += self.weights[idx[members]] @ self.bases[c]
        return out

    def apply(self, lighting: np.ndarray) -> np.ndarray:
        """Per-vertex ``x . L`` for lighting ``(D,)`` or ``(D, C)``: the relighting path, cluster
        products first (``K (n' + 1)`` of them), then ``n'`` weights a vertex."""
        light = np.asarray(lighting, dtype=np.float32)
        mean_dot = self.means @ light  # (K,) or (K, C)
        basis_dot = np.einsum("kid,d...->ki...", self.bases, light)  # (K, n') or (K, n', C)
        k = self.cluster
        return mean_dot[k] + np.einsum("vi,vi...->v...", self.weights, basis_dot[k])

    @property
    def nbytes_per_vertex(self) -> int:
        return 4 * self.n_vectors + 4

    @property
    def table_nbytes(self) -> int:
        return int(self.means.nbytes + self.bases.nbytes)


def spread(model: CPCA, keep: np.ndarray) -> CPCA:
    """``model``, fitted on the rows where ``keep`` (``(V,)`` bool) is set, as a model of all
    ``V`` rows: the others in one cluster appended with a zero mean and basis, weights 0 (they
    reconstruct to 0 exactly)."""
    keep = np.asarray(keep, dtype=bool)
    if keep.sum() != len(model.cluster):
        raise ValueError(f"the model has {len(model.cluster)} rows, the mask keeps {int(keep.sum())}")
    if keep.all():
        return model
    k, nv, d = model.bases.shape
    cluster = np.full(len(keep), k, dtype=np.int32)
    cluster[keep] = model.cluster
    weights = np.zeros((len(keep), nv), dtype=np.float32)
    weights[keep] = model.weights
    return CPCA(
        means=np.concatenate([model.means, np.zeros((1, d), dtype=np.float32)]),
        bases=np.concatenate([model.bases, np.zeros((1, nv, d), dtype=np.float32)]),
        cluster=cluster,
        weights=weights,
    )


def _nearest(x, x_sq, centres, chunk=16384):
    """Index of each row's nearest centre and the squared distance (one GEMM per chunk)."""
    c_sq = (centres.astype(np.float64) ** 2).sum(axis=1)
    best = np.empty(len(x), dtype=np.int64)
    dist = np.empty(len(x))
    for s in range(0, len(x), chunk):
        d = x_sq[s : s + chunk, None] - 2.0 * (x[s : s + chunk] @ centres.T) + c_sq[None, :]
        best[s : s + chunk] = d.argmin(axis=1)
        dist[s : s + chunk] = d[np.arange(len(d)), best[s : s + chunk]]
    return best, np.maximum(dist, 0.0)


def _cluster_sums(x, assign, k):
    """``(k, D)`` float64 sums of the rows of each cluster (rows grouped by a stable sort; each
    cluster's gathered rows summed in float64, three times faster than ``reduceat``)."""
    order = np.argsort(assign, kind="stable")
    bounds = np.searchsorted(assign[order], np.arange(k + 1))
    sums = np.zeros((k, x.shape[1]))
    for c in range(k):
        if bounds[c + 1] > bounds[c]:
            sums[c] = x[order[bounds[c] : bounds[c + 1]]].sum(axis=0, dtype=np.float64)
    return sums


def _centres(x, assign, k, previous=None):
    """``(k, D)`` the mean row of each cluster in ``assign``, in ``x``'s dtype; an empty
    cluster keeps its ``previous`` centre (0 without one)."""
    counts = np.bincount(assign, minlength=k)
    centres = _cluster_sums(x, assign, k) / np.maximum(counts, 1)[:, None]
    if previous is not None:
        centres = np.where((counts == 0)[:, None], previous, centres)
    return centres.astype(x.dtype)


def _kmeans(x, k, iterations, rng):
    v = len(x)
    x_sq = (x.astype(np.float64) ** 2).sum(axis=1)
    # seeds: a random row, then rows drawn by their distance to the seeds so far (k-means++ on
    # a sample, so seeding costs O(sample k D), not O(V k D))
    sample = rng.choice(v, size=min(v, max(8 * k, 2000)), replace=False)
    xs = x[sample].astype(np.float64)
    xs_sq = (xs**2).sum(axis=1)

    def distances(row):  # squared distances of the sample to one of its rows (one GEMV)
        return np.maximum(xs_sq - 2.0 * (xs @ xs[row]) + xs_sq[row], 0.0)

    first = int(rng.integers(len(xs)))
    centres = [xs[first]]
    d = distances(first)
    for _ in range(1, k):
        total = d.sum()
        pick = int(rng.integers(len(xs))) if total <= 0 else int(rng.choice(len(xs), p=d / total))
        centres.append(xs[pick])
        d = np.minimum(d, distances(pick))
    centres = np.stack(centres).astype(x.dtype)
    assign = None
    for _ in range(iterations):
        new, _ = _nearest(x, x_sq, centres)
        if assign is not None and np.array_equal(new, assign):
            break
        assign = new
        centres = _centres(x, assign, k, centres)
    return assign, centres


#: Above this many times the vectors asked for (in the smaller side of a cluster's rows x D),
#: PCA is a randomized range finder with power iterations instead of a full eigensolve.
RANDOMIZED_ABOVE = 4
OVERSAMPLE = 10
POWER_ITERATIONS = 3


def _pca(rows, n_vectors, rng=None):
    """Mean and the top ``n_vectors`` principal directions ``(n', D)`` of ``rows``.

    Small clusters: an exact eigensolve (of the Gram matrix when rows are fewer than ``D``).
    Large ones (glossy matrices, ``D`` in the thousands): Halko, Martinsson and Tropp's
    randomized range finder (``n' + 10`` columns, 3 power iterations), whose leading directions
    match the exact ones to round-off on transfer data (tested against the eigensolve).
    """
    mean = rows.mean(axis=0)
    centred = (rows - mean).astype(np.float64)
    d = rows.shape[1]
    basis = np.zeros((n_vectors, d))
    rank = n_vectors + OVERSAMPLE
    if len(rows) > 1 and n_vectors > 0 and min(len(rows), d) > RANDOMIZED_ABOVE * rank:
        rng = rng if rng is not None else np.random.default_rng(0)
        q, _ = np.linalg.qr(centred @ rng.standard_normal((d, rank)))
        for _ in range(POWER_ITERATIONS):
            q, _ = np.linalg.qr(centred.T @ q)
            q, _ = np.linalg.qr(centred @ q)
        _, _, vt = np.linalg.svd(q.T @ centred, full_matrices=False)
        basis[:] = vt[:n_vectors]
        return mean, basis
    if len(rows) > 1:
        if len(rows) < d:  # Gram matrix: the same non-zero spectrum, rows x rows
            vals, vecs = np.linalg.eigh(centred @ centred.T)
            top = np.argsort(vals)[::-1][: min(n_vectors, len(rows))]
            dirs = (centred.T @ vecs[:, top]).T
            norms = np.linalg.norm(dirs, axis=1, keepdims=True)
            keep = norms[:, 0] > 1e-12 * max(1.0, float(norms.max(initial=0.0)))
            basis[: keep.sum()] = dirs[keep] / norms[keep]
        else:
            vals, vecs = np.linalg.eigh(centred.T @ centred)
            top = np.argsort(vals)[::-1][:n_vectors]
            basis[: len(top)] = vecs[:, top].T
    return mean, basis


def fit(
    x,
    clusters: int,
    vectors: int,
    *,
    iterations: int = 12,
    refinements: int = 3,
    candidates: int = 4,
    seed: int = 0,
    cluster_rows=None,
    assign=None,
) -> CPCA:
    """Fit CPCA with ``clusters`` clusters of ``vectors`` PCA vectors to rows ``x`` ``(V, D)``.

    ``clusters`` is capped at the number of rows; ``vectors`` at ``D``. Deterministic for a
    given ``seed``. Non-finite rows are refused (ValueError).

    ``cluster_rows`` ``(V, r)``: the rows k-means runs on in place of ``x`` (step 1), for
    example ``x`` projected on its top principal directions (:func:`subspace`): k-means is then
    ``D / r`` times cheaper, and the refinement (step 3) measures in ``x`` itself. ``assign``
    ``(V,)``: clusters to start from in place of k-means (another fit's, with as many clusters).
    """
    x = np.asarray(x)
    if x.ndim != 2 or len(x) == 0:
        raise ValueError(f"CPCA needs rows of shape (V, D) with V > 0, got {x.shape}")
    if not np.isfinite(x).all():
        raise ValueError("CPCA input has non-finite values")
    x = x.astype(np.float32, copy=False)
    v, d = x.shape
    k = max(1, min(int(clusters), v))
    n = max(0, min(int(vectors), d))
    rng = np.random.default_rng(seed)
    if assign is not None:
        assign = np.asarray(assign, dtype=np.int64).reshape(-1)
        if len(assign) != v or (len(assign) and (assign.min() < 0 or assign.max() >= k)):
            raise ValueError(f"CPCA start: {len(assign)} cluster indices below {k} needed for {v} rows")
        centres = _centres(x, assign, k)
    elif cluster_rows is not None:
        y = np.asarray(cluster_rows, dtype=np.float32)
        if y.ndim != 2 or len(y) != v or not np.isfinite(y).all():
            raise ValueError(f"CPCA clustering rows: finite (V, r) with V = {v} needed, got {y.shape}")
        assign, _ = _kmeans(y, k, iterations, rng)
        centres = _centres(x, assign, k)
    else:
        assign, centres = _kmeans(x, k, iterations, rng)
    x_sq = (x.astype(np.float64) ** 2).sum(axis=1)
    means = np.zeros((k, d), dtype=np.float32)
    bases = np.zeros((k, n, d), dtype=np.float32)

    def refit():
        order = np.argsort(assign, kind="stable")
        bounds = np.searchsorted(assign[order], np.arange(k + 1))

        def one(c):  # its own generator: the same draws whichever thread runs it
            members = order[bounds[c] : bounds[c + 1]]
            if len(members) == 0:
                means[c], bases[c] = centres[c], 0.0
            else:
                means[c], bases[c] = _pca(x[members], n, np.random.default_rng((seed, c)))

        _each_cluster(one, k)

    refit()
    c_near = min(candidates, k)
    for _ in range(refinements):
        # candidates: the nearest means; choose by reconstruction error |x - m|^2 - |B (x - m)|^2
        m_sq = (means.astype(np.float64) ** 2).sum(axis=1)
        best = np.empty(v, dtype=np.int64)
        for s in range(0, v, 8192):
            xs = x[s : s + 8192]
            dist = x_sq[s : s + 8192, None] - 2.0 * (xs @ means.T) + m_sq[None, :]
            near = (
                np.argpartition(dist, c_near - 1, axis=1)[:, :c_near]
                if c_near < k
                else np.tile(np.arange(k), (len(xs), 1))
            )
            err = np.take_along_axis(dist, near, axis=1)
            for j in range(near.shape[1]):
                proj = _project(xs, means, bases, near[:, j])
                err[:, j] -= (proj.astype(np.float64) ** 2).sum(axis=1)
            best[s : s + 8192] = near[np.arange(len(xs)), err.argmin(axis=1)]
        if np.array_equal(best, assign):
            break
        assign = best
        refit()
    weights = _project(x, means, bases, assign).astype(np.float32)
    return CPCA(means=means, bases=bases, cluster=assign.astype(np.int32), weights=weights)


@dataclasses.dataclass
class Subspace:
    """A global linear subspace the rows are fitted in: ``x ~ mean + y basis`` with ``y = (x -
    mean) basis^T`` (``basis`` ``(r, D)`` orthonormal rows). CPCA of ``y`` (``r`` columns
    instead of ``D``) lifted back (:meth:`lift`) is CPCA of ``x`` whose error is the subspace's
    truncation plus the fit's in it (orthogonal parts)."""

    mean: np.ndarray
    basis: np.ndarray

    def project(self, x) -> np.ndarray:
        return ((np.asarray(x, dtype=np.float32) - self.mean) @ self.basis.T).astype(np.float32)

    def lift(self, model: CPCA) -> CPCA:
        """``model`` (fitted to :meth:`project`'s rows) in the rows' own space."""
        k, nv, _ = model.bases.shape
        means = (self.mean + model.means @ self.basis).astype(np.float32)
        bases = (model.bases.reshape(k * nv, -1) @ self.basis).reshape(k, nv, -1).astype(np.float32)
        return CPCA(means=means, bases=bases, cluster=model.cluster, weights=model.weights)

    def as_model(self, x) -> CPCA:
        """The subspace itself as a one-cluster model of ``x`` (its truncation error)."""
        return CPCA(
            means=self.mean[None].astype(np.float32),
            bases=self.basis[None].astype(np.float32),
            cluster=np.zeros(len(x), dtype=np.int32),
            weights=self.project(x),
        )


def subspace(x, rank: int, *, seed: int = 0, power_iterations: int = 1) -> Subspace:
    """The rows' mean and their top ``rank`` principal directions by Halko, Martinsson and
    Tropp's randomized range finder (``rank + 10`` columns, ``power_iterations`` power
    iterations), in float32."""
    x = np.asarray(x, dtype=np.float32)
    mean = x.mean(axis=0, dtype=np.float64).astype(np.float32)
    centred = x - mean
    rng = np.random.default_rng(seed)
    width = min(int(rank) + OVERSAMPLE, *centred.shape)
    q, _ = np.linalg.qr(centred @ rng.standard_normal((centred.shape[1], width)).astype(np.float32))
    for _ in range(power_iterations):
        q, _ = np.linalg.qr(centred.T @ q)
        q, _ = np.linalg.qr(centred @ q)
    _, _, vt = np.linalg.svd((q.T @ centred).astype(np.float64), full_matrices=False)
    return Subspace(mean, vt[: min(int(rank), len(vt))].astype(np.float32))


def _each_cluster(work, k: int) -> None:
    """``work(c)`` for every cluster ``c < k``, on as many threads as there are cores, numpy's
    BLAS at one thread each (many small factorizations and products: BLAS's own threads only
    add overhead; numpy releases the GIL inside them, so the threads run side by side)."""
    threads = min(os.cpu_count() or 1, k)
    with blas.single_threaded():
        if threads <= 1:
            for c in range(k):
                work(c)
            return
        with concurrent.futures.ThreadPoolExecutor(threads) as pool:
            for _ in pool.map(work, range(k), chunksize=max(1, k // (4 * threads))):
                pass


def _project(x, means, bases, assign):
    """``B_c (x - m_c)`` for every row with its cluster ``c = assign[row]``: ``(V, n')``, one
    GEMM per cluster (rows grouped by a stable sort), not a gathered ``(V, n', D)`` array."""
    out = np.zeros((len(x), bases.shape[1]), dtype=np.float32)
    if bases.shape[1] == 0:
        return out
    order = np.argsort(assign, kind="stable")
    bounds = np.searchsorted(assign[order], np.arange(len(means) + 1))

    def one(c):
        rows = order[bounds[c] : bounds[c + 1]]
        if len(rows):
            out[rows] = (x[rows] - means[c]) @ bases[c].T

    _each_cluster(one, len(means))
    return out


def shading_error(x, model: CPCA, probes) -> float:
    """Relative RMSE of the relit values over probe lightings: ``|(X - X') P| / |X P|``.

    ``probes``: ``(D, P)`` lighting columns (for SH vectors, one SH projection per probe map and
    rotation and channel).
    """
    p = np.asarray(probes, dtype=np.float64)
    exact = np.asarray(x, dtype=np.float64) @ p
    approx = model.reconstruct().astype(np.float64) @ p
    return float(np.linalg.norm(approx - exact) / max(np.linalg.norm(exact), 1e-300))


def choose(x, probes, target: float, *, candidates=CANDIDATES, seed: int = 0):
    """The first of ``candidates`` whose shading error (:func:`shading_error`) is within
    ``target``, or the last; ``(model, error, tried)`` with ``tried`` a list of
    ``(clusters, vectors, error)`` in the order fitted."""
    tried = []
    model = None
    err = math.inf
    for clusters, vectors in candidates:
        model = fit(x, clusters, vectors, seed=seed)
        err = shading_error(x, model, probes)
        tried.append((model.n_clusters, model.n_vectors, err))
        if err <= target:
            break
    return model, err, tried
