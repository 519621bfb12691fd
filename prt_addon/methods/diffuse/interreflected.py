"""Interreflected diffuse transfer: shadowed transfer plus diffuse bounces between every surface
of the scene (Sloan, Kautz and Snyder 2002, section 5; the gathering operator in
``docs/engine.md``, interreflection).

Computed once for the whole scene (``scope = 'SCENE'``): a bounce gathers light from every
vertex, so the objects baked together share one pass, at the largest ray count any of them
needs. Transfer is per colour channel when albedos are coloured, scalar otherwise.
"""

from __future__ import annotations

import time

import numpy as np

from ... import raytrace, transfer
from .. import register
from ..protocol import Transfer
from . import SHVectorMethod

__all__ = ["Interreflected", "scene_transfer"]


class Interreflected(SHVectorMethod):
    name = "INTERREFLECTED"
    label = "Interreflected"
    description = "Shadowed plus diffuse bounces between surfaces (per colour channel)"
    provides = frozenset({"shadows", "bounces"})
    inputs = frozenset({"normals", "albedo", "occluders"})
    rays = "intersect"
    uses_samples = True
    scope = "SCENE"
    interreflects = True
    order = 30
    enum_number = 3

    def work(self, scene, names, settings) -> int:
        return len(scene.points)  # the gathering pass visits every vertex of the scene

    def compute(self, scene, names, settings, *, tracer, progress) -> dict:
        start = time.perf_counter()
        counter = raytrace.RayCounter(tracer.intersect)
        full, energies = scene_transfer(scene, settings, counter, progress)
        seconds = time.perf_counter() - start
        out = {}
        for name in names:
            idx = self.sites(scene, name)
            share = len(idx) / max(1, len(scene.points))
            contiguous = len(idx) and idx[-1] - idx[0] + 1 == len(idx)  # a view, not a copy
            out[name] = Transfer(
                self.name,
                settings.lmax,
                full[idx[0] : idx[-1] + 1] if contiguous else full[idx],
                samples=settings.samples,
                bounces=len(energies) - 1,
                rays=int(counter.rays * share),
                seconds=seconds * share,
                bounce_energy=energies,
            )
        return out


def scene_transfer(scene, settings, intersect, progress, albedo=None):
    """Interreflected transfer of every vertex of the scene and the bounce energies: ``(P, n)``
    float32 where every surface is grey, else ``(P, n, 3)`` (also the glossy method's, which
    passes what each triangle reflects as ``albedo`` ``(T, 3)``; default the scene's albedo)."""
    full, energies = transfer.interreflected_transfer(
        scene.points,
        scene.normals,
        scene.triangles,
        scene.albedo if albedo is None else albedo,
        settings.lmax,
        intersect=intersect,
        samples=settings.samples,
        bounces=settings.bounces,
        bounce_threshold=settings.bounce_threshold,
        progress=progress,
        threads=settings.threads,
        memory=settings.memory,
    )
    grey = full.strides[2] == 0  # one channel broadcast to three (every surface grey)
    if grey or (
        np.array_equal(full[:, :, 0], full[:, :, 1]) and np.array_equal(full[:, :, 0], full[:, :, 2])
    ):
        full = full[:, :, 0]  # grey surfaces only: the transfer is the same for every channel
    return full, energies


METHOD = register(Interreflected())
