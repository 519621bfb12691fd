"""Choosing the SH band count that a lighting environment needs for an error target.

The truncation error is measured exactly through Parseval's theorem: for the piecewise
constant equirectangular map that :func:`prt_addon.sh.project_equirect` integrates, the sum of
all squared coefficients equals ``integral f^2 dOmega``, which the pixels give in closed form.

- Radiance (glossy transfer, backgrounds): relative L2 error of the band-limited radiance,
  ``sqrt(1 - sum_{l <= L} E_l / integral f^2)``, with ``E_l = sum_m sum_channels c_lm^2``.
- Diffuse (irradiance): the same for the irradiance ``E_lm = A_l L_lm`` (Ramamoorthi and
  Hanrahan 2001): ``sqrt(sum_{l > L} A_l^2 E_l) / sqrt(sum_l A_l^2 E_l)``. The spectrum is
  computed to ``lmax_spectrum`` (48: 0.2 s for a 1024x512 map, 20 ms once cached); bands beyond
  it are bounded by ``max_{l > lmax_spectrum} A_l^2`` times the radiance energy left there, so
  the reported error is an upper bound (about 0.3% at worst for the bundled sun maps).

Energies are summed over the colour channels (the error of the RGB vector).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .. import sh

__all__ = ["BandChoice", "band_energies", "choose_lmax"]

KINDS = ("diffuse", "radiance")


@dataclasses.dataclass(frozen=True)
class BandChoice:
    """The smallest ``lmax`` meeting a target, and what it is based on.

    Attributes
    ----------
    lmax : int
        Chosen band count minus one (the search limit when the target is not reached).
    error : float
        Relative L2 truncation error at ``lmax`` (of irradiance or radiance, see ``kind``).
    target : float
    kind : {'diffuse', 'radiance'}
    reached : bool
        False when even ``lmax_search`` misses the target.
    errors : ndarray of float64, (lmax_search + 1,)
        The error for every candidate ``lmax`` from 0.
    band_fraction : ndarray of float64, (lmax_search + 1,)
        Share of the total energy (of irradiance or radiance) in each band.
    """

    lmax: int
    error: float
    target: float
    kind: str
    reached: bool
    errors: np.ndarray
    band_fraction: np.ndarray

    def describe(self) -> str:
        """One line for a user."""
        what = "irradiance" if self.kind == "diffuse" else "radiance"
        captured = 100.0 * float(self.band_fraction[: self.lmax + 1].sum())
        verdict = "" if self.reached else f" (target {100 * self.target:.3g}% not reached)"
        return (
            f"lmax {self.lmax}: {what} error {100 * self.error:.3g}%, {captured:.4g}% of the energy{verdict}"
        )


def band_energies(coeffs) -> np.ndarray:
    """``E_l = sum_m sum_channels c_lm^2`` per band, ``(lmax + 1,)`` float64."""
    c = np.asarray(coeffs, dtype=np.float64)
    c = c.reshape(c.shape[0], -1)
    lmax = math.isqrt(c.shape[0]) - 1
    squares = (c * c).sum(axis=1)
    return np.array([squares[l * l : (l + 1) ** 2].sum() for l in range(lmax + 1)])


def choose_lmax(
    image, target: float = 0.01, *, kind: str = "diffuse", lmax_search: int = 16, lmax_spectrum: int = 48
) -> BandChoice:
    """Smallest ``lmax`` whose truncation error for ``kind`` is at most ``target``.

    Parameters
    ----------
    image : (H, W, C) array_like
        Equirectangular linear radiance (row 0 at the top), non-negative and finite
        (see :func:`prt_addon.envmap.sanitize`).
    target : float
        Relative L2 error, e.g. 0.01 for 1%.
    kind : {'diffuse', 'radiance'}
        What the band limit is for: irradiance of diffuse surfaces or the radiance itself.
    lmax_search : int
        Highest band considered.
    lmax_spectrum : int
        Bands computed for the diffuse error (at least ``lmax_search``).

    Returns
    -------
    BandChoice

    Raises
    ------
    ValueError
        For a bad target or kind, or an all-zero map (every band count is exact; nothing to
        choose: the message says so).
    """
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {', '.join(KINDS)}, got {kind!r}")
    if not (0.0 < target < 1.0):
        raise ValueError(f"target must be a relative error between 0 and 1, got {target!r}")
    img = np.asarray(image, dtype=np.float64)
    if img.ndim == 2:
        img = img[:, :, None]
    if lmax_search < 0 or lmax_spectrum < lmax_search:
        raise ValueError(f"need 0 <= lmax_search <= lmax_spectrum, got {lmax_search} and {lmax_spectrum}")
    spectrum = lmax_spectrum if kind == "diffuse" else lmax_search
    energies = band_energies(sh.project_equirect(img, spectrum))
    height, width = img.shape[:2]
    solid = sh.equirect_solid_angles(height, width)
    total_radiance = float(np.einsum("hwc,h->", img * img, solid))
    if total_radiance <= 0.0:
        raise ValueError("the environment map is black (all pixels zero): any lmax reproduces it exactly")
    beyond = max(0.0, total_radiance - float(energies.sum()))  # energy above lmax_search

    if kind == "radiance":
        total = total_radiance
        per_band = energies
        tail = beyond
    else:
        zonal = sh.clamped_cosine_zonal(spectrum + 2)
        tail = float(np.max(zonal[spectrum + 1 :] ** 2)) * beyond
        per_band = zonal[: spectrum + 1] ** 2 * energies
        total = float(per_band.sum()) + tail
    per_band = per_band[: lmax_search + 1]
    captured = np.cumsum(per_band)
    errors = np.sqrt(np.maximum(0.0, total - captured) / total)
    meets = np.nonzero(errors <= target)[0]
    reached = len(meets) > 0
    lmax = int(meets[0]) if reached else lmax_search
    return BandChoice(
        lmax=lmax,
        error=float(errors[lmax]),
        target=float(target),
        kind=kind,
        reached=reached,
        errors=errors,
        band_fraction=per_band / total,
    )
