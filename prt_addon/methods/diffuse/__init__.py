"""Diffuse transfer as SH vectors (Sloan, Kautz and Snyder 2002): radiance
``albedo / pi * max(0, T . L)``.

Three methods share :class:`SHVectorMethod` and differ only in how they compute ``T``:
``UNSHADOWED`` (:mod:`.unshadowed`, the clamped cosine in closed form), ``SHADOWED``
(:mod:`.shadowed`, visibility times cosine by ray casting) and ``INTERREFLECTED``
(:mod:`.interreflected`, plus diffuse bounces). Their codec is the shared SH vector layout
(:mod:`prt_addon.codecs.sh_vector`); their GLSL is ``sh_irradiance.glsl`` (the irradiance, which
the glossy method's diffuse part reuses) and ``sh_vector.glsl``.
"""

from __future__ import annotations

import math
import os

import numpy as np

from ... import sh
from ...codecs import sh_vector
from ..protocol import GPUPayload, Settings, TransferMethod

__all__ = ["SHVectorMethod", "IRRADIANCE_GLSL", "unshadowed", "shadowed", "interreflected"]

#: The GLSL of ``prt_sh_irradiance(vertex)`` (the irradiance of the vectors of
#: :meth:`SHVectorMethod.vector_layout`), for methods elsewhere that draw diffuse light too.
IRRADIANCE_GLSL = os.path.join(os.path.dirname(os.path.abspath(__file__)), "sh_irradiance.glsl")


class SHVectorMethod(TransferMethod):
    """Diffuse transfer as SH vectors: ``(V, n)`` float32, or ``(V, n, 3)`` where bounces between
    coloured surfaces colour it (see the module docstring)."""

    basis = "SH"
    codec = sh_vector.NAME
    glsl = (IRRADIANCE_GLSL, "sh_vector.glsl")
    inputs = frozenset({"normals", "albedo"})

    def gpu_textures(self, n_vertices: int, settings: Settings, channels: int) -> list[int]:
        # the SH vectors' texels, the one texture of these methods
        return [n_vertices * channels * sh_vector.texel_groups(sh.n_coeffs(settings.lmax))]

    def relight(self, values, lighting, *, rotation: float = 0.0, view=None, surface: dict) -> np.ndarray:
        lmax = math.isqrt(values.shape[1]) - 1
        rotated = lighting.rotated(rotation, lmax)
        values = np.asarray(values, dtype=np.float64)
        if values.ndim == 3:
            irradiance = np.einsum("vkc,kc->vc", values, rotated)
        else:
            irradiance = values @ rotated
        return np.maximum(surface["albedo"] / np.pi * irradiance, 0.0).astype(np.float32)

    def vector_layout(self, values) -> tuple[dict, dict, int]:
        """The defines, textures and lighting rows of SH transfer vectors ``values`` as
        ``sh_irradiance.glsl`` reads them (the glossy method's diffuse part too)."""
        values = np.asarray(values)
        n = values.shape[1]
        channels = 3 if values.ndim == 3 else 1
        defines = {
            "PRT_NCOEFF": str(n),
            "PRT_GROUPS": str(sh_vector.texel_groups(n)),
            "PRT_CHANNELS": str(channels),
        }
        return defines, {"transfer_tex": sh_vector.texels(values)}, n

    def gpu_payload(self, values) -> GPUPayload:
        defines, textures, rows = self.vector_layout(values)
        return self.payload(defines=defines, textures=textures, lighting_vec4=rows)

    def gpu_lighting(self, lighting, rotation: float, lmax: int, options: dict | None = None) -> np.ndarray:
        coeffs = lighting.rotated(rotation, lmax)
        out = np.zeros((len(coeffs), 4), dtype=np.float32)
        out[:, :3] = coeffs
        return out


from . import interreflected, shadowed, unshadowed  # noqa: E402  (each registers its method)
