"""The environment drawn behind the scene: the original map or its SH reconstruction.

The SH reconstruction (at the baked lmax, without a window) shows the artist the band limit and
any ringing the relighting has; negative lobes are shown black. Textures are cached by source and
mode and dropped with the other per-file GPU data.
"""

from __future__ import annotations

import gpu
import numpy as np
from gpu_extras.batch import batch_for_shader

from . import shaders

__all__ = ["environment_texture", "draw", "free", "MODES"]

MODES = ("NONE", "MAP", "SH")
#: Textures kept (least recently used first out); keys change when an image is repainted.
MAX_TEXTURES = 4
_textures: dict = {}
_batch = {}


def environment_texture(key, image: np.ndarray, *, mode: str, coeffs=None):
    """A float texture of the map (``mode='MAP'``) or of ``coeffs`` reconstructed (``'SH'``)."""
    cache_key = (key, mode, None if coeffs is None else coeffs.shape)
    if cache_key in _textures:
        _textures[cache_key] = _textures.pop(cache_key)  # most recently used last
    else:
        while len(_textures) >= MAX_TEXTURES:
            _textures.pop(next(iter(_textures)))
        if mode == "SH":
            from ..prt_addon import sh

            height, width = 128, 256
            directions = sh.equirect_directions(height, width).reshape(-1, 3)
            image = np.maximum(sh.reconstruct(coeffs, directions), 0.0).reshape(height, width, 3)
        height, width = image.shape[:2]
        data = np.ones((height, width, 4), dtype=np.float32)
        data[..., :3] = image
        buffer = gpu.types.Buffer("FLOAT", data.size)
        buffer[:] = data.ravel()
        _textures[cache_key] = (gpu.types.GPUTexture((width, height), format="RGBA32F", data=buffer), buffer)
    return _textures[cache_key][0]


def draw(texture, inv_view_projection, *, rotation: float, exposure: float, display_lut=None) -> None:
    """Draw the environment where nothing was drawn yet (depth test against the far plane).

    ``display_lut``: as for :func:`prt_draw.draw`.
    """
    shader = shaders.get("background" if display_lut is None else "background_display")
    if "tri" not in _batch:
        _batch["tri"] = batch_for_shader(shader, "TRIS", {"pos": [(-1.0, -1.0), (3.0, -1.0), (-1.0, 3.0)]})
    saved = (gpu.state.depth_test_get(), gpu.state.depth_mask_get())
    try:
        gpu.state.depth_test_set("LESS_EQUAL")
        gpu.state.depth_mask_set(False)
        shader.bind()
        shader.uniform_float(
            "inv_view_projection", np.asarray(inv_view_projection, dtype=np.float32).T.ravel().tolist()
        )
        shader.uniform_float("params", (rotation, 2.0**exposure, 0.0, 0.0))
        shader.uniform_sampler("env_tex", texture)
        if display_lut is not None:
            shader.uniform_sampler("display_lut", display_lut)
        _batch["tri"].draw(shader)
    finally:
        gpu.state.depth_test_set(saved[0])
        gpu.state.depth_mask_set(saved[1])


def draw_source(
    source, mode: str, lmax: int, *, rotation: float, exposure: float, view_projection, display_lut=None
):
    """Draw an environment (``source``: ``key``, ``image``, ``mapping_z``, ``strength`` and
    ``projection(basis, order)``, as ``bridge.world.Source``) behind what was drawn: the map, or
    its SH reconstruction at ``lmax`` (``mode`` 'MAP' or 'SH'), turned by the World's rotation
    plus ``rotation``."""
    coeffs = source.projection("SH", lmax).coeffs if mode == "SH" else None
    texture = environment_texture(source.key, source.image, mode=mode, coeffs=coeffs)
    draw(
        texture,
        np.linalg.inv(np.asarray(view_projection, dtype=np.float64)),
        rotation=source.mapping_z + float(rotation),
        exposure=exposure + (np.log2(source.strength) if source.strength > 0 else 0.0),
        display_lut=display_lut,
    )


def free() -> None:
    _textures.clear()
    _batch.clear()
