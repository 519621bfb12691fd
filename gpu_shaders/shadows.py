"""Shadow maps of the per-pixel lights (:mod:`prt_addon.shadowmap`): drawn each frame from every
drawn object, read by the PRT shader's ``PRT_PIXEL_LIGHTS`` variant (``prt_shadow.glsl``).

A map is an ``R32F`` texture holding per texel the depth of the caster nearest the light (0
nearest, 1 where nothing is); the maps and their framebuffers are kept between frames, drawn again only when the lights or a
caster changed, and freed with :func:`free` (file load, unregister). GPU state is saved and restored here.
"""

from __future__ import annotations

import dataclasses

import gpu
import numpy as np

from ..prt_addon import shadowmap
from . import shaders

__all__ = ["Caster", "ShadowSet", "render", "forget", "free"]

#: The maps, kept between frames: ``{(set, light): (map, depth buffer)}``.
_targets: dict = {}
_dummy: list = []
#: The last maps drawn per set: ``{set: (key, ShadowSet, casters)}``, reused while the lights
#: and the casters' batches and matrices are the same.
_drawn: dict = {}


@dataclasses.dataclass
class Caster:
    """One drawn object as a caster: its batch (with a ``pos`` attribute) and matrices.

    ``model`` is the object's model matrix as its PRT batch is drawn with it, ``placement`` the
    matrix from that frame into the world (identity unless it moved since its bake), and
    ``corners`` its ``(8, 3)`` object-space bounding box.
    """

    batch: object
    model: np.ndarray
    placement: np.ndarray
    corners: np.ndarray

    def world_corners(self) -> np.ndarray:
        m = np.asarray(self.placement, dtype=np.float64) @ np.asarray(self.model, dtype=np.float64)
        return self.corners @ m[:3, :3].T + m[:3, 3]


@dataclasses.dataclass
class ShadowSet:
    """The ``PRTShadows`` uniform buffer and the maps a frame's per-pixel lights are drawn with."""

    ubo: object
    buffer: object
    textures: list  # MAX_MAPS GPUTextures (unused slots: a 1 x 1 map of nothing)
    count: int

    def bind(self, shader) -> None:
        shader.uniform_block("shadow", self.ubo)
        for k, texture in enumerate(self.textures):
            shader.uniform_sampler(f"shadow_{k}", texture)


def _target(slot: tuple, size: int):
    """A kept ``(depth map, its depth buffer)`` of side ``size``, in a framebuffer made for this
    frame (a framebuffer belongs to the GPU context it was made in: the viewport's and a
    render's differ; textures are shared). Textures and a framebuffer, not a ``GPUOffScreen``:
    making one of those binds the window's framebuffer in place of the one being drawn into."""
    target = _targets.get(slot)
    if target is None or target[0].width != size:
        colour = gpu.types.GPUTexture((size, size), format="R32F")
        depth = gpu.types.GPUTexture((size, size), format="DEPTH_COMPONENT32F")
        target = _targets[slot] = (colour, depth)
    colour, depth = target
    return gpu.types.GPUFrameBuffer(depth_slot=depth, color_slots=colour), colour


def _nothing():
    """A 1 x 1 map whose depth is 1: nothing casts (the unused samplers)."""
    if not _dummy:
        data = gpu.types.Buffer("FLOAT", 1, [1.0])
        _dummy.append((gpu.types.GPUTexture((1, 1), format="R32F", data=data), data))
    return _dummy[0][0]


def render(
    directions, energies, spreads, casters: list, *, size: int = shadowmap.SIZE, slot: int = 0
) -> ShadowSet:
    """Draw one shadow map per light (at most :data:`shadowmap.MAX_MAPS`) from ``casters``.

    Parameters
    ----------
    directions, energies : (P, 3) array_like
        The per-pixel lights (world space, towards the light; radiance x solid angle, scaled).
    spreads : (P,) array_like
        Their angular sizes, RMS radians (``BrightLights.spread``).
    casters : list of Caster
    slot : int
        Which kept maps to draw into (a frame with several sets of lights: one each).
    """
    directions = np.asarray(directions, dtype=np.float64).reshape(-1, 3)[: shadowmap.MAX_MAPS]
    energies = np.asarray(energies, dtype=np.float64).reshape(-1, 3)[: len(directions)]
    spreads = np.asarray(spreads, dtype=np.float64).reshape(-1)[: len(directions)]
    key = (
        size,
        directions.tobytes(),
        energies.tobytes(),
        spreads.tobytes(),
        tuple(
            (id(c.batch), np.asarray(c.model).tobytes(), np.asarray(c.placement).tobytes()) for c in casters
        ),
    )
    kept = _drawn.get(slot)
    if kept is not None and kept[0] == key:  # nothing moved since the last frame (a view orbit)
        return kept[1]
    corners = np.concatenate([c.world_corners() for c in casters]) if casters else np.zeros((0, 3))
    data = np.zeros(16 * shadowmap.MAX_MAPS + 12 * shadowmap.MAX_MAPS + 4, dtype=np.float32)
    textures = []
    count = len(directions) if len(corners) else 0
    shader = shaders.get("shadow_caster") if count else None
    saved = (gpu.state.depth_test_get(), gpu.state.depth_mask_get(), gpu.state.blend_get())
    try:
        for k in range(count):
            clip, lookup, texel = shadowmap.light_matrices(directions[k], corners, size=size)
            framebuffer, colour = _target((slot, k), size)
            with framebuffer.bind():
                gpu.state.viewport_set(0, 0, size, size)  # the bound framebuffer's
                gpu.state.depth_test_set("LESS_EQUAL")
                gpu.state.depth_mask_set(True)  # before the clear, which writes depth only so
                gpu.state.blend_set("NONE")
                framebuffer.clear(color=(1.0, 1.0, 1.0, 1.0), depth=1.0)
                shader.bind()
                for caster in casters:
                    placed = clip @ np.asarray(caster.placement, dtype=np.float64)
                    shader.uniform_float("caster_clip", placed.astype(np.float32).T.ravel().tolist())
                    shader.uniform_float(
                        "model", np.asarray(caster.model, dtype=np.float32).T.ravel().tolist()
                    )
                    caster.batch.draw(shader)
            textures.append(colour)
            data[16 * k : 16 * k + 16] = lookup.astype(np.float32).T.ravel()
            row = 16 * shadowmap.MAX_MAPS
            data[row + 4 * k : row + 4 * k + 4] = (*directions[k], texel)
            row += 4 * shadowmap.MAX_MAPS
            depth_per_world = float(np.linalg.norm(lookup[2, :3]))
            data[row + 4 * k : row + 4 * k + 4] = (*energies[k], depth_per_world)
            row += 4 * shadowmap.MAX_MAPS
            data[row + 4 * k : row + 4 * k + 3] = (
                shadowmap.disc_tangent(spreads[k]),
                *shadowmap.texel_sizes(lookup, size),
            )
    finally:
        gpu.state.depth_test_set(saved[0])
        gpu.state.depth_mask_set(saved[1])
        gpu.state.blend_set(saved[2])
    data[-4:] = (count, size, 0.0, 0.0)
    textures += [_nothing()] * (shadowmap.MAX_MAPS - len(textures))
    buffer = gpu.types.Buffer("FLOAT", data.size)
    buffer[:] = data
    result = ShadowSet(gpu.types.GPUUniformBuf(buffer), buffer, textures, count)
    _drawn[slot] = (key, result, list(casters))  # the casters kept: their batches' ids stay theirs
    return result


def forget(keep: int = 0) -> None:
    """Drop the kept maps' casters of every set from ``keep`` on (their batches are freed with
    them; the next frame draws its maps again): a render's at its end, the viewport's when
    objects are forgotten or fewer sets are drawn."""
    for slot in [slot for slot in _drawn if slot >= keep]:
        del _drawn[slot]
    for slot in [slot for slot in _targets if slot[0] >= max(keep, 1)]:
        del _targets[slot]


def free() -> None:
    """Free the maps' framebuffers and textures (they are made again on the next frame that needs them)."""
    _targets.clear()  # freed with their last reference
    _drawn.clear()
    _dummy.clear()
