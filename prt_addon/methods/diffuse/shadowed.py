"""Shadowed diffuse transfer: visibility times the clamped cosine, projected on SH by Monte
Carlo ray casting (Sloan, Kautz and Snyder 2002, section 5; sampling in
:func:`prt_addon.transfer.transfer_vectors`). Occluders are every mesh of the scene.
"""

from __future__ import annotations

import time

from ... import raytrace, sh, transfer
from ...codecs import sh_vector
from .. import register
from ..protocol import Transfer
from . import SHVectorMethod

__all__ = ["Shadowed"]


class Shadowed(SHVectorMethod):
    name = "SHADOWED"
    label = "Shadowed"
    description = "Visibility times cosine: shadows from every visible mesh"
    provides = frozenset({"shadows"})
    inputs = frozenset({"normals", "albedo", "occluders"})
    rays = "occluded"
    uses_samples = True
    order = 20
    enum_number = 2

    def compute(self, scene, names, settings, *, tracer, progress) -> dict:
        out = {}
        offset = transfer.default_offset(scene.points)
        done = 0
        total = self.work(scene, names, settings)
        for name in names:
            idx = self.sites(scene, name)
            start = time.perf_counter()
            counter = raytrace.RayCounter(tracer.occluded)

            def report(count, _total, base=done):
                return progress(base + count, total) if progress is not None else False

            values = transfer.transfer_vectors(
                scene.points[idx],
                scene.normals[idx],
                settings.lmax,
                samples=settings.samples,
                occluded=counter,
                offset=offset,
                progress=report,
                threads=settings.threads,
                out=sh_vector.allocate(len(idx), sh.n_coeffs(settings.lmax)),  # encoded in place
            )
            done += len(idx)
            out[name] = Transfer(
                self.name,
                settings.lmax,
                values,
                samples=settings.samples,
                rays=counter.rays,
                seconds=time.perf_counter() - start,
            )
        return out


METHOD = register(Shadowed())
