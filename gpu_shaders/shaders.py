"""Create-info shaders of the add-on, built lazily and cached per process.

Shaders are only ever created through ``gpu.types.GPUShaderCreateInfo`` and
``gpu.shader.create_from_info`` (the ``GPUShader(vert, frag)`` constructor is gone in Blender
5.x). The shared GLSL lives in the ``*.glsl`` files beside this module; a transfer method's own
(``prt_radiance``) comes with its payload, from its package. Nothing here touches the GPU
at import or registration time: :func:`get` compiles a shader the first time something draws
with it, and :func:`free_all` drops the cache (on unregister and on file load).
"""

from __future__ import annotations

import dataclasses
import functools
import os

import gpu

from ..prt_addon import shadowmap

__all__ = [
    "get",
    "prt",
    "free_all",
    "glsl_source",
    "texture_parts",
    "gpu_limits",
    "sampler_parts",
    "fits_pixel_lights",
    "reads_normal_map",
    "CLAY_PARAMS_FLOATS",
    "TEXTURE_WIDTH",
    "LAYER_ROWS",
    "PART_LAYERS",
]

#: Width in texels of the transfer textures (rows wrap).
TEXTURE_WIDTH = 4096
#: Rows of one layer of a transfer texture: the textures are 2D arrays, a layer holding at most
#: this many rows (16384, the 2D size every GPU Blender supports takes), further rows in further
#: layers, so the transfer of a mesh is limited by GPU memory and the layer count, not by one
#: texture's height (``PRT_TEXEL`` in ``prt_common.glsl``).
LAYER_ROWS = 16384
#: Layers of one texture (a *part*): a texture holds at most this many layers of LAYER_ROWS rows,
#: 1 GiB of RGBA32F texels at the defaults, and a larger transfer is split across parts, each
#: its own sampler. Drivers cap one allocation: Mesa's llvmpipe makes a 1 GiB texture but not a
#: 2 GiB one, lavapipe 2 GiB but not 3 GiB.
PART_LAYERS = 1
#: Samplers a PRT shader may declare (OpenGL guarantees 16 to a vertex shader).
MAX_SAMPLERS = 16


def texture_parts(n_texels: int) -> int:
    """How many textures (parts of :data:`PART_LAYERS` layers) ``n_texels`` texels need."""
    rows = max(1, -(-int(n_texels) // TEXTURE_WIDTH))
    return max(1, -(-rows // (LAYER_ROWS * PART_LAYERS)))


def gpu_limits() -> tuple[int, int]:
    """``(part_texels, samplers)`` for the bake's up-front check: the texels of one texture part
    and the samplers a PRT shader may give to an object's textures (every one but the view
    transform's table)."""
    return TEXTURE_WIDTH * LAYER_ROWS * PART_LAYERS, MAX_SAMPLERS - 1


def _parts(value) -> int:
    """The part count of a payload texture entry: its texel array, or the count itself."""
    return value if isinstance(value, int) else texture_parts(len(value))


def sampler_parts(payload) -> dict:
    """``{sampler: parts}`` of a payload: its per-object textures by their size, the per-frame
    and per-lighting ones (lighting-sized: far below a part) in one texture of as many layers
    as they need."""
    parts = {name: _parts(value) for name, value in payload.textures.items()}
    parts.update(dict.fromkeys([*payload.frame_textures, *payload.object_textures], 1))
    return parts


def fetch_source(parts: dict) -> str:
    """GLSL ``vec4 NAME(int x, int row)`` per sampler: texel ``x`` of row ``row`` counted across
    layers and parts (the samplers are ``NAME_p0``, ``NAME_p1``, ...). ``PRT_TEXEL_AT`` calls it."""
    out = []
    for name, count in parts.items():
        out += [f"vec4 {name}(int x, int row)", "{"]
        if count == 1:  # one texture of as many layers as it needs
            out.append(
                f"  return texelFetch({name}_p0, ivec3(x, row % PRT_LAYER_ROWS, row / PRT_LAYER_ROWS), 0);"
            )
        else:
            out += [
                "  int part = row / PRT_PART_ROWS;",
                "  int r = row - part * PRT_PART_ROWS;",
                "  ivec3 at = ivec3(x, r % PRT_LAYER_ROWS, r / PRT_LAYER_ROWS);",
                *(
                    f"  if (part == {k}) return texelFetch({name}_p{k}, at, 0);"
                    for k in range(count - 1, 0, -1)
                ),
                f"  return texelFetch({name}_p0, at, 0);",
            ]
        out += ["}", ""]
    return "\n".join(out)


_DIR = os.path.dirname(os.path.abspath(__file__))
_cache: dict[str, gpu.types.GPUShader] = {}

#: Number of float32 values in the clay shader's ``PRTViewParams`` uniform block (std140).
CLAY_PARAMS_FLOATS = 16 + 4 + 4 + 4


@functools.cache
def glsl_source(name: str) -> str:
    """Text of ``gpu_shaders/<name>.glsl``."""
    with open(os.path.join(_DIR, name + ".glsl"), encoding="utf-8") as handle:
        return handle.read()


def _clay_info() -> gpu.types.GPUShaderCreateInfo:
    iface = gpu.types.GPUStageInterfaceInfo("prt_clay_iface")
    iface.smooth("VEC3", "v_normal")
    iface.smooth("VEC3", "v_albedo")

    info = gpu.types.GPUShaderCreateInfo()
    info.typedef_source(glsl_source("clay_info"))
    info.uniform_buf(0, "PRTViewParams", "params")
    info.push_constant("MAT4", "model")
    info.push_constant("MAT4", "normal_matrix")
    info.vertex_in(0, "VEC3", "pos")
    info.vertex_in(1, "VEC3", "nor")
    info.vertex_in(2, "VEC3", "color")
    return _stages(info, iface, "clay")


def _stages(info, iface, name: str) -> gpu.types.GPUShaderCreateInfo:
    """A create-info's interface, one colour output and its stages' GLSL (``<name>_vert.glsl``,
    ``<name>_frag.glsl``)."""
    info.vertex_out(iface)
    info.fragment_out(0, "VEC4", "frag_color")
    info.vertex_source(glsl_source(f"{name}_vert"))
    info.fragment_source(glsl_source(f"{name}_frag"))
    return info


def _display_lut(info: gpu.types.GPUShaderCreateInfo, slot: int) -> None:
    """Declare the view-transform table (gpu_shaders/display.py) on a fragment shader."""
    from . import display

    info.define("PRT_DISPLAY_LUT", "1")
    info.define("LUT_SIZE", f"{float(display.LUT_SIZE)!r}")
    info.define("LUT_LOG2_MIN", f"{display.LOG2_MIN!r}")
    info.define("LUT_LOG2_MAX", f"{display.LOG2_MAX!r}")
    info.define("OVERLAY_GAMMA", f"{display.OVERLAY_GAMMA!r}")
    info.sampler(slot, "FLOAT_3D", "display_lut")


@dataclasses.dataclass(frozen=True)
class _Variant:
    """What a PRT shader variant adds to its method's radiance (:func:`prt`), as it is built:
    the read-back is per vertex, so it has no albedo, emission or per-pixel lights."""

    readback: bool = False
    display: bool = False
    albedo_map: bool = False
    emission_map: bool = False
    pixel_lights: bool = False
    normal_map: bool = False

    def __post_init__(self):
        per_pixel = not self.readback
        object.__setattr__(self, "albedo_map", self.albedo_map and per_pixel)
        object.__setattr__(self, "emission_map", self.emission_map and self.albedo_map)
        object.__setattr__(self, "pixel_lights", self.pixel_lights and per_pixel)
        object.__setattr__(self, "normal_map", self.normal_map and self.albedo_map)


def _prt_name(payload, variant: _Variant) -> str:
    layers = "" if (LAYER_ROWS, PART_LAYERS) == (16384, 1) else f"_r{LAYER_ROWS}_l{PART_LAYERS}"  # tests
    split = "".join(f"_{name}{n}" for name, n in sampler_parts(payload).items() if n > 1)
    return (
        f"prt_{payload.variant}{layers}{split}"
        + ("_readback" if variant.readback else "")
        + ("_display" if variant.display else "")
        + ("_albedo_map" if variant.albedo_map else "")
        + ("_emission_map" if variant.emission_map else "")
        + ("_pixel_lights" if variant.pixel_lights else "")
        + ("_normal_map" if variant.normal_map else "")
    )


def _prt_info(payload, variant: _Variant) -> gpu.types.GPUShaderCreateInfo:
    """The create-info of a method's PRT shader (``payload``: a ``GPUPayload`` of the engine).
    ``albedo_map``: the albedo is an image in UV space (``uv``, ``albedo_tex``), multiplied per
    pixel (bridge/albedo_map.py); ``emission_map``: and the emission one (``emission_tex``);
    ``pixel_lights``: the brightest lights' direct light per pixel through their shadow maps
    (``shadow`` block, ``shadow_0`` ...; gpu_shaders/shadows.py), and the material's specular
    layer over the diffuse light (``surface`` block: prt_layer.glsl); ``normal_map``: the
    object-space shading normal as an image beside the albedo one (``normal_tex``), for what is
    per pixel (the lights, the method's per-pixel part)."""
    readback, display = variant.readback, variant.display
    albedo_map, emission_map, pixel_lights = variant.albedo_map, variant.emission_map, variant.pixel_lights
    name = _prt_name(payload, variant)
    iface = gpu.types.GPUStageInterfaceInfo(f"{name}_iface")
    iface.smooth("VEC3", "v_color")
    if albedo_map or pixel_lights:
        iface.smooth("VEC3", "v_light")
    if albedo_map:
        iface.smooth("VEC2", "v_uv")
    pixel_specular = bool(getattr(payload, "pixel_specular", False)) and not readback
    normal_map = variant.normal_map
    if pixel_lights or pixel_specular:
        for varying in ("v_world", "v_normal"):
            iface.smooth("VEC3", varying)
    if pixel_lights:
        iface.smooth("VEC3", "v_albedo")
    if pixel_specular:  # the method's per-pixel part (GPUPayload.pixel_specular)
        iface.smooth("VEC4", "v_specular")
        iface.smooth("VEC3", "v_specular_base")
        iface.flat("INT", "v_material")
    info = gpu.types.GPUShaderCreateInfo()
    for key, value in payload.defines.items():
        info.define(key, value)
    info.define("PRT_NLIGHT", str(payload.lighting_vec4))
    info.define("PRT_LAYER_ROWS", str(LAYER_ROWS))
    info.define("PRT_PART_ROWS", str(LAYER_ROWS * PART_LAYERS))
    if readback:
        info.define("PRT_READBACK", "1")
    if pixel_specular:
        info.define("PRT_PIXEL_SPECULAR", "1")
    if pixel_lights:
        info.define("PRT_PIXEL_LIGHTS", "1")
        info.define("PRT_MAX_MAPS", str(shadowmap.MAX_MAPS))
        info.typedef_source(glsl_source("prt_info") + glsl_source("prt_shadow_info"))
        info.uniform_buf(1, "PRTShadows", "shadow")
        info.uniform_buf(2, "PRTSurface", "surface")
    else:
        info.typedef_source(glsl_source("prt_info"))
    info.uniform_buf(0, "PRTLighting", "light")
    parts = sampler_parts(payload)
    samplers = [f"{name}_p{k}" for name, count in parts.items() for k in range(count)]
    uv_images = albedo_map + emission_map + normal_map  # the object's images in UV space
    images = uv_images + (shadowmap.MAX_MAPS if pixel_lights else 0)
    if len(samplers) + display + images > MAX_SAMPLERS:
        raise ValueError(
            f"the transfer needs {len(samplers)} textures, over the {MAX_SAMPLERS} a shader may use"
        )
    for slot, sampler in enumerate(samplers):
        info.sampler(slot, "FLOAT_2D_ARRAY", sampler)
    if display:
        _display_lut(info, len(samplers))
    if albedo_map:
        info.define("PRT_ALBEDO_MAP", "1")
        if not getattr(payload, "albedo_linear", True):
            info.define("PRT_ALBEDO_AFFINE", "1")
        info.sampler(len(samplers) + display, "FLOAT_2D", "albedo_tex")
        if emission_map:
            info.define("PRT_EMISSION_MAP", "1")
            info.sampler(len(samplers) + display + 1, "FLOAT_2D", "emission_tex")
        if normal_map:
            info.define("PRT_NORMAL_MAP", "1")
            info.sampler(len(samplers) + display + 1 + emission_map, "FLOAT_2D", "normal_tex")
    if pixel_lights:
        first = len(samplers) + display + uv_images
        for k in range(shadowmap.MAX_MAPS):
            info.sampler(first + k, "FLOAT_2D", f"shadow_{k}")
    info.push_constant("MAT4", "model")
    info.push_constant("MAT4", "normal_matrix")
    info.vertex_in(0, "VEC3", "pos")
    info.vertex_in(1, "INT", "vidx")
    info.vertex_in(2, "VEC3", "albedo")
    info.vertex_in(3, "VEC3", "nor")
    # what the relight adds: the object's own emission, and the emitters' light it reflects
    info.vertex_in(4, "VEC3", "emission")
    info.vertex_in(5, "VEC3", "emitted")
    if albedo_map:
        info.vertex_in(6, "VEC2", "uv")
    info.vertex_out(iface)
    info.fragment_out(0, "VEC4", "frag_color")
    info.vertex_source(
        fetch_source(parts) + glsl_source("prt_common") + payload.source + glsl_source("prt_vert")
    )
    image = glsl_source("uv_image") if albedo_map else ""
    image += glsl_source("prt_layer") + glsl_source("prt_shadow") if pixel_lights else ""
    method = fetch_source(parts) + glsl_source("prt_common") + payload.source if pixel_specular else ""
    info.fragment_source(glsl_source("display_lut") + image + method + glsl_source("prt_frag"))
    return info


def reads_normal_map(payload, *, pixel_lights: bool) -> bool:
    """Whether a variant shades anything per pixel by a normal image: its per-pixel lights, or
    the method's per-pixel part (``GPUPayload.pixel_specular``)."""
    return bool(pixel_lights) or bool(getattr(payload, "pixel_specular", False))


def fits_pixel_lights(payload, *, display: bool = False, images: int = 0) -> bool:
    """Whether the per-pixel lights' maps fit beside a payload's textures and ``images`` images
    in UV space (albedo, emission, shading normal) in one shader's samplers (else its lights
    stay per vertex)."""
    used = sum(sampler_parts(payload).values()) + display + int(images)
    return used + shadowmap.MAX_MAPS <= MAX_SAMPLERS


def prt(
    payload,
    *,
    readback: bool = False,
    display: bool = False,
    albedo_map: bool = False,
    emission_map: bool = False,
    pixel_lights: bool = False,
    normal_map: bool = False,
) -> gpu.types.GPUShader:
    """The PRT shader of a method's payload variant (built on first use).

    ``display=True``: the variant for a 3D view, whose output goes through the scene's view
    transform table (``display_lut`` sampler, see gpu_shaders/display.py). ``albedo_map=True``:
    the variant that multiplies an albedo image per pixel (not for the read-back, which is per
    vertex); with it ``emission_map=True``: an emission image added per pixel too.
    ``pixel_lights=True``: the variant that draws the lights its lighting marks per pixel, through
    shadow maps (not for the read-back, which keeps every light per vertex). ``normal_map=True``
    (with ``albedo_map``): the shading normal read per pixel from an object-space image.
    """
    normal_map = normal_map and reads_normal_map(payload, pixel_lights=pixel_lights)
    variant = _Variant(readback, display, albedo_map, emission_map, pixel_lights, normal_map)
    name = _prt_name(payload, variant)
    shader = _cache.get(name)
    if shader is None:
        try:
            shader = gpu.shader.create_from_info(_prt_info(payload, variant))
        except Exception as exc:
            raise RuntimeError(f"PRT shader {name!r} failed to compile: {exc}") from exc
        _cache[name] = shader
    return shader


def _background_info(display: bool = False) -> gpu.types.GPUShaderCreateInfo:
    iface = gpu.types.GPUStageInterfaceInfo(f"prt_background_iface_{int(display)}")
    iface.smooth("VEC2", "v_ndc")
    info = gpu.types.GPUShaderCreateInfo()
    info.push_constant("MAT4", "inv_view_projection")
    info.push_constant("VEC4", "params")  # x: rotation (Mapping node sense), y: 2^exposure
    info.sampler(0, "FLOAT_2D", "env_tex")
    if display:
        _display_lut(info, 1)
    info.vertex_in(0, "VEC2", "pos")
    info.vertex_out(iface)
    info.fragment_out(0, "VEC4", "frag_color")
    info.vertex_source(glsl_source("background_vert"))
    info.fragment_source(glsl_source("display_lut") + glsl_source("background_frag"))
    return info


def _shadow_caster_info() -> gpu.types.GPUShaderCreateInfo:
    iface = gpu.types.GPUStageInterfaceInfo("prt_shadow_caster_iface")
    iface.smooth("FLOAT", "v_depth")
    info = gpu.types.GPUShaderCreateInfo()
    info.push_constant("MAT4", "caster_clip")
    info.push_constant("MAT4", "model")
    info.vertex_in(0, "VEC3", "pos")
    return _stages(info, iface, "shadow_caster")


_BUILDERS = {
    "clay": _clay_info,
    "shadow_caster": _shadow_caster_info,
    "background": _background_info,
    "background_display": lambda: _background_info(display=True),
}


def get(name: str) -> gpu.types.GPUShader:
    """The compiled shader ``name`` (built on first use; needs a GPU context).

    Raises
    ------
    KeyError
        For an unknown shader name.
    RuntimeError
        When compilation fails (Blender prints the GLSL log on stderr).
    """
    shader = _cache.get(name)
    if shader is None:
        info = _BUILDERS[name]()
        try:
            shader = gpu.shader.create_from_info(info)
        except Exception as exc:
            raise RuntimeError(f"PRT shader {name!r} failed to compile: {exc}") from exc
        _cache[name] = shader
    return shader


def free_all() -> None:
    """Forget every cached shader (they are freed with their last reference)."""
    _cache.clear()


def cached_names() -> list[str]:
    """Names of the shaders built so far (for tests and diagnostics)."""
    return sorted(_cache)
