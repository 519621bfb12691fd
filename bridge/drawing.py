"""What the viewport and ``api.render`` draw for a baked object: arrays, never GPU objects.

:func:`draw_data` reads a baked object's mesh (the one holding its transfer) and its method's
GPU payload (:meth:`prt_addon.methods.TransferMethod.gpu_payload`); :func:`lighting_rows` turns
the environment into the rows of the method's lighting block for one rotation; :func:`surface`
gives the per-vertex inputs of the CPU relight. The GPU side (``gpu_shaders``) builds batches,
textures and uniform buffers from these arrays; it never calls the API.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..prt_addon import methods
from . import materials, storage, world
from .scene import mesh_vertices, world_normals

__all__ = ["DrawData", "draw_data", "surface", "lighting_rows", "bake_key"]


@dataclasses.dataclass
class DrawData:
    name: str
    method: str
    lmax: int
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


def lighting_rows(
    scene, method: str, lmax: int, *, environment=None, rotation: float = 0.0, recheck_after=0.0
):
    """``(lighting_vec4, 4)`` float32 rows of a method's lighting block: the environment (the
    World's, or a file) turned by the World's Mapping rotation plus ``rotation``."""
    method = methods.get(method)
    src = world.source(scene, environment, recheck_after=recheck_after)
    lighting = src.lighting(method, lmax)
    return method.gpu_lighting(lighting, src.mapping_z + float(rotation), lmax)
