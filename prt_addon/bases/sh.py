"""The spherical-harmonics lighting basis (Sloan, Kautz and Snyder 2002; Ramamoorthi and Hanrahan
2001 for the band-limit of irradiance).

The maths lives in :mod:`prt_addon.sh` (evaluation, projection, rotation) and
:mod:`.bandlimit` (choosing bands); this module is the basis object the transfer methods
and the bridge use. Conventions: real orthonormal SH without the Condon-Shortley phase, index
``l(l+1)+m``, Z up; rotations in the sense of Blender's Mapping node in front of an Environment
Texture (checked against Cycles in the tests).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .. import sh as shmath
from . import bandlimit, register

__all__ = ["SHLighting", "SHBasis", "BASIS"]


@dataclasses.dataclass(frozen=True)
class SHLighting:
    """An environment in SH: ``coeffs`` is ``((lmax + 1) ** 2, 3)`` float64 linear radiance."""

    coeffs: np.ndarray

    @property
    def lmax(self) -> int:
        return math.isqrt(len(self.coeffs)) - 1

    def at(self, lmax: int) -> np.ndarray:
        """The coefficients to ``lmax``: truncated, or zero-padded above what was projected."""
        n = shmath.n_coeffs(lmax)
        if n <= len(self.coeffs):
            return self.coeffs[:n]
        out = np.zeros((n, self.coeffs.shape[1]))
        out[: len(self.coeffs)] = self.coeffs
        return out

    def rotated(self, angle, lmax: int | None = None) -> np.ndarray:
        """Coefficients to ``lmax`` (default all) of the environment turned by ``angle`` radians
        about Z, as a Mapping node with that Z rotation turns it; or, for a (3, 3) ``angle``,
        looked up through that rotation ``Q`` (the environment seen toward ``d`` is the image
        toward ``Q d``; :mod:`prt_addon.frames`)."""
        lmax = self.lmax if lmax is None else int(lmax)
        if np.ndim(angle) == 2:
            return shmath.rotation_matrix(np.asarray(angle, dtype=np.float64).T, lmax) @ self.at(lmax)
        return shmath.rotation_matrix(shmath.mapping_node_rotation(float(angle)), lmax) @ self.at(lmax)

    def scaled(self, factor: float) -> SHLighting:
        return SHLighting(self.coeffs * float(factor))


class SHBasis:
    """Spherical harmonics to a band limit ``lmax`` (the "order")."""

    name = "SH"
    label = "Spherical harmonics"

    def project(self, image, order: int) -> SHLighting:
        return SHLighting(shmath.project_equirect(image, int(order)))

    def uniform(self, order: int, radiance: float = 1.0) -> SHLighting:
        coeffs = np.zeros((shmath.n_coeffs(int(order)), 3))
        coeffs[0] = radiance * 2.0 * math.sqrt(math.pi)  # Y_00 = 1 / (2 sqrt(pi))
        return SHLighting(coeffs)

    def choose_order(self, image, target: float, *, search: int) -> bandlimit.BandChoice:
        return bandlimit.choose_lmax(image, target, lmax_search=int(search))


BASIS = register(SHBasis())
