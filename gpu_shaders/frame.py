"""One frame of baked objects: the draw loop the viewport, Rendered mode and ``api.render`` share.

Per object its GPU data (from the caller: cached by the viewport, built for a render), the
lighting rows of its method (one block per method, order, options and turn: objects that share
them share the rows), then the environment behind them. GPU state is the caller's
(:mod:`.offscreen` for renders, the viewport's draw handler for a 3D view).
"""

from __future__ import annotations

import numpy as np

from ..bridge import drawing, world
from . import background as gpu_background
from . import prt_draw, shaders, shadows

__all__ = ["draw", "lighting"]


def lighting(scene, mesh, placed, *, rotation: float = 0.0, environment=None, recheck_after: float = 0.0):
    """The lighting block's contents of one drawn object (a ``PRTMesh``, placed as
    ``placed``, a ``drawing.Frame``): its method's rows at its order and options, the World's
    environment (or the file ``environment``) turned by ``rotation`` and into its bake's frame."""
    return drawing.lighting_rows(
        scene,
        mesh.method,
        mesh.lmax,
        options=mesh.options,
        environment=environment,
        rotation=rotation,
        recheck_after=recheck_after,
        relative=placed.relative,
    )


def _shadow_maps(drawn, *, display: bool, skip_broken: bool) -> list:
    """Per drawn ``(mesh, placed, contents)``, the shadow maps (a ``ShadowSet``) its per-pixel
    lights are drawn with, or None: it has none, it moved since its bake (its lights stay per
    vertex), or its shader has no samplers left for them. One set of maps per distinct set of
    lights (usually one), every drawn object a caster where it is now. When they cannot be
    drawn and ``skip_broken``: None for all (the lights stay per vertex)."""
    wanted = [None] * len(drawn)
    sets: dict = {}  # the lights' bytes -> (slot, lights)
    for k, (mesh, placed, contents) in enumerate(drawn):
        lights = getattr(contents, "pixel_lights", None)
        if lights is None or placed.relative is not None:
            continue
        images = sum(t is not None for t in (mesh.albedo_texture, mesh.emission_texture, mesh.normal_texture))
        if not shaders.fits_pixel_lights(mesh.payload, display=display, images=images):
            continue
        key = b"".join(np.asarray(a, dtype=np.float64).tobytes() for a in lights)
        wanted[k] = sets.setdefault(key, (len(sets), lights))
    if not sets:
        return wanted
    casters = [
        shadows.Caster(mesh.batch, mesh.model, np.linalg.inv(placed.to_bake), mesh.corners)
        for mesh, placed, _contents in drawn
        if mesh.corners is not None
    ]
    try:
        maps = [shadows.render(*lights, casters, slot=slot) for slot, lights in sets.values()]
    except (ValueError, RuntimeError):
        if not skip_broken:
            raise
        return [None] * len(drawn)
    shadows.forget(keep=len(maps))  # sets no longer drawn
    return [None if entry is None else maps[entry[0]] for entry in wanted]


def draw(
    scene,
    objects,
    view_projection,
    *,
    mesh_for,
    eye,
    rotation: float = 0.0,
    exposure: float = 0.0,
    background: str = "NONE",
    display_lut=None,
    environment=None,
    recheck_after: float = 0.0,
    skip_broken: bool = False,
) -> int:
    """Draw ``objects`` relit, then the environment behind them (``background``: 'NONE', 'MAP'
    or 'SH'); returns how many objects were drawn.

    ``mesh_for(obj) -> (PRTMesh, drawing.Frame)`` gives an object's GPU data and where it is
    against its bake. ``skip_broken``: an object without lighting or whose bake cannot be drawn
    is left to Blender (the viewport) instead of raising (a render).
    """
    rows: dict[tuple, object] = {}  # lighting key -> the lighting block's contents, shared
    lmaxes = []
    drawn = []
    for obj in objects:
        try:
            mesh, placed = mesh_for(obj)
            key = (mesh.lighting_key, placed.turn_key)
            if key not in rows:
                rows[key] = lighting(
                    scene,
                    mesh,
                    placed,
                    rotation=rotation,
                    environment=environment,
                    recheck_after=recheck_after,
                )
        except (ValueError, OSError, RuntimeError):
            if not skip_broken:
                raise
            continue  # no environment, a broken bake, or too big for the GPU: Blender draws it
        drawn.append((mesh, placed, rows[key]))
    maps = _shadow_maps(drawn, display=display_lut is not None, skip_broken=skip_broken)
    for (mesh, placed, contents), shadow_set in zip(drawn, maps, strict=True):
        block = prt_draw.lighting_block(
            placed.clip(view_projection), contents, exposure=exposure, eye=placed.eye(eye)
        )
        prt_draw.draw(mesh, block, display_lut=display_lut, shadows=shadow_set)
        lmaxes.append(mesh.lmax)
    if background != "NONE":
        try:
            source = world.source(scene, environment, recheck_after=recheck_after)
        except (ValueError, OSError):
            if not skip_broken:
                raise
            source = None  # no environment to show
        if source is not None:
            gpu_background.draw_source(
                source,
                background,
                max(lmaxes or [4]),
                rotation=rotation,
                exposure=exposure,
                view_projection=view_projection,
                display_lut=display_lut,
            )
    return len(lmaxes)
