"""A linked Base Color (or another input: Metallic, Roughness, Specular Tint) evaluated at each
mesh corner by walking the material's nodes.

The nodes evaluated (their numerics in :mod:`prt_addon.texturing`): Image Texture (its UV map
from the Vector input: unlinked, UV Map, Texture Coordinate's UV, through a Mapping node),
RGB, Value, Mix (colour and float), legacy MixRGB, Hue/Saturation/Value, Invert Color, Gamma,
Brightness/Contrast, Color Ramp, RGB to BW, Separate Color (RGB, HSV) and legacy Separate RGB,
Math (add, subtract, multiply, divide, power, minimum, maximum), and Reroutes. Anything else on the way (procedural
textures, groups, attributes, a muted node) raises :class:`Unsupported` with the node's name, and
the caller falls back to the viewport display colour with a warning.

Why per corner: Cycles shades each point with the texture at its UV; a corner is a vertex of
one face, so corners on a UV seam or a material border keep their own colour (nothing is
averaged across borders). Measured against Cycles' Diffuse Color bake of the same corners in
``tests/blender/test_textures.py``.

Main thread only; images are read once per call and not kept.
"""

from __future__ import annotations

import math

import numpy as np

from ..prt_addon import texturing

__all__ = ["Unsupported", "evaluate", "render_uv_layer"]

#: Colour spaces whose pixels are used as they are (data or already linear).
_LINEAR_SPACES = {"Non-Color", "Linear", "Linear Rec.709", "Linear CIE-XYZ E", "Raw", "Linear Rec.2020"}
_MAX_DEPTH = 64


def render_uv_layer(mesh, name: str = ""):
    """The UV map ``name`` of ``mesh``, or (``name`` empty) the one Cycles renders with: the
    render-active one, else the active one; None when there is none."""
    layers = mesh.uv_layers
    if name:
        return layers.get(name)
    return next((u for u in layers if u.active_render), None) or layers.active


class Unsupported(Exception):
    """A node the walker does not evaluate (the message names it). ``bakeable``: whether Cycles
    would evaluate it (a procedural texture, a group); not a missing image or UV map, which
    Cycles cannot bake either (:mod:`bridge.base_color_bake`)."""

    def __init__(self, message: str, *, bakeable: bool = True):
        super().__init__(message)
        self.bakeable = bakeable


class _Context:
    def __init__(self, mesh, loops: np.ndarray, bary: np.ndarray | None = None):
        self.mesh = mesh
        # the corners being evaluated (indices into mesh.loops), or with ``bary`` (N, 3) points
        # inside triangles: each one's three corners (N, 3) and its barycentric coordinates
        self.loops = loops
        self.bary = bary
        self.n = len(loops)
        self.uvs: dict = {}
        self.images: dict = {}
        self.notes: list[str] = []

    def uv(self, name: str) -> np.ndarray:
        layers = self.mesh.uv_layers
        if name:
            layer = layers.get(name)
            if layer is None:
                raise Unsupported(f"the UV map {name!r} is not on mesh {self.mesh.name!r}", bakeable=False)
        else:
            layer = render_uv_layer(self.mesh)
            if layer is None:
                raise Unsupported(
                    f"mesh {self.mesh.name!r} has no UV map for its image texture", bakeable=False
                )
        if layer.name not in self.uvs:
            values = np.empty(len(self.mesh.loops) * 2, dtype=np.float32)
            layer.uv.foreach_get("vector", values)
            corners = values.reshape(-1, 2)[self.loops].astype(np.float64)
            if self.bary is not None:  # a point inside a triangle: its corners' UVs interpolated
                corners = np.einsum("nk,nkd->nd", self.bary, corners)
            self.uvs[layer.name] = corners
        return self.uvs[layer.name]

    def image(self, image):
        key = image.name_full
        if key not in self.images:
            width, height = image.size
            if width == 0 or height == 0:
                raise Unsupported(
                    f"image {image.name!r} has no pixels (file missing or not loaded)", bakeable=False
                )
            channels = image.channels
            pixels = np.empty(width * height * channels, dtype=np.float32)
            image.pixels.foreach_get(pixels)
            space = image.colorspace_settings.name
            if image.is_float or space in _LINEAR_SPACES:
                decode = False
            elif space == "sRGB":
                decode = True
            else:
                decode = True
                self.notes.append(f"image {image.name!r}: colour space {space!r} is read as sRGB")
            self.images[key] = (pixels.reshape(height, width, channels), decode)
        return self.images[key]


def _input(node, identifier: str):
    for socket in node.inputs:
        if socket.identifier == identifier:
            return socket
    raise Unsupported(f"node {node.name!r} has no input {identifier!r}")


def _constant(socket, ctx, kind: str) -> np.ndarray:
    value = socket.default_value
    if kind == "COLOR":
        if hasattr(value, "__len__"):
            rgb = [float(v) for v in value[:3]]
            rgb += [rgb[-1]] * (3 - len(rgb))
        else:
            rgb = [float(value)] * 3
        return np.tile(np.array(rgb), (ctx.n, 1))
    if hasattr(value, "__len__"):
        parts = [float(v) for v in value[:3]]
        return np.full(ctx.n, float(np.array(parts) @ texturing.LUMA) if len(parts) == 3 else parts[0])
    return np.full(ctx.n, float(value))


def _convert(value: np.ndarray, kind: str) -> np.ndarray:
    """Blender's implicit socket conversion: colour to factor by luminance, factor to grey."""
    if kind == "COLOR":
        return value if value.ndim == 2 else np.repeat(value[:, None], 3, axis=1)
    return value if value.ndim == 1 else texturing.luminance(value)


def value(socket, ctx, kind: str, depth: int = 0) -> np.ndarray:
    """A socket's value at the context's corners: ``(N, 3)`` for ``kind='COLOR'``, ``(N,)`` for
    'FLOAT'."""
    if depth > _MAX_DEPTH:
        raise Unsupported("the node chain is too deep")
    links = [link for link in socket.links if not link.is_muted] if socket.is_linked else []
    if not links:
        return _constant(socket, ctx, kind)
    link = links[0]
    return _convert(_output(link.from_node, link.from_socket, ctx, depth + 1), kind)


def _uv_of(socket, ctx, depth: int) -> np.ndarray:
    """The texture coordinates an Image Texture's Vector input gives, ``(N, 3)``."""
    links = [link for link in socket.links if not link.is_muted] if socket.is_linked else []
    if not links:
        uv = ctx.uv("")
        return np.column_stack([uv, np.zeros(len(uv))])
    node, out = links[0].from_node, links[0].from_socket
    if node.mute:
        raise Unsupported(f"node {node.name!r} is muted")
    if node.type == "REROUTE":
        return _uv_of(node.inputs[0], ctx, depth + 1)
    if node.type == "UVMAP":
        uv = ctx.uv(node.uv_map)
        return np.column_stack([uv, np.zeros(len(uv))])
    if node.type == "TEX_COORD" and out.name == "UV":
        uv = ctx.uv("")
        return np.column_stack([uv, np.zeros(len(uv))])
    if node.type == "MAPPING":
        return _mapping(node, _uv_of(_input(node, "Vector"), ctx, depth + 1))
    raise Unsupported(f"texture coordinates from node {node.name!r} ({node.bl_label})")


def _euler_xyz(rx: float, ry: float, rz: float) -> np.ndarray:
    cx, sx, cy, sy, cz, sz = (
        math.cos(rx),
        math.sin(rx),
        math.cos(ry),
        math.sin(ry),
        math.cos(rz),
        math.sin(rz),
    )
    x = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    y = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    z = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return z @ y @ x


def _mapping(node, vectors: np.ndarray) -> np.ndarray:
    """The Mapping node on ``(N, 3)`` vectors (its inputs unlinked)."""
    fields = {}
    for name in ("Location", "Rotation", "Scale"):
        socket = node.inputs.get(name)
        if socket is None:
            fields[name] = np.zeros(3) if name != "Scale" else np.ones(3)
            continue
        if socket.is_linked:
            raise Unsupported(f"node {node.name!r}: a linked {name}")
        fields[name] = np.array(socket.default_value[:3], dtype=np.float64)
    rotation = _euler_xyz(*fields["Rotation"])
    kind = node.vector_type
    if kind == "POINT":
        return (vectors * fields["Scale"]) @ rotation.T + fields["Location"]
    if kind == "TEXTURE":  # the inverse transform; a zero scale gives 0 (Blender's safe divide)
        scale = fields["Scale"]
        moved = (vectors - fields["Location"]) @ rotation
        return np.where(scale != 0.0, moved / np.where(scale != 0.0, scale, 1.0), 0.0)
    raise Unsupported(f"node {node.name!r}: Mapping type {kind} on texture coordinates")


def _mix_inputs(node, suffix: str, ctx, depth: int, kind: str):
    return (
        value(_input(node, "Factor_Float"), ctx, "FLOAT", depth),
        value(_input(node, f"A_{suffix}"), ctx, kind, depth),
        value(_input(node, f"B_{suffix}"), ctx, kind, depth),
    )


def _output(node, out, ctx, depth: int) -> np.ndarray:
    """The value of output socket ``out`` of ``node``: ``(N, 3)`` colour or ``(N,)`` float."""
    if node.mute:
        raise Unsupported(f"node {node.name!r} is muted")
    kind = node.type
    if kind == "REROUTE":
        source = node.inputs[0]
        return value(source, ctx, "COLOR" if source.type in ("RGBA", "VECTOR") else "FLOAT", depth)
    if kind == "RGB":
        return np.tile(np.array(node.outputs[0].default_value[:3], dtype=np.float64), (ctx.n, 1))
    if kind == "VALUE":
        return np.full(ctx.n, float(node.outputs[0].default_value))
    if kind == "TEX_IMAGE":
        if node.image is None:  # Cycles shades a missing image magenta
            return np.tile([1.0, 0.0, 1.0], (ctx.n, 1)) if out.name == "Color" else np.zeros(ctx.n)
        if node.image.source not in ("FILE", "GENERATED", "MOVIE"):
            raise Unsupported(f"node {node.name!r}: {node.image.source.lower()} images")
        if node.projection != "FLAT":
            raise Unsupported(f"node {node.name!r}: {node.projection.lower()} projection")
        pixels, decode = ctx.image(node.image)
        if node.interpolation in ("Cubic", "Smart"):
            ctx.notes.append(
                f"image {node.image.name!r}: {node.interpolation} interpolation is read as Linear"
            )
        uvw = _uv_of(_input(node, "Vector"), ctx, depth)
        sampled = texturing.sample_image(
            pixels, uvw[:, :2], interpolation=node.interpolation, extension=node.extension
        )
        if out.name == "Alpha":
            return sampled[:, 3] if sampled.shape[1] == 4 else np.ones(ctx.n)
        rgb = sampled[:, :3] if sampled.shape[1] >= 3 else np.repeat(sampled[:, :1], 3, axis=1)
        return texturing.srgb_to_linear(rgb) if decode else rgb
    if kind == "MIX":
        if node.data_type == "RGBA":
            if getattr(node, "factor_mode", "UNIFORM") != "UNIFORM":
                raise Unsupported(f"node {node.name!r}: a non-uniform factor")
            if node.blend_type not in texturing.BLEND_MODES:
                raise Unsupported(f"node {node.name!r}: blend mode {node.blend_type}")
            factor, a, b = _mix_inputs(node, "Color", ctx, depth, "COLOR")
            return texturing.mix(
                node.blend_type, factor, a, b, clamp=node.clamp_result, clamp_factor=node.clamp_factor
            )
        if node.data_type == "FLOAT":
            factor, a, b = _mix_inputs(node, "Float", ctx, depth, "FLOAT")
            t = np.clip(factor, 0.0, 1.0) if node.clamp_factor else factor
            return a + t * (b - a)
        raise Unsupported(f"node {node.name!r}: Mix of {node.data_type.lower()}")
    if kind == "MIX_RGB":
        if node.blend_type not in texturing.BLEND_MODES:
            raise Unsupported(f"node {node.name!r}: blend mode {node.blend_type}")
        return texturing.mix(
            node.blend_type,
            value(node.inputs["Fac"], ctx, "FLOAT", depth),
            value(node.inputs["Color1"], ctx, "COLOR", depth),
            value(node.inputs["Color2"], ctx, "COLOR", depth),
            clamp=node.use_clamp,
        )
    if kind == "HUE_SAT":
        return texturing.hue_saturation_value(
            value(node.inputs["Color"], ctx, "COLOR", depth),
            value(node.inputs["Hue"], ctx, "FLOAT", depth),
            value(node.inputs["Saturation"], ctx, "FLOAT", depth),
            value(node.inputs["Value"], ctx, "FLOAT", depth),
            value(node.inputs["Fac"], ctx, "FLOAT", depth),
        )
    if kind == "INVERT":
        return texturing.invert(
            value(node.inputs["Color"], ctx, "COLOR", depth), value(node.inputs["Fac"], ctx, "FLOAT", depth)
        )
    if kind == "GAMMA":
        return texturing.gamma(
            value(node.inputs["Color"], ctx, "COLOR", depth), value(node.inputs["Gamma"], ctx, "FLOAT", depth)
        )
    if kind == "BRIGHTCONTRAST":
        return texturing.bright_contrast(
            value(node.inputs["Color"], ctx, "COLOR", depth),
            value(node.inputs["Bright"], ctx, "FLOAT", depth),
            value(node.inputs["Contrast"], ctx, "FLOAT", depth),
        )
    if kind in ("SEPARATE_COLOR", "SEPRGB"):  # e.g. glTF's metallic-roughness image
        mode = getattr(node, "mode", "RGB")
        if mode not in ("RGB", "HSV"):
            raise Unsupported(f"node {node.name!r}: Separate Color mode {mode}")
        index = [o.identifier for o in node.outputs].index(out.identifier)
        return texturing.separate_color(value(node.inputs[0], ctx, "COLOR", depth), mode)[:, index]
    if kind == "MATH":
        if node.operation not in texturing.MATH_OPERATIONS:
            raise Unsupported(f"node {node.name!r}: Math operation {node.operation}")
        return texturing.math(
            node.operation,
            value(node.inputs[0], ctx, "FLOAT", depth),
            value(node.inputs[1], ctx, "FLOAT", depth),
            clamp=node.use_clamp,
        )
    if kind == "RGBTOBW":
        return texturing.luminance(value(node.inputs["Color"], ctx, "COLOR", depth))
    if kind == "VALTORGB":
        ramp = node.color_ramp
        if ramp.color_mode != "RGB":
            raise Unsupported(f"node {node.name!r}: colour ramp mode {ramp.color_mode}")
        if ramp.interpolation not in ("LINEAR", "EASE", "CONSTANT"):
            raise Unsupported(f"node {node.name!r}: colour ramp interpolation {ramp.interpolation}")
        elements = list(ramp.elements)
        factor = value(node.inputs["Fac"], ctx, "FLOAT", depth)
        if out.name == "Alpha":
            alphas = np.array([[e.color[3]] * 3 for e in elements])
            return texturing.color_ramp(factor, [e.position for e in elements], alphas, ramp.interpolation)[
                :, 0
            ]
        colours = np.array([e.color[:3] for e in elements], dtype=np.float64)
        return texturing.color_ramp(factor, [e.position for e in elements], colours, ramp.interpolation)
    raise Unsupported(f"node {node.name!r} ({node.bl_label})")


def uv_at(mesh, uv_name: str, loops, bary=None) -> np.ndarray:
    """UV map ``uv_name`` of ``mesh`` at corners ``loops`` (or, with ``bary``, at points inside
    triangles, as :func:`evaluate` takes them): ``(N, 2)`` float64."""
    ctx = _Context(mesh, np.asarray(loops, dtype=np.int64), None if bary is None else np.asarray(bary))
    return ctx.uv(uv_name)


def evaluate(
    socket, mesh, loops: np.ndarray, bary: np.ndarray | None = None, kind: str = "COLOR"
) -> tuple[np.ndarray, list[str]]:
    """A colour input (e.g. a Principled BSDF's Base Color) at corners ``loops`` of ``mesh``
    (``(N,)``; or with ``bary``, at points inside triangles: their corners ``(N, 3)`` and
    barycentric coordinates ``(N, 3)``, e.g. texel centres, :mod:`bridge.albedo_map`):
    ``(N, 3)`` float64 linear RGB (``kind='FLOAT'``: a factor input such as Metallic, ``(N,)``)
    and notes on approximations; :class:`Unsupported` naming the node it cannot follow."""
    bary = None if bary is None else np.asarray(bary, dtype=np.float64)
    ctx = _Context(mesh, np.asarray(loops, dtype=np.int64), bary)
    colours = value(socket, ctx, kind)
    return np.where(np.isfinite(colours), colours, 0.0), ctx.notes
