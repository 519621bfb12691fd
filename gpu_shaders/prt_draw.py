"""GPU resources and drawing of baked objects with the PRT shader of their method.

Per baked object: one batch (positions, vertex index, albedo; the triangles as an index buffer)
and the textures of its method's GPU payload (:func:`build`, from
:class:`bridge.drawing.DrawData`: arrays only). Per frame: one uniform buffer with the
view-projection matrix, the exposure and the method's lighting rows (:func:`lighting_block`);
turning the HDRI changes only that buffer. Nothing here keeps Blender data: a :class:`PRTMesh`
holds GPU objects and numpy arrays only.
"""

from __future__ import annotations

import dataclasses
import math

import gpu
import numpy as np
from gpu_extras.batch import batch_for_shader

from . import offscreen, shaders

__all__ = ["PRTMesh", "LightingBlock", "build", "lighting_block", "draw", "read_back_vertices"]


@dataclasses.dataclass
class PRTMesh:
    name: str
    method: str
    lmax: int
    payload: object  # the engine's GPUPayload (its texel arrays are dropped after upload)
    n_vertices: int
    batch: gpu.types.GPUBatch
    points: gpu.types.GPUBatch  # one point per vertex (read-back)
    textures: dict  # sampler name -> GPUTexture
    model: np.ndarray  # (4, 4) object to world, row-major
    buffers: list  # kept alive with the textures (a backend may upload them lazily)


def _texture(texels: np.ndarray):
    """``(N, 4)`` float32 texels wrapped into rows of :data:`shaders.TEXTURE_WIDTH`."""
    width = shaders.TEXTURE_WIDTH
    height = max(1, math.ceil(len(texels) / width))
    data = np.zeros((height * width, 4), dtype=np.float32)
    data[: len(texels)] = texels
    buffer = gpu.types.Buffer("FLOAT", data.size)  # owns its memory (no view of `data`)
    buffer[:] = data.ravel()
    return gpu.types.GPUTexture((width, height), format="RGBA32F", data=buffer), buffer


def build(data) -> PRTMesh:
    """GPU resources for one baked object (``data``: positions in object space, albedo per
    vertex, triangles, model matrix and the method's payload)."""
    payload = data.payload
    shader = shaders.prt(payload)
    n_vertices = len(data.positions)
    attributes = {
        "pos": np.asarray(data.positions, dtype=np.float32),
        "vidx": np.arange(n_vertices, dtype=np.int32),
        "albedo": np.asarray(data.albedo, dtype=np.float32),
    }
    batch = batch_for_shader(shader, "TRIS", attributes, indices=np.asarray(data.triangles, dtype=np.int32))
    readback = shaders.prt(payload, readback=True)
    # The read-back variant places points by vertex index: OpenGL drivers drop its unused `pos`.
    used = {name for name, _type in readback.attrs_info_get()}
    points = batch_for_shader(readback, "POINTS", {k: v for k, v in attributes.items() if k in used})
    textures, buffers = {}, []
    for sampler, texels in payload.textures.items():
        textures[sampler], buffer = _texture(texels)
        buffers.append(buffer)
    light_payload = dataclasses.replace(payload, textures=dict.fromkeys(payload.textures))
    return PRTMesh(
        data.name,
        data.method,
        data.lmax,
        light_payload,
        n_vertices,
        batch,
        points,
        textures,
        np.asarray(data.model, dtype=np.float32),
        buffers,
    )


@dataclasses.dataclass
class LightingBlock:
    """A ``PRTLighting`` uniform buffer and the memory it was made from (kept alive with it)."""

    ubo: gpu.types.GPUUniformBuf
    buffer: gpu.types.Buffer


def lighting_block(view_projection, rows, *, exposure: float = 0.0, readback_size=(1, 1)) -> LightingBlock:
    """The ``PRTLighting`` uniform buffer: ``rows`` is the method's ``(k, 4)`` lighting rows."""
    rows = np.asarray(rows, dtype=np.float32).reshape(-1, 4)
    data = np.zeros(16 + 4 + 4 * len(rows), dtype=np.float32)
    data[:16] = np.asarray(view_projection, dtype=np.float32).reshape(4, 4).T.ravel()
    data[16:20] = (2.0**exposure, shaders.TEXTURE_WIDTH, readback_size[0], readback_size[1])
    data[20:] = rows.ravel()
    buffer = gpu.types.Buffer("FLOAT", data.size)  # owns its memory (no view of `data`)
    buffer[:] = data
    return LightingBlock(gpu.types.GPUUniformBuf(buffer), buffer)


def _bind(shader, mesh: PRTMesh, block: LightingBlock, *, model: bool = True, display_lut=None) -> None:
    shader.bind()
    shader.uniform_block("light", block.ubo)
    for sampler, texture in mesh.textures.items():
        shader.uniform_sampler(sampler, texture)
    if display_lut is not None:
        shader.uniform_sampler("display_lut", display_lut)
    if model:  # the read-back variant does not transform positions (OpenGL drops the uniform)
        shader.uniform_float("model", mesh.model.T.ravel().tolist())


def draw(mesh: PRTMesh, block: LightingBlock, *, display_lut=None) -> None:
    """Draw one baked object into the bound framebuffer (depth state is the caller's).

    ``display_lut``: the scene's view-transform table (gpu_shaders/display.py) when drawing into
    a 3D view; None writes scene-linear radiance.
    """
    shader = shaders.prt(mesh.payload, display=display_lut is not None)
    _bind(shader, mesh, block, display_lut=display_lut)
    mesh.batch.draw(shader)


def read_back_vertices(mesh: PRTMesh, rows, *, exposure: float = 0.0) -> np.ndarray:
    """What the shader computes per vertex, ``(V, 3)`` float32: one pixel per vertex, read back."""
    width = min(mesh.n_vertices, 4096)
    height = math.ceil(mesh.n_vertices / width)
    block = lighting_block(np.eye(4), rows, exposure=exposure, readback_size=(width, height))

    def draw_points():  # one point per pixel: no depth test, nothing may be rejected
        shader = shaders.prt(mesh.payload, readback=True)
        _bind(shader, mesh, block, model=False)
        mesh.points.draw(shader)

    pixels = offscreen.render(width, height, draw_points, depth=False)
    return pixels.reshape(-1, 4)[: mesh.n_vertices, :3].copy()
