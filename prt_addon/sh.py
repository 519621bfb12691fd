"""Real spherical harmonics: evaluation, projection of equirectangular maps, and rotation.

References
----------
- Basis and recurrences: fully normalized associated Legendre functions, e.g. Holmes and
  Featherstone, "A unified approach to the Clenshaw summation and the recursive computation of
  very high degree and order normalised associated Legendre functions", J. Geodesy 76, 2002.
  The sectoral terms are carried as ``P_l^m(z) / sin(theta)^m`` times ``Re/Im (x + i y)^m``
  (no ``atan2``, no division at the poles).
- Rotation: Ivanic and Ruedenberg, "Rotation Matrices for Real Spherical Harmonics. Direct
  Determination by Recursion", J. Phys. Chem. 100(15), 1996, with the corrections in
  J. Phys. Chem. A 102(45), 1998.
- Equirectangular layout: Blender's Environment Texture node (measured with Cycles, see
  ``shared/prt-notes.md``): direction ``(x, y, z)`` maps to ``u = 0.5 - atan2(y, x) / 2 pi``,
  ``v = 0.5 + asin(z) / pi``; row 0 of an image array is the top (``v = 1``, +Z).

Conventions
-----------
- Index order ``k = l * (l + 1) + m`` for ``l = 0..lmax``, ``m = -l..l``; ``(lmax + 1) ** 2``
  coefficients in all.
- Real, orthonormal on the unit sphere (``integral Y_k Y_j dOmega = delta_kj``), **without** the
  Condon-Shortley phase: ``Y_1^-1 = c y``, ``Y_1^0 = c z``, ``Y_1^1 = c x`` with
  ``c = sqrt(3 / 4 pi)``; ``Y_l^m`` is proportional to ``cos(m phi)`` for ``m > 0`` and to
  ``sin(|m| phi)`` for ``m < 0``, with ``phi`` measured from +X towards +Y. This is scipy's and
  sphericart's convention; EEVEE, Filament and google/spherical-harmonics include the phase
  ``(-1)^m``. :func:`convert_phase` converts coefficient arrays between the two.
- Z up, right-handed (Blender's world axes). Radiance in linear scene units.
"""

from __future__ import annotations

import functools
import math

import numpy as np

__all__ = [
    "n_coeffs",
    "index",
    "degrees_orders",
    "evaluate_basis",
    "evaluate_basis_reference",
    "convert_phase",
    "equirect_directions",
    "equirect_solid_angles",
    "project_equirect",
    "reconstruct",
    "rotation_matrix",
    "rotation_matrix_z",
    "mapping_node_rotation",
    "clamped_cosine_zonal",
    "irradiance",
    "irradiance_reference",
]


# ---------------------------------------------------------------------------------------------
# Indexing


def n_coeffs(lmax: int) -> int:
    """Number of coefficients up to band ``lmax``: ``(lmax + 1) ** 2``."""
    return (int(lmax) + 1) ** 2


def index(l: int, m: int) -> int:
    """Flat index ``l * (l + 1) + m`` of ``Y_l^m``."""
    if not -l <= m <= l:
        raise ValueError(f"m must satisfy -l <= m <= l, got l={l}, m={m}")
    return l * (l + 1) + m


@functools.lru_cache(maxsize=64)
def degrees_orders(lmax: int) -> tuple[np.ndarray, np.ndarray]:
    """Arrays ``(l, m)`` of length ``(lmax + 1) ** 2`` in flat index order (read-only)."""
    ls = np.concatenate([np.full(2 * l + 1, l) for l in range(lmax + 1)])
    ms = np.concatenate([np.arange(-l, l + 1) for l in range(lmax + 1)])
    ls.setflags(write=False)
    ms.setflags(write=False)
    return ls, ms


def _check_lmax(lmax) -> int:
    if isinstance(lmax, bool) or not isinstance(lmax, (int, np.integer)) or lmax < 0:
        raise ValueError(f"lmax must be a non-negative integer, got {lmax!r}")
    return int(lmax)


def _unit_directions(directions, dtype) -> np.ndarray:
    d = np.asarray(directions, dtype=np.float64)
    if d.ndim != 2 or d.shape[1] != 3:
        raise ValueError(f"directions must have shape (N, 3), got {d.shape}")
    norms = np.linalg.norm(d, axis=1)
    bad = ~np.isfinite(norms) | (norms < 1e-12)
    if bad.any():
        raise ValueError(f"{int(bad.sum())} directions are zero, NaN or infinite")
    return (d / norms[:, None]).astype(dtype, copy=False)


# ---------------------------------------------------------------------------------------------
# Evaluation


@functools.lru_cache(maxsize=64)
def _recurrence_tables(lmax: int):
    """Coefficients of the normalized Legendre recurrences, float64.

    ``sectoral[m]``: ``Q_m^m = sectoral[m] * Q_{m-1}^{m-1}``; ``a[l, m]``, ``b[l, m]``:
    ``Q_l^m = a (z Q_{l-1}^m - b Q_{l-2}^m)`` for ``l >= m + 2``; ``Q_{m+1}^m = sqrt(2m+3) z Q_m^m``.
    """
    sectoral = np.ones(lmax + 1)
    for m in range(1, lmax + 1):
        sectoral[m] = math.sqrt((2 * m + 1) / (2 * m))
    a = np.zeros((lmax + 1, lmax + 1))
    b = np.zeros((lmax + 1, lmax + 1))
    for m in range(lmax + 1):
        for l in range(m + 2, lmax + 1):
            a[l, m] = math.sqrt((4 * l * l - 1) / (l * l - m * m))
            b[l, m] = math.sqrt(((l - 1) ** 2 - m * m) / (4 * (l - 1) ** 2 - 1))
    return sectoral, a, b


def _legendre_over_sin(z: np.ndarray, lmax: int) -> dict[tuple[int, int], np.ndarray]:
    """``Q_l^m(z) = Pbar_l^m(z) / sin(theta)^m`` for ``0 <= m <= l <= lmax``.

    ``Pbar`` is normalized so that ``Y_l^0 = Pbar_l^0`` and ``Y_l^{+-m} = sqrt(2) Pbar_l^m
    cos/sin(m phi)``; ``Q`` is a polynomial in ``z``, finite at the poles.
    """
    sectoral, a, b = _recurrence_tables(lmax)
    dtype = z.dtype
    q: dict[tuple[int, int], np.ndarray] = {}
    diag = np.full_like(z, 1.0 / math.sqrt(4.0 * math.pi))
    for m in range(lmax + 1):
        if m > 0:
            diag = diag * dtype.type(sectoral[m])
        q[m, m] = diag
        if m + 1 <= lmax:
            q[m + 1, m] = dtype.type(math.sqrt(2 * m + 3)) * z * diag
        for l in range(m + 2, lmax + 1):
            q[l, m] = dtype.type(a[l, m]) * (z * q[l - 1, m] - dtype.type(b[l, m]) * q[l - 2, m])
    return q


def evaluate_basis(directions, lmax: int, *, dtype=np.float64) -> np.ndarray:
    """Real orthonormal SH basis at directions.

    Parameters
    ----------
    directions : (N, 3) array_like
        Directions (normalized here; zero, NaN or infinite ones are rejected).
    lmax : int
        Highest band (any non-negative integer; stable to well beyond 100).
    dtype : {numpy.float64, numpy.float32}
        Arithmetic precision. float32 keeps about 1e-6 relative accuracy to ``lmax`` 30.

    Returns
    -------
    (N, (lmax + 1) ** 2) ndarray of ``dtype``
        ``Y[i, l * (l + 1) + m]``, no Condon-Shortley phase (see the module docstring).
    """
    lmax = _check_lmax(lmax)
    dtype = np.dtype(dtype)
    if dtype not in (np.float32, np.float64):
        raise ValueError(f"dtype must be float32 or float64, got {dtype}")
    d = _unit_directions(directions, dtype)
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    q = _legendre_over_sin(z, lmax)
    out = np.empty((len(d), n_coeffs(lmax)), dtype=dtype)
    root2 = dtype.type(math.sqrt(2.0))
    # Re/Im of (x + i y)^m = sin(theta)^m (cos m phi, sin m phi), by complex multiplication.
    c_m, s_m = np.ones_like(x), np.zeros_like(x)
    for m in range(lmax + 1):
        if m > 0:
            c_m, s_m = c_m * x - s_m * y, c_m * y + s_m * x
        for l in range(m, lmax + 1):
            base = l * (l + 1)
            if m == 0:
                out[:, base] = q[l, 0]
            else:
                scaled = root2 * q[l, m]
                out[:, base + m] = scaled * c_m
                out[:, base - m] = scaled * s_m
    return out


def evaluate_basis_reference(direction, lmax: int, *, digits: int = 50) -> list:
    """All basis values at one direction in high precision with mpmath (tests only; slow).

    A different algorithm from :func:`evaluate_basis`: the explicit Rodrigues-formula sum
    ``P_l^m(z) = (1 - z^2)^(m/2) d^m/dz^m P_l(z)``, ``P_l(z) = 2^-l sum_k (-1)^k C(l, k)
    C(2l - 2k, l) z^(l - 2k)``, with factorials evaluated exactly and ``atan2`` for the azimuth.
    The sum cancels catastrophically in floating point but not at ``digits`` decimal digits.

    Returns
    -------
    list of mpmath.mpf, length ``(lmax + 1) ** 2``, flat index order.
    """
    import mpmath

    with mpmath.workdps(digits):
        x, y, z = (mpmath.mpf(float(c)) for c in direction)
        r = mpmath.sqrt(x * x + y * y + z * z)
        x, y, z = x / r, y / r, z / r
        s = mpmath.sqrt(max(mpmath.mpf(0), 1 - z * z))
        phi = mpmath.atan2(y, x)
        out = []
        for l in range(lmax + 1):
            row = {}
            for am in range(l + 1):
                deriv = mpmath.mpf(0)
                for k in range(l // 2 + 1):
                    power = l - 2 * k
                    if power < am:
                        continue
                    coeff = (-1) ** k * math.comb(l, k) * math.comb(2 * l - 2 * k, l)
                    falling = math.factorial(power) // math.factorial(power - am)
                    deriv += coeff * falling * z ** (power - am)
                p = deriv / mpmath.mpf(2) ** l * s**am
                norm = mpmath.sqrt(
                    (2 * l + 1)
                    / (4 * mpmath.pi)
                    * mpmath.mpf(math.factorial(l - am))
                    / math.factorial(l + am)
                )
                row[am] = norm * p
            for m in range(-l, l + 1):
                if m == 0:
                    out.append(row[0])
                elif m > 0:
                    out.append(mpmath.sqrt(2) * row[m] * mpmath.cos(m * phi))
                else:
                    out.append(mpmath.sqrt(2) * row[-m] * mpmath.sin(-m * phi))
        return out


def convert_phase(coeffs, lmax: int | None = None) -> np.ndarray:
    """Convert coefficients between this module's convention and the Condon-Shortley one.

    Multiplies coefficient ``l * (l + 1) + m`` by ``(-1) ** m``; the operation is its own
    inverse, so the same call converts in both directions.

    Parameters
    ----------
    coeffs : ((lmax + 1) ** 2, ...) array_like
        Coefficients along axis 0 (any trailing shape, e.g. RGB).
    lmax : int, optional
        Checked against the length of axis 0 when given.
    """
    c = np.array(coeffs, dtype=np.result_type(np.asarray(coeffs).dtype, np.float32))
    n = c.shape[0]
    l_found = math.isqrt(n) - 1
    if (l_found + 1) ** 2 != n or (lmax is not None and lmax != l_found):
        raise ValueError(
            f"axis 0 has {n} coefficients, not (lmax + 1) ** 2"
            + (f" for lmax {lmax}" if lmax is not None else "")
        )
    _, ms = degrees_orders(l_found)
    signs = np.where(ms % 2 == 0, 1.0, -1.0).reshape((-1,) + (1,) * (c.ndim - 1))
    return c * signs


# ---------------------------------------------------------------------------------------------
# Equirectangular maps


def _row_z_edges(height: int) -> np.ndarray:
    """``z = sin(elevation)`` at the ``height + 1`` row edges, top (+1) to bottom (-1)."""
    elevation = np.pi * (0.5 - np.arange(height + 1) / height)
    z = np.sin(elevation)
    z[0], z[-1] = 1.0, -1.0
    return z


def _column_phi_edges(width: int) -> np.ndarray:
    """Azimuth ``phi = atan2(y, x)`` at the ``width + 1`` column edges (decreasing, u = j / W)."""
    return 2.0 * np.pi * (0.5 - np.arange(width + 1) / width)


def equirect_directions(height: int, width: int) -> np.ndarray:
    """Unit direction at each pixel centre of an equirectangular map, Blender's layout.

    Returns
    -------
    (height, width, 3) ndarray of float64
        Row 0 is the top (+Z); the centre column looks along +X; +Y is a quarter to the left.
    """
    elevation = np.pi * (0.5 - (np.arange(height) + 0.5) / height)
    phi = 2.0 * np.pi * (0.5 - (np.arange(width) + 0.5) / width)
    ce, se = np.cos(elevation)[:, None], np.sin(elevation)[:, None]
    return np.stack(np.broadcast_arrays(ce * np.cos(phi), ce * np.sin(phi), se), axis=-1)


def equirect_solid_angles(height: int, width: int) -> np.ndarray:
    """Exact solid angle of each pixel, ``(2 pi / W) (z_top - z_bottom)``; ``(height,)``, sums to 4 pi / W per column."""
    z = _row_z_edges(height)
    return (2.0 * np.pi / width) * (z[:-1] - z[1:])


@functools.lru_cache(maxsize=16)
def _row_integrals(height: int, lmax: int) -> np.ndarray:
    """``int Pbar_l^m(z) dz`` over each row, Gauss-Legendre per row; ``(height, n_lm)``.

    Column ``l (l + 1) / 2 + m`` for ``0 <= m <= l``. ``Pbar`` includes ``sin(theta)^m``.
    """
    n_nodes = lmax // 2 + 3
    nodes, weights = np.polynomial.legendre.leggauss(n_nodes)
    z_edges = _row_z_edges(height)
    top, bottom = z_edges[:-1, None], z_edges[1:, None]
    half = 0.5 * (top - bottom)
    z = (0.5 * (top + bottom) + half * nodes[None, :]).ravel()
    w = (half * weights[None, :]).ravel()
    q = _legendre_over_sin(z, lmax)
    sin_theta = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    table = np.empty((height, (lmax + 1) * (lmax + 2) // 2))
    for l in range(lmax + 1):
        for m in range(l + 1):
            values = q[l, m] * sin_theta**m * w
            table[:, l * (l + 1) // 2 + m] = values.reshape(height, n_nodes).sum(axis=1)
    table.setflags(write=False)
    return table


@functools.lru_cache(maxsize=16)
def _column_integrals(width: int, lmax: int) -> np.ndarray:
    """``int trig_m(phi) dphi`` over each column (exact); ``(width, 2 lmax + 1)``, column ``lmax + m``.

    ``trig_0 = 1``, ``trig_m = sqrt(2) cos(m phi)`` (m > 0), ``sqrt(2) sin(|m| phi)`` (m < 0).
    """
    edges = _column_phi_edges(width)
    left, right = edges[:-1], edges[1:]  # phi decreases with the column index
    table = np.empty((width, 2 * lmax + 1))
    table[:, lmax] = left - right
    root2 = math.sqrt(2.0)
    for m in range(1, lmax + 1):
        table[:, lmax + m] = root2 * (np.sin(m * left) - np.sin(m * right)) / m
        table[:, lmax - m] = root2 * (np.cos(m * right) - np.cos(m * left)) / m
    table.setflags(write=False)
    return table


def project_equirect(image, lmax: int, *, rows_per_chunk: int = 256) -> np.ndarray:
    """SH coefficients of an equirectangular image, exactly integrated per pixel.

    The image is taken as piecewise constant over its pixels, laid out as Blender's Environment
    Texture node maps it (row 0 at the top, +X at the centre). Each coefficient is
    ``sum_pixels L * integral_pixel Y dOmega``: the azimuthal integral is closed-form and the
    polar one Gauss-Legendre (exact for the polynomial part), so a constant map projects to
    exactly ``sqrt(4 pi) L`` in the DC term and zero elsewhere. Accumulation is float64 whatever
    the input dtype; memory stays bounded by processing ``rows_per_chunk`` rows at a time.

    Parameters
    ----------
    image : (H, W, C) or (H, W) array_like
        Linear radiance. Any size (a non-2:1 map is stretched over the sphere, as Blender does).
        NaN, infinite or negative pixels are rejected; use :func:`prt_addon.envmap.sanitize`.
    lmax : int

    Returns
    -------
    ((lmax + 1) ** 2, C) ndarray of float64  (``((lmax + 1) ** 2,)`` for a 2-D image)
    """
    lmax = _check_lmax(lmax)
    img = np.asarray(image)
    squeeze = img.ndim == 2
    if squeeze:
        img = img[:, :, None]
    if img.ndim != 3 or img.shape[0] < 1 or img.shape[1] < 1:
        raise ValueError(f"image must have shape (H, W, C) or (H, W), got {np.shape(image)}")
    if not np.issubdtype(img.dtype, np.floating) and not np.issubdtype(img.dtype, np.integer):
        raise ValueError(f"image must hold numbers, got dtype {img.dtype}")
    height, width, channels = img.shape
    rows = _row_integrals(height, lmax)
    cols = _column_integrals(width, lmax)
    coeffs = np.zeros((n_coeffs(lmax), channels))
    for start in range(0, height, rows_per_chunk):
        block = np.asarray(img[start : start + rows_per_chunk], dtype=np.float64)
        if not np.isfinite(block).all() or (block < 0).any():
            raise ValueError(
                "image has NaN, infinite or negative pixels; clean it with prt_addon.envmap.sanitize"
            )
        # (rows, W, C) x (W, 2 lmax + 1) -> (rows, 2 lmax + 1, C): azimuthal integrals per row.
        per_row = np.einsum("rwc,wm->rmc", block, cols, optimize=True)
        row_w = rows[start : start + rows_per_chunk]
        for l in range(lmax + 1):
            base = l * (l + 1)
            tri = l * (l + 1) // 2
            # coefficient (l, m) = sum_r Pbar_l^|m| integral(r) * per_row[r, lmax + m]
            weights = row_w[:, tri + np.abs(np.arange(-l, l + 1))]  # (rows, 2l + 1)
            coeffs[base - l : base + l + 1] += np.einsum(
                "rm,rmc->mc", weights, per_row[:, lmax - l : lmax + l + 1]
            )
    return coeffs[:, 0] if squeeze else coeffs


def reconstruct(coeffs, directions, *, window=None) -> np.ndarray:
    """Evaluate an SH expansion at directions.

    Parameters
    ----------
    coeffs : ((lmax + 1) ** 2, ...) array_like
    directions : (N, 3) array_like
    window : (lmax + 1,) array_like, optional
        Per-band factors (see :mod:`prt_addon.windowing`).

    Returns
    -------
    (N, ...) ndarray of float64
    """
    c = np.asarray(coeffs, dtype=np.float64)
    lmax = math.isqrt(c.shape[0]) - 1
    if (lmax + 1) ** 2 != c.shape[0]:
        raise ValueError(f"axis 0 has {c.shape[0]} coefficients, not (lmax + 1) ** 2")
    if window is not None:
        ls, _ = degrees_orders(lmax)
        c = c * np.asarray(window, dtype=np.float64)[ls].reshape((-1,) + (1,) * (c.ndim - 1))
    basis = evaluate_basis(directions, lmax)
    return np.tensordot(basis, c, axes=(1, 0))


# ---------------------------------------------------------------------------------------------
# Rotation


def _check_rotation(R) -> np.ndarray:
    r = np.asarray(R, dtype=np.float64)
    if r.shape != (3, 3):
        raise ValueError(f"R must be a 3x3 matrix, got shape {r.shape}")
    if not np.isfinite(r).all():
        raise ValueError("R contains NaN or infinite values")
    if np.abs(r @ r.T - np.eye(3)).max() > 1e-6 or np.linalg.det(r) < 0:
        raise ValueError("R must be a proper rotation (orthonormal, determinant +1)")
    return r


@functools.lru_cache(maxsize=64)
def _band_tables(l: int):
    """Constant parts of the Ivanic-Ruedenberg recurrence for band ``l >= 2``.

    Returns ``u, v, w`` ((2l+1, 2l+1) coefficient arrays) and the selection matrices that turn
    the three ``P_i`` blocks ((2l-1, 2l+1), rows = band l-1 orders) into the U, V, W terms.
    """
    size, prev = 2 * l + 1, 2 * l - 1
    u = np.zeros((size, size))
    v = np.zeros((size, size))
    w = np.zeros((size, size))
    for mi, m in enumerate(range(-l, l + 1)):
        for ni, n in enumerate(range(-l, l + 1)):
            d0 = 1.0 if m == 0 else 0.0
            denom = (l + n) * (l - n) if abs(n) < l else 2 * l * (2 * l - 1)
            u[mi, ni] = math.sqrt((l + m) * (l - m) / denom)
            v[mi, ni] = 0.5 * math.sqrt((1 + d0) * (l + abs(m) - 1) * (l + abs(m)) / denom) * (1 - 2 * d0)
            w[mi, ni] = -0.5 * math.sqrt(max(0, (l - abs(m) - 1) * (l - abs(m))) / denom) * (1 - d0)

    def row(a):  # row of order a of band l-1, or None outside it
        return a + l - 1 if -(l - 1) <= a <= l - 1 else None

    # Selection matrices S (size x prev): term = S_plus @ P_plus + S_minus @ P_minus (+ E0 @ P_0).
    e0 = np.zeros((size, prev))
    v_plus, v_minus = np.zeros((size, prev)), np.zeros((size, prev))
    w_plus, w_minus = np.zeros((size, prev)), np.zeros((size, prev))
    for mi, m in enumerate(range(-l, l + 1)):
        if (r := row(m)) is not None:
            e0[mi, r] = 1.0
        if m == 0:
            v_plus[mi, row(1)] += 1.0
            v_minus[mi, row(-1)] += 1.0
        elif m > 0:
            d1 = 1.0 if m == 1 else 0.0
            if (r := row(m - 1)) is not None:
                v_plus[mi, r] += math.sqrt(1 + d1)
            if (r := row(-m + 1)) is not None:
                v_minus[mi, r] -= 1 - d1
            if (r := row(m + 1)) is not None:
                w_plus[mi, r] += 1.0
            if (r := row(-m - 1)) is not None:
                w_minus[mi, r] += 1.0
        else:
            d1 = 1.0 if m == -1 else 0.0
            if (r := row(m + 1)) is not None:
                v_plus[mi, r] += 1 - d1
            if (r := row(-m - 1)) is not None:
                v_minus[mi, r] += math.sqrt(1 + d1)
            if (r := row(m - 1)) is not None:
                w_plus[mi, r] += 1.0
            if (r := row(-m + 1)) is not None:
                w_minus[mi, r] -= 1.0
    tables = (u, v, w, e0, v_plus, v_minus, w_plus, w_minus)
    for t in tables:
        t.setflags(write=False)
    return tables


def _rotation_blocks(r: np.ndarray, lmax: int) -> list[np.ndarray]:
    """Per-band rotation blocks ``[R^0, R^1, ..., R^lmax]``."""
    # Band 1 in (y, z, x) order: R1[m, n] for m, n = -1, 0, 1.
    perm = [1, 2, 0]
    r1 = r[np.ix_(perm, perm)]
    blocks = [np.ones((1, 1)), r1]
    for l in range(2, lmax + 1):
        prev = blocks[-1]
        u, v, w, e0, v_plus, v_minus, w_plus, w_minus = _band_tables(l)
        size, n_prev = 2 * l + 1, 2 * l - 1
        # P_i[a, b] for a in band l-1, b in band l, i in (-1, 0, 1): prev @ B_i.
        p = []
        for i in (0, 1, 2):  # rows of r1 for i = -1, 0, 1
            b = np.zeros((n_prev, size))
            b[:, 1 : size - 1] = r1[i, 1] * np.eye(n_prev)
            b[n_prev - 1, size - 1] += r1[i, 2]  # b = l: R1[i, 1] prev[a, l-1] - R1[i, -1] prev[a, -(l-1)]
            b[0, size - 1] -= r1[i, 0]
            b[0, 0] += r1[i, 2]  # b = -l: R1[i, 1] prev[a, -(l-1)] + R1[i, -1] prev[a, l-1]
            b[n_prev - 1, 0] += r1[i, 0]
            p.append(prev @ b)
        p_minus, p_zero, p_plus = p
        blocks.append(
            u * (e0 @ p_zero)
            + v * (v_plus @ p_plus + v_minus @ p_minus)
            + w * (w_plus @ p_plus + w_minus @ p_minus)
        )
    return blocks


def rotation_matrix(R, lmax: int) -> np.ndarray:
    """Block-diagonal SH rotation matrix.

    Parameters
    ----------
    R : (3, 3) array_like
        A proper rotation matrix (checked to 1e-6).
    lmax : int

    Returns
    -------
    ((lmax + 1) ** 2, (lmax + 1) ** 2) ndarray of float64
        ``M`` such that ``M @ c`` are the coefficients of ``g(d) = f(R.T @ d)`` when ``c`` are
        those of ``f``; equivalently ``M @ Y(d) = Y(R @ d)``. Orthogonal; block ``l`` is
        ``M[l*l:(l+1)**2, l*l:(l+1)**2]``. Rotations about Z take the closed-form path
        (:func:`rotation_matrix_z`).
    """
    lmax = _check_lmax(lmax)
    r = _check_rotation(R)
    if abs(r[2, 2] - 1.0) < 1e-12 and np.abs(r[2, :2]).max() < 1e-12 and np.abs(r[:2, 2]).max() < 1e-12:
        return rotation_matrix_z(math.atan2(r[1, 0], r[0, 0]), lmax)
    out = np.zeros((n_coeffs(lmax), n_coeffs(lmax)))
    for l, block in enumerate(_rotation_blocks(r, lmax)):
        out[l * l : (l + 1) ** 2, l * l : (l + 1) ** 2] = block
    return out


def rotation_matrix_z(angle: float, lmax: int) -> np.ndarray:
    """:func:`rotation_matrix` of the rotation by ``angle`` radians about +Z (counter-clockwise
    seen from above), in closed form: each ``(cos m phi, sin m phi)`` pair turns by ``m * angle``.
    """
    lmax = _check_lmax(lmax)
    if not math.isfinite(angle):
        raise ValueError(f"angle must be finite, got {angle!r}")
    out = np.zeros((n_coeffs(lmax), n_coeffs(lmax)))
    for l in range(lmax + 1):
        base = l * (l + 1)
        out[base, base] = 1.0
        for m in range(1, l + 1):
            c, s = math.cos(m * angle), math.sin(m * angle)
            # g(phi) = f(phi - angle): a cos(m(phi - t)) + b sin(m(phi - t))
            out[base + m, base + m] = c
            out[base + m, base - m] = -s
            out[base - m, base + m] = s
            out[base - m, base - m] = c
    return out


def mapping_node_rotation(angle_z: float) -> np.ndarray:
    """The rotation ``R`` for :func:`rotation_matrix` that matches a Mapping node with Z rotation
    ``angle_z`` (radians, type Point or Vector) in front of an Environment Texture node.

    The node rotates the lookup vector: the world seen in direction ``d`` is the image at
    ``Rz(angle_z) @ d``, i.e. ``g(d) = f(R.T @ d)`` with ``R = Rz(-angle_z)``. The sense is
    checked against Cycles in the tests.
    """
    c, s = math.cos(angle_z), math.sin(angle_z)
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


# ---------------------------------------------------------------------------------------------
# Convolution with the clamped cosine


def clamped_cosine_zonal(lmax: int) -> np.ndarray:
    """Convolution factors ``A_l`` of ``max(0, cos theta)`` (Ramamoorthi and Hanrahan 2001).

    ``E_lm = A_l L_lm`` turns radiance coefficients into irradiance ones:
    ``A = pi, 2 pi / 3, pi / 4, 0, -pi / 24, 0, pi / 64, ...``; zero for odd ``l >= 3``. Closed
    form for even ``l``: ``2 pi (-1)^(l/2 - 1) / ((l + 2)(l - 1)) * l! / (2^l ((l/2)!)^2)``,
    evaluated with a ratio recurrence (no factorial overflow).

    Returns
    -------
    (lmax + 1,) ndarray of float64
    """
    lmax = _check_lmax(lmax)
    a = np.zeros(lmax + 1)
    a[0] = math.pi
    if lmax >= 1:
        a[1] = 2.0 * math.pi / 3.0
    central = 1.0  # l! / (2^l ((l/2)!)^2), updated by its ratio between even l
    for l in range(2, lmax + 1, 2):
        central *= (l - 1) / l
        a[l] = 2.0 * math.pi * (-1) ** (l // 2 - 1) / ((l + 2) * (l - 1)) * central
    return a


def irradiance(coeffs) -> np.ndarray:
    """Irradiance coefficients ``E_lm = A_l L_lm`` from radiance coefficients (axis 0)."""
    c = np.asarray(coeffs, dtype=np.float64)
    lmax = math.isqrt(c.shape[0]) - 1
    if (lmax + 1) ** 2 != c.shape[0]:
        raise ValueError(f"axis 0 has {c.shape[0]} coefficients, not (lmax + 1) ** 2")
    ls, _ = degrees_orders(lmax)
    return c * clamped_cosine_zonal(lmax)[ls].reshape((-1,) + (1,) * (c.ndim - 1))


def irradiance_reference(image, normals, *, chunk: int = 65536) -> np.ndarray:
    """Irradiance by brute force over every pixel: ``E(n) = sum_p L_p max(0, n . d_p) dOmega_p``.

    The slow reference for :func:`irradiance` (pixel centres, exact pixel solid angles, float64).

    Parameters
    ----------
    image : (H, W, C) array_like
        Equirectangular radiance, Blender's layout.
    normals : (N, 3) array_like
        Unit normals.

    Returns
    -------
    (N, C) ndarray of float64
    """
    img = np.asarray(image, dtype=np.float64)
    height, width, channels = img.shape
    n = _unit_directions(normals, np.float64)
    dirs = equirect_directions(height, width).reshape(-1, 3)
    weighted = img.reshape(-1, channels) * np.repeat(equirect_solid_angles(height, width), width)[:, None]
    out = np.zeros((len(n), channels))
    for start in range(0, len(dirs), chunk):
        cosines = np.maximum(0.0, n @ dirs[start : start + chunk].T)
        out += cosines @ weighted[start : start + chunk]
    return out
