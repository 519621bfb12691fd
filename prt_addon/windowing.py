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
- Deringing (this module's :func:`dering_window`): the smallest ``lambda`` of that family for
  which the reconstruction is non-negative on a dense direction set, found by bracketing and
  bisection. It keeps the DC term exactly, changes no band's sign, and among the windows of the
  family distorts the signal least (``lambda`` is minimal), which is the constraint Sloan's
  deringing optimizes for. The ``lambda -> infinity`` limit keeps only the (non-negative) DC
  term, so a solution always exists for non-negative lighting.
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
        raise ValueError(f"need (lmax + 1) ** 2 coefficients and lmax + 1 factors, got {c.shape[0]} and {w.shape}")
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
    for l in range(lmax + 1):  # noqa: E741
        out[:, l] = basis[:, l * l : (l + 1) ** 2] @ coeffs[l * l : (l + 1) ** 2]
    return out


def dering_window(coeffs, *, n_directions: int = 20000, margin: float = 1e-3, max_iterations: int = 60):
    """The least-smoothing Laplacian window that keeps the reconstruction non-negative.

    Parameters
    ----------
    coeffs : ((lmax + 1) ** 2,) or ((lmax + 1) ** 2, C) array_like
        Radiance coefficients (every channel must stay non-negative).
    n_directions : int
        Size of the spherical Fibonacci set on which non-negativity is enforced (plus the poles).
    margin : float
        Required minimum as a fraction of each channel's mean (DC) radiance, so that points
        between the enforced directions stay non-negative too.
    max_iterations : int
        Bisection steps on ``log(lambda)``.

    Returns
    -------
    w : (lmax + 1,) ndarray of float64
        The window (``w[0] == 1``; all ones when the input needs no deringing).
    strength : float
        Its ``lambda`` (0.0 when no deringing was needed).

    Raises
    ------
    ValueError
        When a channel's DC term is negative (no window can make it non-negative).
    """
    c = np.asarray(coeffs, dtype=np.float64)
    c2 = c.reshape(c.shape[0], -1)
    lmax = math.isqrt(c2.shape[0]) - 1
    if (lmax + 1) ** 2 != c2.shape[0]:
        raise ValueError(f"axis 0 has {c2.shape[0]} coefficients, not (lmax + 1) ** 2")
    dc = c2[0] / math.sqrt(4.0 * math.pi)  # mean radiance per channel
    if (dc < 0).any():
        raise ValueError("a channel has a negative mean; lighting cannot be made non-negative")
    directions = np.concatenate([fibonacci_sphere(n_directions), [[0, 0, 1.0], [0, 0, -1.0]]])
    bands = _band_values(c2, directions)  # (n, lmax + 1, C)
    floor = margin * dc

    def ok(strength: float) -> bool:
        w = window("laplacian", lmax, strength=strength)
        values = np.einsum("nlc,l->nc", bands, w)
        return bool((values >= floor[None, :]).all())

    if lmax == 0 or ok(0.0):
        return np.ones(lmax + 1), 0.0
    low, high = 1e-12, 1e-6
    while not ok(high):
        low, high = high, high * 10.0
        if high > 1e12:  # only DC is left: non-negative by the check above
            return window("laplacian", lmax, strength=high), high
    for _ in range(max_iterations):
        mid = math.sqrt(low * high)
        if ok(mid):
            high = mid
        else:
            low = mid
        if high / low < 1.0001:
            break
    return window("laplacian", lmax, strength=high), high
