"""GPU resources and drawing of baked objects with the PRT shader.

Per baked object: one batch (positions, vertex index, albedo; the triangles as an index buffer)
and one ``RGBA32F`` texture holding its transfer (:func:`build`). Per frame: one uniform buffer
with the view-projection matrix, the exposure and the rotated lighting coefficients
(:func:`lighting_block`); turning the HDRI changes only that buffer. Nothing here keeps Blender
data: a :class:`PRTMesh` holds GPU objects and numpy arrays only.
"""

from __future__ import annotations

import dataclasses
import math

import gpu
import numpy as np
from gpu_extras.batch import batch_for_shader

from . import shaders

__all__ = ["PRTMesh", "LightingBlock", "build", "lighting_block", "draw", "read_back_vertices"]


@dataclasses.dataclass
class PRTMesh:
    name: str
    lmax: int
    channels: int
    n_vertices: int
    batch: gpu.types.GPUBatch
    points: gpu.types.GPUBatch  # one point per vertex (read-back)
    texture: gpu.types.GPUTexture
    model: np.ndarray  # (4, 4) object to world, row-major
    texels: gpu.types.Buffer  # kept alive with the texture (a backend may upload it lazily)


def _transfer_texture(values: np.ndarray):
    """Pack (V, n) or (V, n, 3) transfer into RGBA32F texels (see prt_vert.glsl)."""
    channels = 3 if values.ndim == 3 else 1
    n = values.shape[1]
    groups = shaders.prt_groups(n)
    per_channel = values.transpose(0, 2, 1) if channels == 3 else values[:, None, :]  # (V, C, n)
    padded = np.zeros((len(values), channels, groups * 4), dtype=np.float32)
    padded[:, :, :n] = per_channel
    texels = padded.reshape(-1, 4)
    width = shaders.TEXTURE_WIDTH
    height = max(1, math.ceil(len(texels) / width))
    data = np.zeros((height * width, 4), dtype=np.float32)
    data[: len(texels)] = texels
    buffer = gpu.types.Buffer("FLOAT", data.size)  # owns its memory (no view of `data`)
    buffer[:] = data.ravel()
    return gpu.types.GPUTexture((width, height), format="RGBA32F", data=buffer), buffer


def build(name: str, positions, triangles, albedo, transfer, lmax: int, model) -> PRTMesh:
    """GPU resources for one baked object (positions in object space)."""
    values = np.asarray(transfer, dtype=np.float32)
    channels = 3 if values.ndim == 3 else 1
    shader = shaders.prt(lmax, channels)
    n_vertices = len(positions)
    attributes = {
        "pos": np.asarray(positions, dtype=np.float32),
        "vidx": np.arange(n_vertices, dtype=np.int32),
        "albedo": np.asarray(albedo, dtype=np.float32),
    }
    batch = batch_for_shader(shader, "TRIS", attributes, indices=np.asarray(triangles, dtype=np.int32))
    readback = shaders.prt(lmax, channels, readback=True)
    # The read-back variant places points by vertex index: OpenGL drivers drop its unused `pos`.
    used = {name for name, _type in readback.attrs_info_get()}
    points = batch_for_shader(readback, "POINTS", {k: v for k, v in attributes.items() if k in used})
    texture, texels = _transfer_texture(values)
    return PRTMesh(
        name,
        lmax,
        channels,
        n_vertices,
        batch,
        points,
        texture,
        np.asarray(model, dtype=np.float32),
        texels,
    )


@dataclasses.dataclass
class LightingBlock:
    """A ``PRTLighting`` uniform buffer and the memory it was made from (kept alive with it)."""

    ubo: gpu.types.GPUUniformBuf
    buffer: gpu.types.Buffer


def lighting_block(
    view_projection, lighting, *, exposure: float = 0.0, readback_size=(1, 1)
) -> LightingBlock:
    """The ``PRTLighting`` uniform buffer: ``lighting`` is ``(n, 3)`` rotated radiance coefficients."""
    coeffs = np.asarray(lighting, dtype=np.float32)
    data = np.zeros(16 + 4 + 4 * len(coeffs), dtype=np.float32)
    data[:16] = np.asarray(view_projection, dtype=np.float32).reshape(4, 4).T.ravel()
    data[16:20] = (2.0**exposure, shaders.TEXTURE_WIDTH, readback_size[0], readback_size[1])
    data[20:].reshape(-1, 4)[:, :3] = coeffs
    buffer = gpu.types.Buffer("FLOAT", data.size)  # owns its memory (no view of `data`)
    buffer[:] = data
    return LightingBlock(gpu.types.GPUUniformBuf(buffer), buffer)


def _bind(shader, mesh: PRTMesh, block: LightingBlock, *, model: bool = True, display_lut=None) -> None:
    shader.bind()
    shader.uniform_block("light", block.ubo)
    shader.uniform_sampler("transfer_tex", mesh.texture)
    if display_lut is not None:
        shader.uniform_sampler("display_lut", display_lut)
    if model:  # the read-back variant does not transform positions (OpenGL drops the uniform)
        shader.uniform_float("model", mesh.model.T.ravel().tolist())


def draw(mesh: PRTMesh, block: LightingBlock, *, display_lut=None) -> None:
    """Draw one baked object into the bound framebuffer (depth state is the caller's).

    ``display_lut``: the scene's view-transform table (gpu_shaders/display.py) when drawing into
    a 3D view; None writes scene-linear radiance.
    """
    shader = shaders.prt(mesh.lmax, mesh.channels, display=display_lut is not None)
    _bind(shader, mesh, block, display_lut=display_lut)
    mesh.batch.draw(shader)


def read_back_vertices(mesh: PRTMesh, lighting, *, exposure: float = 0.0) -> np.ndarray:
    """What the shader computes per vertex, ``(V, 3)`` float32: one pixel per vertex, read back."""
    width = min(mesh.n_vertices, 4096)
    height = math.ceil(mesh.n_vertices / width)
    block = lighting_block(np.eye(4), lighting, exposure=exposure, readback_size=(width, height))
    offscreen = gpu.types.GPUOffScreen(width, height, format="RGBA32F")
    pixels = np.empty((height, width, 4), dtype=np.float32)
    saved = (gpu.state.depth_test_get(), gpu.state.blend_get())
    try:
        with offscreen.bind():
            framebuffer = gpu.state.active_framebuffer_get()
            framebuffer.clear(color=(0.0, 0.0, 0.0, 0.0), depth=1.0)
            gpu.state.depth_test_set("NONE")  # one point per pixel: nothing may be rejected
            gpu.state.blend_set("NONE")
            shader = shaders.prt(mesh.lmax, mesh.channels, readback=True)
            _bind(shader, mesh, block, model=False)
            mesh.points.draw(shader)
            framebuffer.read_color(
                0, 0, width, height, 4, 0, "FLOAT", data=gpu.types.Buffer("FLOAT", (height, width, 4), pixels)
            )
    finally:
        gpu.state.depth_test_set(saved[0])
        gpu.state.blend_set(saved[1])
        offscreen.free()
    return pixels.reshape(-1, 4)[: mesh.n_vertices, :3].copy()
