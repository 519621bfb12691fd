"""Offscreen drawing through the add-on's shaders, read back as numpy arrays.

This is the code path that both the viewport draw handler and scripted renders go through:
evaluated meshes become GPU batches (:func:`mesh_draws`), per-frame parameters go into one
uniform buffer, and :func:`render_offscreen` draws into a float framebuffer and reads it back.
GPU state (depth test, depth mask, blend, face culling) is restored after drawing.
"""

from __future__ import annotations

import dataclasses

import bpy
import gpu
import numpy as np
from gpu_extras.batch import batch_for_shader

from . import shaders

__all__ = [
    "MeshDraw",
    "mesh_draws",
    "clay_params",
    "render_offscreen",
    "camera_view_projection",
    "linear_to_srgb",
    "write_png",
]

#: Albedo of a mesh or material slot without a material (linear RGB).
DEFAULT_ALBEDO = (0.8, 0.8, 0.8)


@dataclasses.dataclass
class MeshDraw:
    """One object (or instance) to draw: a batch and its matrices (column-major 4x4)."""

    name: str
    batch: gpu.types.GPUBatch
    model: np.ndarray
    normal_matrix: np.ndarray
    n_vertices: int


def _matrix(m) -> np.ndarray:
    return np.array(m, dtype=np.float32).reshape(4, 4)


def _mesh_arrays(obj_eval) -> dict[str, np.ndarray] | None:
    """Per-corner position, normal and albedo arrays of an evaluated object's triangles."""
    mesh = obj_eval.to_mesh()
    try:
        mesh.calc_loop_triangles()
        n_tris = len(mesh.loop_triangles)
        if n_tris == 0:
            return None
        verts = np.empty(n_tris * 3, dtype=np.int32)
        loops = np.empty(n_tris * 3, dtype=np.int32)
        mats = np.empty(n_tris, dtype=np.int32)
        mesh.loop_triangles.foreach_get("vertices", verts)
        mesh.loop_triangles.foreach_get("loops", loops)
        mesh.loop_triangles.foreach_get("material_index", mats)
        co = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
        mesh.vertices.foreach_get("co", co)
        normals = np.empty(len(mesh.loops) * 3, dtype=np.float32)
        mesh.corner_normals.foreach_get("vector", normals)

        slots = obj_eval.material_slots
        palette = np.array(
            [tuple(slot.material.diffuse_color[:3]) if slot.material else DEFAULT_ALBEDO for slot in slots]
            or [DEFAULT_ALBEDO],
            dtype=np.float32,
        )
        albedo = palette[np.clip(mats, 0, len(palette) - 1)]
        return {
            "pos": co.reshape(-1, 3)[verts],
            "nor": normals.reshape(-1, 3)[loops],
            "color": np.repeat(albedo, 3, axis=0),
        }
    finally:
        obj_eval.to_mesh_clear()


def mesh_draws(depsgraph, names: set[str] | None = None) -> list[MeshDraw]:
    """Batches for the visible mesh objects and instances of an evaluated depsgraph.

    Parameters
    ----------
    depsgraph : bpy.types.Depsgraph
    names : set of str, optional
        Original object names to draw; ``None`` draws every visible mesh whose
        ``Object.prt.use_prt`` is set.

    Returns
    -------
    list of MeshDraw
        One entry per drawn object or instance; instances of one object share a batch.
    """
    shader = shaders.get("clay")
    batches: dict[str, tuple[gpu.types.GPUBatch, int] | None] = {}
    draws = []
    for inst in depsgraph.object_instances:
        obj = inst.object
        if obj.type != "MESH" or not inst.show_self:
            continue
        original = obj.original
        if names is None and not original.prt.use_prt:
            continue
        if names is not None and original.name not in names:
            continue
        key = obj.name
        if key not in batches:
            arrays = _mesh_arrays(obj)
            batches[key] = (
                None if arrays is None else (batch_for_shader(shader, "TRIS", arrays), len(arrays["pos"]))
            )
        entry = batches[key]
        if entry is None:
            continue
        model = inst.matrix_world.copy()
        normal_matrix = model.inverted_safe().transposed()
        draws.append(MeshDraw(original.name, entry[0], _matrix(model), _matrix(normal_matrix), entry[1]))
    return draws


def camera_view_projection(depsgraph, camera, width: int, height: int) -> np.ndarray:
    """World-to-clip matrix (4x4 float32, row-major as in mathutils) of a camera object."""
    cam_eval = camera.evaluated_get(depsgraph)
    projection = cam_eval.calc_matrix_camera(depsgraph, x=width, y=height, scale_x=1.0, scale_y=1.0)
    return _matrix(projection @ cam_eval.matrix_world.inverted())


def clay_params(
    view_projection: np.ndarray,
    *,
    light_direction=(0.4, -0.55, 0.73),
    light_color=(0.7, 0.7, 0.7),
    ambient: float = 0.15,
    exposure: float = 0.0,
) -> np.ndarray:
    """Pack the clay shader's ``PRTViewParams`` uniform block (std140) as float32.

    Parameters
    ----------
    view_projection : (4, 4) array_like
        World-to-clip matrix, row-major (``mathutils`` order); stored column-major for GLSL.
    light_direction : (3,) array_like
        Direction towards the key light, world space (normalised here).
    light_color : (3,) array_like
        Linear RGB scale of the key light.
    ambient : float
        Constant term added to the Lambert factor.
    exposure : float
        Stops; the output is multiplied by ``2 ** exposure``.

    Returns
    -------
    (CLAY_PARAMS_FLOATS,) ndarray of float32
    """
    direction = np.asarray(light_direction, dtype=np.float64)
    norm = np.linalg.norm(direction)
    if not np.isfinite(norm) or norm == 0.0:
        raise ValueError(f"light_direction must be a non-zero finite vector, got {light_direction!r}")
    data = np.zeros(shaders.CLAY_PARAMS_FLOATS, dtype=np.float32)
    data[0:16] = np.asarray(view_projection, dtype=np.float32).reshape(4, 4).T.ravel()
    data[16:19] = direction / norm
    data[20:23] = light_color
    data[23] = ambient
    data[24] = 2.0**exposure
    return data


def render_offscreen(
    width: int,
    height: int,
    draws: list[MeshDraw],
    params: np.ndarray,
    *,
    background=(0.0, 0.0, 0.0, 0.0),
) -> np.ndarray:
    """Draw with the clay shader into a float framebuffer and read it back.

    Parameters
    ----------
    width, height : int
        Framebuffer size in pixels (1 to 16384).
    draws : list of MeshDraw
    params : ndarray of float32
        Packed uniform block from :func:`clay_params`.
    background : 4-tuple of float
        Linear RGBA clear colour.

    Returns
    -------
    (height, width, 4) ndarray of float32
        Linear RGBA, row 0 at the top of the image.
    """
    if not (1 <= width <= 16384 and 1 <= height <= 16384):
        raise ValueError(f"render size must be between 1 and 16384 pixels, got {width}x{height}")
    shader = shaders.get("clay")
    ubo = gpu.types.GPUUniformBuf(gpu.types.Buffer("FLOAT", len(params), params))
    offscreen = gpu.types.GPUOffScreen(width, height, format="RGBA32F")
    pixels = np.empty((height, width, 4), dtype=np.float32)
    saved_depth_test = gpu.state.depth_test_get()
    saved_depth_mask = gpu.state.depth_mask_get()
    saved_blend = gpu.state.blend_get()
    try:
        with offscreen.bind():
            framebuffer = gpu.state.active_framebuffer_get()
            framebuffer.clear(color=tuple(background), depth=1.0)
            gpu.state.depth_test_set("LESS_EQUAL")
            gpu.state.depth_mask_set(True)
            gpu.state.blend_set("NONE")
            shader.bind()
            shader.uniform_block("params", ubo)
            for draw in draws:
                shader.uniform_float("model", draw.model.T.ravel().tolist())
                shader.uniform_float("normal_matrix", draw.normal_matrix.T.ravel().tolist())
                draw.batch.draw(shader)
            buffer = gpu.types.Buffer("FLOAT", (height, width, 4), pixels)
            framebuffer.read_color(0, 0, width, height, 4, 0, "FLOAT", data=buffer)
    finally:
        gpu.state.depth_test_set(saved_depth_test)
        gpu.state.depth_mask_set(saved_depth_mask)
        gpu.state.blend_set(saved_blend)
        offscreen.free()
    return pixels[::-1].copy()


def linear_to_srgb(linear: np.ndarray) -> np.ndarray:
    """The sRGB transfer function (IEC 61966-2-1) on linear values clipped to [0, 1]."""
    x = np.clip(np.nan_to_num(linear, nan=0.0), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def write_png(pixels: np.ndarray, path: str) -> None:
    """Write linear RGBA pixels (row 0 at the top) as an 8-bit sRGB PNG via Blender's image IO.

    The image datablock used for writing is removed again.
    """
    height, width = pixels.shape[:2]
    encoded = np.empty((height, width, 4), dtype=np.float32)
    encoded[..., :3] = linear_to_srgb(pixels[..., :3])
    encoded[..., 3] = np.clip(pixels[..., 3], 0.0, 1.0) if pixels.shape[2] == 4 else 1.0
    image = bpy.data.images.new("PRT write_png", width, height, alpha=True, float_buffer=False)
    try:
        image.pixels.foreach_set(encoded[::-1].ravel())  # Blender stores rows bottom-up
        image.filepath_raw = path
        image.file_format = "PNG"
        image.save()
    finally:
        bpy.data.images.remove(image)


def write_view_transformed(pixels: np.ndarray, path: str, scene, *, depth: str = "8") -> None:
    """Write linear RGBA pixels (row 0 at the top) as an 8-bit (or ``depth="16"``) PNG through ``scene``'s colour
    management: its view transform (Standard, AgX, Filmic, ...), look, exposure, gamma and display
    device, exactly as Blender saves a render of that scene (``Image.save_render``).
    """
    height, width = pixels.shape[:2]
    image = bpy.data.images.new("PRT write", width, height, alpha=True, float_buffer=True)
    settings = scene.render.image_settings
    saved = (settings.file_format, settings.color_mode, settings.color_depth)
    try:
        image.colorspace_settings.name = _linear_colorspace()
        rgba = np.ones((height, width, 4), dtype=np.float32)
        rgba[..., : pixels.shape[2]] = np.nan_to_num(pixels, nan=0.0)
        image.pixels.foreach_set(rgba[::-1].ravel())  # Blender stores rows bottom-up
        settings.file_format = "PNG"
        settings.color_mode = "RGBA"
        settings.color_depth = depth
        image.save_render(path, scene=scene)
    finally:
        settings.file_format, settings.color_mode, settings.color_depth = saved
        bpy.data.images.remove(image)


def _linear_colorspace() -> str:
    """Blender's name for scene-linear Rec.709 (renamed between versions)."""
    names = {
        item.identifier
        for item in bpy.types.ColorManagedInputColorspaceSettings.bl_rna.properties["name"].enum_items
    }
    for name in ("Linear Rec.709", "Linear", "Linear BT.709"):
        if name in names:
            return name
    return "Linear Rec.709"
