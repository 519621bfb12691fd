"""The scene's view transform in the viewport: a 3D lookup table made by Blender's own colour
management, applied by the PRT and background shaders when they draw in a 3D view.

Where the draw handler's output lands (read from the display shader compiled into the bpy
4.5.15 and 5.3.0 binaries, ``OCIO_ProcessColor``, and ``gpu_viewport.cc``): POST_VIEW handlers
draw into the viewport's *overlay* framebuffer, an ``SRGB8_A8`` texture, which is merged over
the colour-managed render *after* the view transform, in "display linear" space approximated
with a 2.2 power: ``final = (render_display^2.2 * (1 - a) + overlay)^(1/2.2)``. So on both
versions what a handler writes is clamped to [0, 1], gets no view transform (no AgX, no Filmic,
no view exposure or look) and is shown as ``written^(1/2.2)``.

To make a PRT-drawn object look like a render of it, the shader writes
``E^2.2`` where ``E`` is what Blender's colour management makes of the scene-linear radiance
(the scene's view transform, look, exposure, gamma, curves, display device; exactly what
``Image.save_render`` applies). ``E`` comes from a table of ``LUT_SIZE``^3 colours pushed through
``save_render`` once per change of the colour settings (:func:`build_lut`), sampled on a log2
axis per channel (:data:`LOG2_MIN`..:data:`LOG2_MAX` stops, 0 exactly at the first sample) and
interpolated trilinearly on the GPU in display-encoded values, where it is smooth.

``save_render`` writes ID data, which a draw callback may not do, so the viewport asks for a
table (:func:`texture_for`) and, if the settings changed, one is made by a timer right after the
draw and the 3D views are redrawn; until then objects are drawn without the view transform.
``api.render`` always returns scene-linear pixels and needs none of this.
"""

from __future__ import annotations

import os
import tempfile

import bpy
import gpu
import numpy as np

__all__ = [
    "LUT_SIZE",
    "LOG2_MIN",
    "LOG2_MAX",
    "OVERLAY_GAMMA",
    "linear_colorspace",
    "settings_key",
    "lut_axis",
    "build_lut",
    "ensure_lut",
    "texture_for",
    "run_pending",
    "free",
]

#: Samples per axis of the table.
LUT_SIZE = 40
#: The table's axis is ``log2(x + 2^LOG2_MIN)`` from LOG2_MIN (x = 0) to LOG2_MAX (x ~ 1024).
LOG2_MIN = -12.0
LOG2_MAX = 10.0
#: The power Blender's viewport merges its overlay with (``OCIO_ProcessColor``).
OVERLAY_GAMMA = 2.2

_arrays: dict[tuple, np.ndarray] = {}  # settings key -> (N, N, N, 4) display-encoded table
_textures: dict[tuple, tuple] = {}  # settings key -> (GPUTexture, Buffer)
_pending: set[str] = set()  # scene names a timer is building a table for


def _plain_values(struct) -> tuple:
    values = []
    for prop in struct.bl_rna.properties:
        if prop.identifier == "rna_type" or prop.type in {"POINTER", "COLLECTION"}:
            continue
        value = getattr(struct, prop.identifier)
        values.append(
            (
                prop.identifier,
                tuple(value) if hasattr(value, "__len__") and not isinstance(value, str) else value,
            )
        )
    return tuple(values)


def settings_key(scene) -> tuple:
    """Everything of ``scene``'s colour management the table depends on (hashable).

    Curves are keyed by their points, so editing the curve makes a new table.
    """
    view = scene.view_settings
    curve = ()
    if getattr(view, "use_curve_mapping", False) and view.curve_mapping is not None:
        curve = tuple(
            (tuple(point.location), point.handle_type)
            for curve_map in view.curve_mapping.curves
            for point in curve_map.points
        ) + (tuple(view.curve_mapping.black_level), tuple(view.curve_mapping.white_level))
    sequencer = getattr(scene, "sequencer_colorspace_settings", None)
    return (
        _plain_values(view),
        _plain_values(scene.display_settings),
        curve,
        sequencer.name if sequencer is not None else None,
    )


def lut_axis(size: int = LUT_SIZE) -> np.ndarray:
    """The scene-linear values the table is sampled at on each axis, ``(size,)`` float64."""
    return 2.0 ** np.linspace(LOG2_MIN, LOG2_MAX, size) - 2.0**LOG2_MIN


def linear_colorspace() -> str:
    """Blender's name for scene-linear Rec.709 (renamed between versions); RuntimeError when the
    OCIO configuration has none."""
    names = {
        item.identifier
        for item in bpy.types.ColorManagedInputColorspaceSettings.bl_rna.properties["name"].enum_items
    }
    for candidate in ("Linear Rec.709", "Linear", "Linear BT.709"):
        if candidate in names:
            return candidate
    raise RuntimeError("no scene-linear Rec.709 colour space in this Blender's OCIO configuration")


def build_lut(scene, size: int = LUT_SIZE) -> np.ndarray:
    """What ``scene``'s colour management makes of a grid of scene-linear colours.

    Returns ``(size, size, size, 4)`` float32 display-encoded values indexed ``[b, g, r]`` (the
    order of a 3D texture's z, y, x), alpha 1. Made with ``Image.save_render`` to a 16-bit PNG
    (dither off), so it is exactly Blender's own transform, to 1/65535. Must not run inside a
    draw callback (it creates and removes an image and sets the scene's output format for the
    duration; both are restored).
    """
    axis = lut_axis(size).astype(np.float32)
    pixels = np.ones((size, size * size, 4), dtype=np.float32)  # row b, column g * size + r
    pixels[..., 0] = np.tile(axis, size)[None, :]
    pixels[..., 1] = np.repeat(axis, size)[None, :]
    pixels[..., 2] = axis[:, None]
    settings = scene.render.image_settings
    saved = (settings.file_format, settings.color_mode, settings.color_depth, scene.render.dither_intensity)
    image = bpy.data.images.new("PRT view transform", size * size, size, alpha=False, float_buffer=True)
    loaded = None
    path = os.path.join(tempfile.mkdtemp(prefix="prt-lut-"), "lut.png")
    try:
        image.colorspace_settings.name = linear_colorspace()
        image.pixels.foreach_set(pixels.ravel())  # Blender's row 0 is the bottom: row b = b
        settings.file_format = "PNG"
        settings.color_mode = "RGB"
        settings.color_depth = "16"
        scene.render.dither_intensity = 0.0
        image.save_render(path, scene=scene)
        loaded = bpy.data.images.load(path)
        loaded.colorspace_settings.name = "Non-Color"
        out = np.empty(size * size * size * 4, dtype=np.float32)
        loaded.pixels.foreach_get(out)
    finally:
        settings.file_format, settings.color_mode, settings.color_depth = saved[:3]
        scene.render.dither_intensity = saved[3]
        bpy.data.images.remove(image)
        if loaded is not None:
            bpy.data.images.remove(loaded)
        try:
            os.remove(path)
            os.rmdir(os.path.dirname(path))
        except OSError:
            pass
    table = out.reshape(size, size, size, 4)  # [b][g][r]
    table[..., 3] = 1.0
    return table


def ensure_lut(scene) -> np.ndarray:
    """The table for ``scene``'s current colour settings, built now if needed (not in a draw)."""
    key = settings_key(scene)
    if key not in _arrays:
        if len(_arrays) > 8:
            _arrays.clear()
        _arrays[key] = build_lut(scene)
    return _arrays[key]


def _tag_3d_views() -> None:
    for window in bpy.context.window_manager.windows:
        for area in window.screen.areas:
            if area.type == "VIEW_3D":
                area.tag_redraw()


def run_pending() -> None:
    """Build the tables the viewport asked for (the timer :func:`texture_for` registers)."""
    while _pending:
        scene = bpy.data.scenes.get(_pending.pop())
        if scene is None:
            continue
        try:
            ensure_lut(scene)
        except (RuntimeError, OSError) as exc:
            print(f"PRT: cannot build the view-transform table of scene {scene.name!r}: {exc}")
            continue
        _tag_3d_views()
    return None  # a one-shot timer


def _build_later(scene_name: str) -> None:
    _pending.add(scene_name)
    if not bpy.app.timers.is_registered(run_pending):
        bpy.app.timers.register(run_pending, first_interval=0.0)


def texture_for(scene, *, build: bool = False):
    """The table of ``scene``'s colour settings as a 3D texture, or None while it is being made.

    With ``build=True`` a missing table is made at once (outside draw callbacks only); otherwise
    a timer makes it and redraws the 3D views.
    """
    key = settings_key(scene)
    if key not in _textures:
        if key not in _arrays:
            if not build:
                _build_later(scene.name)
                return None
            ensure_lut(scene)
        table = _arrays[key]
        size = table.shape[0]
        buffer = gpu.types.Buffer("FLOAT", table.size)
        buffer[:] = table.ravel()
        if len(_textures) > 4:
            _textures.clear()
        _textures[key] = (gpu.types.GPUTexture((size, size, size), format="RGBA16F", data=buffer), buffer)
    return _textures[key][0]


def free() -> None:
    """Forget the GPU textures (the numpy tables stay: they do not depend on the GPU)."""
    _textures.clear()


def unregister() -> None:
    """Forget everything and stop a pending timer."""
    _textures.clear()
    _arrays.clear()
    _pending.clear()
    if bpy.app.timers.is_registered(run_pending):
        bpy.app.timers.unregister(run_pending)
