"""What the viewport and ``api.render`` draw for a baked object: arrays, never GPU objects.

:func:`draw_data` reads a baked object's mesh (the one holding its transfer) and its method's
GPU payload (:meth:`prt_addon.methods.TransferMethod.gpu_payload`); :func:`lighting_rows` turns
the environment into the rows of the method's lighting block for one rotation; :func:`surface`
gives the per-vertex inputs of the CPU relight. The GPU side (``gpu_shaders``) builds batches,
textures and uniform buffers from these arrays; it never calls the API.
"""

from __future__ import annotations

import collections
import dataclasses

import numpy as np

from ..prt_addon import methods
from . import materials, storage, world
from .scene import mesh_vertices, world_normals

__all__ = ["DrawData", "draw_data", "surface", "relight_inputs", "lighting_rows", "bake_key", "clear"]


@dataclasses.dataclass
class DrawData:
    name: str
    method: str
    lmax: int
    options: dict  # the method's options baked with it
    positions: np.ndarray  # (V, 3) float32, object space
    normals: np.ndarray  # (V, 3) float32, object space vertex normals
    triangles: np.ndarray  # (T, 3) int32
    albedo: np.ndarray  # (V, 3) float32
    model: np.ndarray  # (4, 4) float32 object to world, row-major
    payload: methods.GPUPayload


def bake_key(obj) -> tuple:
    """Changes whenever ``obj``'s bake does (a re-bake, an undo, a delete): for GPU caches."""
    return (obj.prt.is_baked, obj.prt.bake_serial, obj.prt.bake_record)


def draw_data(obj) -> DrawData:
    """Arrays and the GPU payload of a baked object; ValueError naming it when it is not."""
    record, values = storage.read_transfer(obj)
    mesh = storage.holder(obj, record)
    co, normals, tris = mesh_vertices(mesh)
    return DrawData(
        obj.name,
        record.method,
        record.lmax,
        dict(record.options),
        co.astype(np.float32),
        normals.astype(np.float32),
        tris.astype(np.int32),
        materials.vertex_albedo(obj, mesh).astype(np.float32),
        np.array(obj.matrix_world, dtype=np.float32),
        methods.get(record.method).gpu_payload(values),
    )


def surface(obj, record=None) -> dict:
    """Per-vertex inputs of a baked object's CPU relight: ``albedo``, world ``positions`` and
    unit ``normals`` ``(V, 3)``, for the vertices of the mesh that holds its transfer."""
    record = record or storage.read_record(obj)
    mesh = storage.holder(obj, record)
    co, normals, _ = mesh_vertices(mesh)
    m = np.array(obj.matrix_world, dtype=np.float64)
    return {
        "albedo": materials.vertex_albedo(obj, mesh),
        "positions": co @ m[:3, :3].T + m[:3, 3],
        "normals": world_normals(normals, m),
    }


#: Decoded transfer and surface inputs of recently relit objects (a turn costs only the relight).
_RELIGHT_CACHE: collections.OrderedDict = collections.OrderedDict()
MAX_RELIGHT_CACHE = 8


def relight_inputs(obj) -> tuple:
    """``(record, values, surface)`` of a baked object for its CPU relight, cached while its bake,
    transform, materials and mesh stay the same (so that turning the light reads nothing)."""
    record = storage.read_record(obj)
    if record is None:
        raise ValueError(f"object {obj.name!r} has no PRT bake")
    mesh = storage.holder(obj, record)
    key = (
        obj.name_full,
        bake_key(obj),
        mesh.name_full if mesh is not None else None,
        len(mesh.vertices) if mesh is not None else 0,
        tuple(v for row in obj.matrix_world for v in row),
        materials.palette(obj).tobytes(),
    )
    if key in _RELIGHT_CACHE:
        _RELIGHT_CACHE.move_to_end(key)
        return _RELIGHT_CACHE[key]
    record, values = storage.read_transfer(obj)
    entry = (record, values, surface(obj, record))
    _RELIGHT_CACHE[key] = entry
    while len(_RELIGHT_CACHE) > MAX_RELIGHT_CACHE:
        _RELIGHT_CACHE.popitem(last=False)
    return entry


def clear() -> None:
    """Forget the cached relight inputs (file load, unregister)."""
    _RELIGHT_CACHE.clear()


def lighting_rows(
    scene, method: str, lmax: int, *, options=None, environment=None, rotation: float = 0.0, recheck_after=0.0
):
    """A method's lighting block for one rotation (its ``gpu_lighting``: ``(k, 4)`` rows, or a
    ``GPULighting`` with per-frame textures): the environment (the World's, or a file) turned by
    the World's Mapping rotation plus ``rotation``."""
    method = methods.get(method)
    src = world.source(scene, environment, recheck_after=recheck_after)
    lighting = src.lighting(method, lmax, options)
    return method.gpu_lighting(lighting, src.mapping_z + float(rotation), lmax, options)
