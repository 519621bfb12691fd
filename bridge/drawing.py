"""What the viewport and ``api.render`` draw for a baked object: arrays, never GPU objects.

:func:`draw_data` reads a baked object's mesh (the one holding its transfer) and its method's
GPU payload (:meth:`prt_addon.methods.TransferMethod.gpu_payload`); :func:`lighting_rows` turns
the environment into the rows of the method's lighting block for one rotation. The GPU side
(``gpu_shaders``) builds batches, textures and uniform buffers from these and knows nothing of
Blender data or of the API.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..prt_addon import methods
from . import materials, storage, world

__all__ = ["DrawData", "draw_data", "lighting_rows", "bake_key"]


@dataclasses.dataclass
class DrawData:
    name: str
    method: str
    lmax: int
    positions: np.ndarray  # (V, 3) float32, object space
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
    mesh.calc_loop_triangles()
    co = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
    mesh.vertices.foreach_get("co", co)
    tris = np.empty(len(mesh.loop_triangles) * 3, dtype=np.int32)
    mesh.loop_triangles.foreach_get("vertices", tris)
    return DrawData(
        obj.name,
        record.method,
        record.lmax,
        co.reshape(-1, 3),
        tris.reshape(-1, 3),
        materials.vertex_albedo(obj, mesh).astype(np.float32),
        np.array(obj.matrix_world, dtype=np.float32),
        methods.get(record.method).gpu_payload(values),
    )


def lighting_rows(
    scene, method: str, lmax: int, *, environment=None, rotation: float = 0.0, recheck_after=0.0
):
    """``(lighting_vec4, 4)`` float32 rows of a method's lighting block: the environment (the
    World's, or a file) turned by the World's Mapping rotation plus ``rotation``."""
    method = methods.get(method)
    src = world.source(scene, environment, recheck_after=recheck_after)
    lighting = src.lighting(method.basis, lmax)
    return method.gpu_lighting(lighting, src.mapping_z + float(rotation), lmax)
