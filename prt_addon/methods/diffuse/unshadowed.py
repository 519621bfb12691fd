"""Unshadowed diffuse transfer: the clamped cosine in closed form (Sloan, Kautz and Snyder 2002,
section 4; Funk-Hecke: ``T_lm = A_l Y_lm(n)``). No rays: the right model for a convex object with
nothing near it, which is what Auto measures before choosing it.
"""

from __future__ import annotations

import time

from ... import sh, transfer
from ...codecs import sh_vector
from .. import register
from ..protocol import Transfer
from . import SHVectorMethod

__all__ = ["Unshadowed"]


class Unshadowed(SHVectorMethod):
    name = "UNSHADOWED"
    label = "Unshadowed"
    description = "Clamped cosine only (closed form, no rays)"
    order = 10
    enum_number = 1

    def work(self, scene, names, settings) -> int:
        return 0

    def compute(self, scene, names, settings, *, tracer, progress) -> dict:
        out = {}
        for name in names:
            start = time.perf_counter()
            idx = self.sites(scene, name)
            values = transfer.unshadowed_exact(
                scene.normals[idx],
                settings.lmax,
                out=sh_vector.allocate(len(idx), sh.n_coeffs(settings.lmax)),  # encoded in place
            )
            out[name] = Transfer(self.name, settings.lmax, values, seconds=time.perf_counter() - start)
        return out


METHOD = register(Unshadowed())
