"""GPU resources and drawing of baked objects with the PRT shader of their method.

Per baked object: one batch (positions, vertex index, albedo; the triangles as an index buffer)
and the textures of its method's GPU payload (:func:`build`, from
:class:`bridge.drawing.DrawData`: arrays only). Per frame: one uniform buffer with the
view-projection matrix, the exposure and the method's lighting rows (:func:`lighting_block`);
turning the HDRI changes only that buffer, and the per-object lighting textures of methods that
have them (the glossy method's cluster products), remade per object when the lighting's key
changes. Nothing here keeps Blender data: a :class:`PRTMesh` holds GPU objects and numpy arrays
only.
"""

from __future__ import annotations

import dataclasses
import math

import gpu
import numpy as np
from gpu_extras.batch import batch_for_shader

from ..prt_addon import principled as brdf
from . import offscreen, shaders

__all__ = [
    "PRTMesh",
    "LightingBlock",
    "build",
    "lighting_block",
    "object_textures",
    "draw",
    "read_back_vertices",
]


@dataclasses.dataclass
class PRTMesh:
    name: str
    method: str
    lmax: int
    options: dict
    payload: object  # the engine's GPUPayload (its texel arrays are dropped after upload)
    n_vertices: int
    batch: gpu.types.GPUBatch
    points: gpu.types.GPUBatch  # one point per vertex (read-back)
    textures: dict  # sampler name -> its GPUTextures (parts: shaders.PART_LAYERS layers each)
    model: np.ndarray  # (4, 4) object to world, row-major
    buffers: list  # kept alive with the textures (a backend may upload them lazily)
    #: (lighting key, sampler -> GPUTexture, buffers) of the method's per-object lighting
    #: textures (``GPUPayload.object_textures``), remade when the lighting changes
    object_frame: tuple | None = None
    #: the albedo image multiplied per pixel (bridge/albedo_map.py), or None; and the emission
    #: image added per pixel (a textured Emission Color), or None
    albedo_texture: object = None
    emission_texture: object = None
    #: the object-space shading normal image (a normal map), or None
    normal_texture: object = None
    #: ``(8, 3)`` float64 corners of its object-space bounding box (a shadow caster's bounds)
    corners: np.ndarray | None = None
    #: The specular inputs of its main material (a row of bridge.materials.DEFAULT_SPECULAR),
    #: or None; and the ``PRTSurface`` block made from them on the first draw that needs it
    specular: tuple | None = None
    surface: tuple | None = None

    def surface_block(self) -> gpu.types.GPUUniformBuf:
        """The ``PRTSurface`` uniform buffer of its specular layer (made on first use)."""
        if self.surface is None:
            material = None
            if self.specular is not None:
                material = brdf.Principled.from_row((0.0, 0.0, 0.0, *self.specular))
            data = brdf.layer_block(material).ravel()
            buffer = gpu.types.Buffer("FLOAT", len(data), data)
            self.surface = (gpu.types.GPUUniformBuf(buffer), buffer, data)
        return self.surface[0]

    @property
    def lighting_key(self) -> tuple:
        """Objects with equal keys share one lighting block per frame."""
        return (self.method, self.lmax, _hashable(self.options))


def _hashable(value):
    """Options (dicts, lists of numbers) as nested tuples, for a dictionary key."""
    if isinstance(value, dict):
        return tuple(sorted((key, _hashable(item)) for key, item in value.items()))
    if isinstance(value, (list, tuple)):
        return tuple(_hashable(item) for item in value)
    return value


def texture_layout(n_texels: int) -> tuple[int, int, int]:
    """``(width, rows per layer, layers)`` of the 2D array texture holding ``n_texels`` texels:
    rows of :data:`shaders.TEXTURE_WIDTH`, at most :data:`shaders.LAYER_ROWS` rows a layer (one
    layer of just the rows needed when they fit)."""
    width = shaders.TEXTURE_WIDTH
    rows = max(1, math.ceil(n_texels / width))
    if rows <= shaders.LAYER_ROWS:
        return width, rows, 1
    return width, shaders.LAYER_ROWS, math.ceil(rows / shaders.LAYER_ROWS)


def _max_layers() -> int:
    try:
        return int(gpu.capabilities.max_texture_layers_get())
    except (AttributeError, RuntimeError):  # not exposed: the OpenGL 3.3 minimum
        return 256


def _texture(texels: np.ndarray, name: str, *, split: bool = True):
    """``(N, 4)`` float32 texels as 2D array textures: parts of at most
    :data:`shaders.PART_LAYERS` layers (:func:`texture_layout` each), as the generated fetch
    functions read them (:func:`shaders.fetch_source`). ValueError naming the object when a part
    needs more layers than the GPU has. Returns the textures and what must stay alive with them.
    ``split=False``: one texture of as many layers as needed (the lighting-sized tables)."""
    capacity = (
        shaders.TEXTURE_WIDTH * shaders.LAYER_ROWS * shaders.PART_LAYERS if split else max(1, len(texels))
    )
    textures, kept = [], []
    for k in range(shaders.texture_parts(len(texels)) if split else 1):
        part = texels[k * capacity : (k + 1) * capacity]
        width, rows, layers = texture_layout(len(part))
        if layers > _max_layers():
            raise ValueError(
                f"object {name!r}: its transfer needs {layers} texture layers of {width} x {rows}, over"
                f" this GPU's {_max_layers()}; bake it with fewer bands (lower lmax) or split the mesh"
            )
        data = np.zeros((layers * rows * width, 4), dtype=np.float32)
        data[: len(part)] = part
        # A view of `data` (copying element by element costs about 90 ns a float); the caller
        # keeps it alive with the texture, as a backend may upload lazily.
        buffer = gpu.types.Buffer("FLOAT", data.size, data)
        textures.append(gpu.types.GPUTexture((width, rows), layers=layers, format="RGBA32F", data=buffer))
        kept.append((buffer, data))
    return textures, kept


def _used(shader, attributes: dict) -> dict:
    """The vertex attributes a compiled variant reads: drivers drop the ones its method leaves
    unused (normals for a diffuse method, positions in the read-back variant)."""
    used = {name for name, _type in shader.attrs_info_get()}
    return {name: values for name, values in attributes.items() if name in used}


def build(data) -> PRTMesh:
    """GPU resources for one baked object (``data``: positions in object space, albedo per
    vertex, triangles, model matrix and the method's payload)."""
    payload = data.payload
    image = getattr(data, "albedo_map", None)
    glow_map = image is not None and image.emission is not None
    bumped = image is not None and getattr(image, "normal", None) is not None
    shader = shaders.prt(payload, albedo_map=image is not None, emission_map=glow_map, normal_map=bumped)
    n_vertices = len(data.positions)
    positions = np.asarray(data.positions, dtype=np.float32)
    normals = np.asarray(data.normals, dtype=np.float32)
    zeros = np.zeros((n_vertices, 3), dtype=np.float32)
    emission = getattr(data, "emission", None)
    emitted = getattr(data, "emitted", None)
    emitted = zeros if emitted is None else np.asarray(emitted, dtype=np.float32)
    attributes = {  # one per vertex: what the read-back draws (a pixel a vertex)
        "pos": positions,
        "vidx": np.arange(n_vertices, dtype=np.int32),
        "albedo": np.asarray(data.albedo, dtype=np.float32),
        "nor": normals,
        "emission": zeros if emission is None else np.asarray(emission, dtype=np.float32),
        "emitted": emitted,
    }
    triangles = np.asarray(data.triangles, dtype=np.int32)
    drawn = attributes
    if data.sites is not None:  # corners of another colour than their vertex's: sites of their own
        site_vertex, site_albedo, triangles = data.sites
        drawn = {
            "pos": positions[site_vertex],
            "vidx": np.asarray(site_vertex, dtype=np.int32),
            "albedo": np.asarray(site_albedo, dtype=np.float32),
            "nor": normals[site_vertex],
            "emitted": emitted[site_vertex],
        }
        site_emission = getattr(data, "site_emission", None)
        drawn["emission"] = (
            np.zeros((len(site_vertex), 3), dtype=np.float32)
            if site_emission is None
            else np.asarray(site_emission, dtype=np.float32)
        )
        if image is not None:
            drawn["uv"] = np.asarray(data.site_uv, dtype=np.float32)
    batch = batch_for_shader(
        shader, "TRIS", _used(shader, drawn), indices=np.asarray(triangles, dtype=np.int32)
    )
    readback = shaders.prt(payload, readback=True)
    points = batch_for_shader(readback, "POINTS", _used(readback, attributes))
    textures, buffers = {}, []
    for sampler, texels in payload.textures.items():
        textures[sampler], buffer = _texture(texels, data.name)
        buffers.append(buffer)
    albedo_texture = emission_texture = normal_texture = None
    if image is not None:
        albedo_texture, buffer = _albedo_texture(image.image)
        buffers.append(buffer)
        if glow_map:
            emission_texture, buffer = _albedo_texture(image.emission)
            buffers.append(buffer)
        if bumped:
            normal_texture, buffer = _albedo_texture(image.normal)
            buffers.append(buffer)
    # the shader variant needs each texture's part count only, not its texels
    parts = {name: shaders.texture_parts(len(texels)) for name, texels in payload.textures.items()}
    light_payload = dataclasses.replace(payload, textures=parts)
    return PRTMesh(
        data.name,
        data.method,
        data.lmax,
        dict(data.options),
        light_payload,
        n_vertices,
        batch,
        points,
        textures,
        np.asarray(data.model, dtype=np.float32),
        buffers,
        albedo_texture=albedo_texture,
        emission_texture=emission_texture,
        normal_texture=normal_texture,
        corners=_box_corners(positions),
        specular=getattr(data, "specular", None),
    )


def _box_corners(positions: np.ndarray) -> np.ndarray:
    """The ``(8, 3)`` corners of the bounding box of finite ``positions`` (a point at the origin
    when there are none)."""
    finite = positions[np.isfinite(positions).all(axis=1)] if len(positions) else positions
    if len(finite) == 0:
        return np.zeros((8, 3))
    lo, hi = finite.min(axis=0).astype(np.float64), finite.max(axis=0).astype(np.float64)
    pick = np.array([[(k >> a) & 1 for a in range(3)] for k in range(8)], dtype=bool)
    return np.where(pick, hi, lo)


def _albedo_texture(image: np.ndarray):
    """An ``(H, W, 4)`` float32 albedo image as a 2D texture (row 0 at ``v = 0``, as OpenGL
    samples it); the shader filters and repeats it itself (uv_image.glsl)."""
    data = np.ascontiguousarray(image, dtype=np.float32)
    buffer = gpu.types.Buffer("FLOAT", data.size, data)
    texture = gpu.types.GPUTexture((data.shape[1], data.shape[0]), format="RGBA16F", data=buffer)
    return texture, (buffer, data)


@dataclasses.dataclass
class LightingBlock:
    """A ``PRTLighting`` uniform buffer and the memory it was made from (kept alive with it), and
    the per-frame textures of methods that have them."""

    ubo: gpu.types.GPUUniformBuf
    buffer: gpu.types.Buffer
    textures: dict = dataclasses.field(default_factory=dict)
    texture_buffers: list = dataclasses.field(default_factory=list)
    per_object: object = None  # GPULighting.per_object
    key: object = None  # GPULighting.key


def lighting_block(
    view_projection, rows, *, exposure: float = 0.0, eye=(0.0, 0.0, 1.0, 0.0), readback_size=(1, 1)
) -> LightingBlock:
    """The ``PRTLighting`` uniform buffer: ``rows`` is the method's ``(k, 4)`` lighting rows or
    a ``GPULighting`` (rows and per-frame textures); ``eye`` the world-space eye point
    ``(x, y, z, 1)`` or the direction towards an orthographic viewer ``(x, y, z, 0)``."""
    frame = getattr(rows, "textures", {})
    rows_in = rows
    rows = np.asarray(getattr(rows, "rows", rows), dtype=np.float32).reshape(-1, 4)
    data = np.zeros(16 + 4 + 4 + 4 * len(rows), dtype=np.float32)
    data[:16] = np.asarray(view_projection, dtype=np.float32).reshape(4, 4).T.ravel()
    data[16:20] = (2.0**exposure, shaders.TEXTURE_WIDTH, readback_size[0], readback_size[1])
    data[20:24] = eye
    data[24:] = rows.ravel()
    buffer = gpu.types.Buffer("FLOAT", data.size)  # owns its memory (no view of `data`)
    buffer[:] = data
    block = LightingBlock(
        gpu.types.GPUUniformBuf(buffer),
        buffer,
        per_object=getattr(rows_in, "per_object", None),
        key=getattr(rows_in, "key", None),
    )
    frame_key = getattr(rows_in, "frame_key", None)
    for sampler, texels in frame.items():
        cached = _frame_textures.get((frame_key, sampler)) if frame_key is not None else None
        if cached is None:
            cached = _texture(texels, sampler, split=False)
            if frame_key is not None:  # kept while only the rotation changes
                while len(_frame_textures) >= FRAME_TEXTURES_KEPT:
                    _frame_textures.pop(next(iter(_frame_textures)))
                _frame_textures[(frame_key, sampler)] = cached
        block.textures[sampler], texture_buffer = cached
        block.texture_buffers.append(texture_buffer)
    return block


#: Frame textures with a ``GPULighting.frame_key`` kept uploaded (the oldest goes first).
FRAME_TEXTURES_KEPT = 4
_frame_textures: dict = {}


def free_frame_textures() -> None:
    """Forget the kept frame textures (on file load and unregister, with the shaders)."""
    _frame_textures.clear()


def object_textures(mesh: PRTMesh, block: LightingBlock) -> dict:
    """The object's per-lighting textures (``GPUPayload.object_textures``) under ``block``'s
    lighting, remade only when its key changes."""
    if not mesh.payload.object_textures:
        return {}
    if block.per_object is None:
        raise ValueError(f"object {mesh.name!r}: its method's lighting gives no per-object textures")
    cached = mesh.object_frame
    if cached is None or block.key is None or cached[0] != block.key:
        textures, buffers = {}, []
        for sampler, texels in block.per_object(mesh.payload).items():
            textures[sampler], buffer = _texture(texels, mesh.name, split=False)
            buffers.append(buffer)
        mesh.object_frame = cached = (block.key, textures, buffers)
    return cached[1]


def _bind(
    shader,
    mesh: PRTMesh,
    block: LightingBlock,
    *,
    display_lut=None,
    readback: bool = False,
    shaded: bool = False,
) -> None:
    """Bind ``shader`` with the object's textures and matrices; ``shaded``: its variant reads the
    normal image (:func:`shaders.prt`'s ``normal_map``)."""
    shader.bind()
    shader.uniform_block("light", block.ubo)
    textures = (*mesh.textures.items(), *block.textures.items(), *object_textures(mesh, block).items())
    for sampler, parts in textures:
        for k, texture in enumerate(parts):
            shader.uniform_sampler(f"{sampler}_p{k}", texture)
    if display_lut is not None:
        shader.uniform_sampler("display_lut", display_lut)
    if mesh.albedo_texture is not None and not readback:
        shader.uniform_sampler("albedo_tex", mesh.albedo_texture)
        if mesh.emission_texture is not None:
            shader.uniform_sampler("emission_tex", mesh.emission_texture)
        if mesh.normal_texture is not None and shaded:
            shader.uniform_sampler("normal_tex", mesh.normal_texture)
    normal_matrix = np.linalg.inv(mesh.model.astype(np.float64)).T.astype(np.float32)
    for name, matrix in (("model", mesh.model), ("normal_matrix", normal_matrix)):
        try:
            shader.uniform_float(name, matrix.T.ravel().tolist())
        except ValueError:
            # A variant that leaves a matrix unused (the read-back one of a diffuse method) has it
            # dropped by the GLSL compiler (OpenGL); there is nothing to set.
            pass


def draw(mesh: PRTMesh, block: LightingBlock, *, display_lut=None, shadows=None) -> None:
    """Draw one baked object into the bound framebuffer (depth state is the caller's).

    ``display_lut``: the scene's view-transform table (gpu_shaders/display.py) when drawing into
    a 3D view; None writes scene-linear radiance. ``shadows``: the frame's shadow maps
    (:class:`.shadows.ShadowSet`) of the lights ``block`` marks per pixel; None draws every
    light per vertex.
    """
    shader = shaders.prt(
        mesh.payload,
        display=display_lut is not None,
        albedo_map=mesh.albedo_texture is not None,
        emission_map=mesh.emission_texture is not None,
        pixel_lights=shadows is not None,
        normal_map=mesh.normal_texture is not None,
    )
    shaded = mesh.normal_texture is not None and shaders.reads_normal_map(
        mesh.payload, pixel_lights=shadows is not None
    )
    _bind(shader, mesh, block, display_lut=display_lut, shaded=shaded)
    if shadows is not None:
        shadows.bind(shader)
        shader.uniform_block("surface", mesh.surface_block())
    mesh.batch.draw(shader)


def read_back_vertices(mesh: PRTMesh, rows, *, exposure: float = 0.0, eye=(0.0, 0.0, 1.0, 0.0)) -> np.ndarray:
    """What the shader computes per vertex, ``(V, 3)`` float32: one pixel per vertex, read back."""
    width = min(mesh.n_vertices, 4096)
    height = math.ceil(mesh.n_vertices / width)
    block = lighting_block(np.eye(4), rows, exposure=exposure, eye=eye, readback_size=(width, height))

    def draw_points():  # one point per pixel: no depth test, nothing may be rejected
        shader = shaders.prt(mesh.payload, readback=True)
        _bind(shader, mesh, block, readback=True)
        mesh.points.draw(shader)

    pixels = offscreen.render(width, height, draw_points, depth=False)
    return pixels.reshape(-1, 4)[: mesh.n_vertices, :3].copy()
