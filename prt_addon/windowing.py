"""Per-band windows against ringing, and a deringing window that keeps lighting non-negative.

Truncating an SH expansion of a bright sun produces negative lobes (Gibbs ringing). A window
scales band ``l`` by ``w_l`` (``w_0 = 1`` always, so the DC term, the mean radiance, is kept).

References
----------
- Hann and Lanczos windows: e.g. Sloan, "Stupid Spherical Harmonics (SH) Tricks", GDC 2008,
  section on windowing.
- Regularized fit: minimizing ``||f - g||^2 + lambda ||Laplacian g||^2`` over band-limited ``g``
  gives ``w_l = 1 / (1 + lambda l^2 (l + 1)^2)`` (Sloan 2008, "Stupid SH tricks", and Sloan,
  "Deringing Spherical Harmonics", SIGGRAPH Asia 2017 Technical Briefs).
- Deringing (:func:`dering_window`): in the spirit of Sloan's deringing (a window chosen by
  optimization so that the reconstruction stays non-negative), the per-band window nearest to
  "no window", in the energy of what must be preserved, subject to non-negativity on a dense
  direction set: a small quadratic programme solved exactly by cutting planes and Hildreth's
  method (Hildreth, "A quadratic programming procedure", Naval Res. Logistics Q. 4, 1957). The
  DC term is kept (``w_0 = 1``); the window "DC only" is always feasible for non-negative
  lighting, so a solution exists.
"""

from __future__ import annotations

import math

import numpy as np

from . import sh

__all__ = ["WINDOWS", "window", "apply_window", "fibonacci_sphere", "dering_window"]

WINDOWS = ("none", "hann", "lanczos", "laplacian")


def window(kind: str, lmax: int, *, strength: float = 1.0) -> np.ndarray:
    """Per-band factors ``w_l`` for ``l = 0..lmax``.

    Parameters
    ----------
    kind : {'none', 'hann', 'lanczos', 'laplacian'}
        'hann': ``(1 + cos(pi l / (lmax + 1))) / 2``; 'lanczos': ``sinc(l / (lmax + 1))``;
        'laplacian': ``1 / (1 + strength l^2 (l + 1)^2)``.
    lmax : int
    strength : float
        The ``lambda`` of the 'laplacian' window (ignored by the others).

    Returns
    -------
    (lmax + 1,) ndarray of float64, ``w[0] == 1``
    """
    if lmax < 0:
        raise ValueError(f"lmax must be non-negative, got {lmax}")
    ls = np.arange(lmax + 1, dtype=np.float64)
    if kind == "none":
        return np.ones(lmax + 1)
    if kind == "hann":
        return 0.5 * (1.0 + np.cos(np.pi * ls / (lmax + 1)))
    if kind == "lanczos":
        return np.sinc(ls / (lmax + 1))
    if kind == "laplacian":
        if not (strength >= 0 and math.isfinite(strength)):
            raise ValueError(f"strength must be finite and non-negative, got {strength!r}")
        return 1.0 / (1.0 + strength * (ls * (ls + 1)) ** 2)
    raise ValueError(f"unknown window {kind!r}; expected one of {', '.join(WINDOWS)}")


def apply_window(coeffs, w) -> np.ndarray:
    """Coefficients (axis 0) scaled band by band by ``w``."""
    c = np.asarray(coeffs, dtype=np.float64)
    lmax = math.isqrt(c.shape[0]) - 1
    w = np.asarray(w, dtype=np.float64)
    if (lmax + 1) ** 2 != c.shape[0] or w.shape != (lmax + 1,):
        raise ValueError(
            f"need (lmax + 1) ** 2 coefficients and lmax + 1 factors, got {c.shape[0]} and {w.shape}"
        )
    ls, _ = sh.degrees_orders(lmax)
    return c * w[ls].reshape((-1,) + (1,) * (c.ndim - 1))


def fibonacci_sphere(n: int, *, rotation=None) -> np.ndarray:
    """``n`` near-uniform unit directions on the sphere (spherical Fibonacci), ``(n, 3)`` float64.

    Includes neither pole exactly; ``rotation`` (3x3) rotates the whole set.
    """
    if n < 1:
        raise ValueError(f"n must be positive, got {n}")
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = i * (math.pi * (3.0 - math.sqrt(5.0)))
    d = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    return d if rotation is None else d @ np.asarray(rotation, dtype=np.float64).T


def _band_values(coeffs: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """``f_l(d)`` per band: (n_directions, lmax + 1, C)."""
    lmax = math.isqrt(coeffs.shape[0]) - 1
    basis = sh.evaluate_basis(directions, lmax)
    out = np.empty((len(directions), lmax + 1, coeffs.shape[1]))
    for l in range(lmax + 1):
        out[:, l] = basis[:, l * l : (l + 1) ** 2] @ coeffs[l * l : (l + 1) ** 2]
    return out


def dering_window(
    coeffs,
    *,
    preserve: str = "irradiance",
    n_directions: int = 20000,
    margin: float = 1e-3,
    tolerance: float = 1e-9,
    max_rounds: int = 200,
) -> np.ndarray:
    """The per-band window closest to no window that keeps the reconstruction non-negative.

    Solves the quadratic programme

        minimize   sum_{l >= 1} q_l (w_l - 1)^2
        subject to sum_l w_l f_l(d) >= margin * mean   for every direction d and channel,
                   0 <= w_l <= 1,  w_0 = 1,

    where ``f_l`` is band ``l`` of the expansion and ``q_l`` the energy that band carries in what
    should be preserved: ``'irradiance'`` (``q_l = A_l^2 E_l``, so the bands that light diffuse
    surfaces change least) or ``'radiance'`` (``q_l = E_l``: the L2 change of the lighting
    itself). The constraints are enforced on a spherical Fibonacci set plus the poles by cutting
    planes (the most violated directions join an active set) and Hildreth's dual coordinate
    ascent on that set; the result is feasible on every enforced direction.

    Parameters
    ----------
    coeffs : ((lmax + 1) ** 2,) or ((lmax + 1) ** 2, C) array_like
        Radiance coefficients.
    preserve : {'irradiance', 'radiance'}
    n_directions : int
        Directions on which non-negativity is enforced.
    margin : float
        Required minimum as a fraction of each channel's mean radiance, so that points between
        the enforced directions stay non-negative too.
    tolerance, max_rounds
        Convergence controls of the solver.

    Returns
    -------
    (lmax + 1,) ndarray of float64
        ``w`` with ``w[0] == 1`` (so the DC term, the mean radiance, is unchanged); all ones when
        the expansion is already non-negative.

    Raises
    ------
    ValueError
        When a channel's mean is negative (no window can make it non-negative) or for a bad
        ``preserve``.
    """
    c = np.asarray(coeffs, dtype=np.float64)
    c2 = c.reshape(c.shape[0], -1)
    lmax = math.isqrt(c2.shape[0]) - 1
    if (lmax + 1) ** 2 != c2.shape[0]:
        raise ValueError(f"axis 0 has {c2.shape[0]} coefficients, not (lmax + 1) ** 2")
    if preserve not in ("irradiance", "radiance"):
        raise ValueError(f"preserve must be 'irradiance' or 'radiance', got {preserve!r}")
    dc = c2[0] / math.sqrt(4.0 * math.pi)  # mean radiance per channel
    if (dc < 0).any():
        raise ValueError("a channel has a negative mean; lighting cannot be made non-negative")
    ones = np.ones(lmax + 1)
    if lmax == 0:
        return ones
    directions = np.concatenate([fibonacci_sphere(n_directions), [[0, 0, 1.0], [0, 0, -1.0]]])
    bands = _band_values(c2, directions)  # (n, lmax + 1, C)
    # One constraint per (direction, channel): a . w_rest >= b.
    a_all = np.moveaxis(bands[:, 1:, :], 2, 1).reshape(-1, lmax)
    b_all = (margin * dc[None, :] - bands[:, 0, :]).reshape(-1)
    if (a_all.sum(axis=1) >= b_all).all():
        return ones

    energy = np.array([np.sum(c2[l * l : (l + 1) ** 2] ** 2) for l in range(lmax + 1)])
    if preserve == "irradiance":
        energy = energy * sh.clamped_cosine_zonal(lmax) ** 2
    q = energy[1:] + 1e-9 * energy.sum() + 1e-300  # strictly convex even for empty bands
    root_q = np.sqrt(q)
    # Substitute v = sqrt(q) (w - 1): minimize |v|^2 subject to G v >= h (least distance).
    g_all = a_all / root_q[None, :]
    h_all = b_all - a_all.sum(axis=1)
    g_box = np.concatenate([np.diag(1.0 / root_q), -np.diag(1.0 / root_q)])  # w >= 0, w <= 1
    h_box = np.concatenate([-np.ones(lmax), np.zeros(lmax)])
    active = np.zeros(0, dtype=np.int64)
    v = np.zeros(lmax)
    scale = max(1.0, float(np.abs(h_all).max()))
    for _ in range(max_rounds):
        slack = g_all @ v - h_all
        violated = np.nonzero(slack < -tolerance * scale)[0]
        if len(violated) == 0:
            break
        worst = violated[np.argsort(slack[violated])[:64]]
        active = np.union1d(active, worst)
        v = _least_distance(np.concatenate([g_box, g_all[active]]), np.concatenate([h_box, h_all[active]]))
    w = 1.0 + v / root_q
    # Guarantee feasibility on every enforced direction: blend towards DC only where needed.
    values = a_all @ w
    short = values < b_all
    if short.any():
        # constraint at blend t: t * (a . w) >= b, with b < 0 wherever DC alone is feasible
        t = np.min(np.where(short, b_all / np.where(values != 0, values, -1e-300), 1.0))
        w = np.clip(t, 0.0, 1.0) * w
    return np.concatenate([[1.0], w])


def _nnls(e: np.ndarray, f: np.ndarray, max_iterations: int = 500) -> np.ndarray:
    """Non-negative least squares ``argmin |e u - f|, u >= 0`` (Lawson and Hanson, 1974, ch. 23)."""
    m = e.shape[1]
    u = np.zeros(m)
    passive = np.zeros(m, dtype=bool)
    for _ in range(max_iterations):
        gradient = e.T @ (f - e @ u)
        candidates = np.where(~passive, gradient, -np.inf)
        j = int(np.argmax(candidates))
        if candidates[j] <= 1e-12 * max(1.0, np.abs(gradient).max()):
            break
        passive[j] = True
        while True:
            z = np.zeros(m)
            z[passive] = np.linalg.lstsq(e[:, passive], f, rcond=None)[0]
            if (z[passive] > 0).all():
                u = z
                break
            shrink = passive & (z <= 0)
            alpha = np.min(u[shrink] / (u[shrink] - z[shrink]))
            u = u + alpha * (z - u)
            passive &= u > 1e-15
            u[~passive] = 0.0
    return u


def _least_distance(g: np.ndarray, h: np.ndarray) -> np.ndarray:
    """``argmin |v|`` subject to ``g v >= h`` (Lawson and Hanson's LDP through NNLS)."""
    n = g.shape[1]
    e = np.concatenate([g.T, h[None, :]])
    f = np.zeros(n + 1)
    f[n] = 1.0
    u = _nnls(e, f)
    r = e @ u - f
    if abs(r[n]) < 1e-14:
        raise ValueError("the deringing constraints are infeasible")
    return -r[:n] / r[n]
