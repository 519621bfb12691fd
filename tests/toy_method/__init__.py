"""A toy transfer method as a package of its own: what ``docs/architecture.md`` walks through.

``TEST_POSTER`` bakes the unshadowed diffuse transfer (the clamped cosine, no rays: it extends
``UNSHADOWED``) and relights it through a contrast curve, ``albedo / pi * E^2 / (E + 1)`` of the irradiance ``E``: a poster
look. It brings everything a method owns: its Auto rule (the 'poster' effect: an object of one
flat, saturated colour wants it), its reason wordings, its GLSL (``poster.glsl``) and a declared
rotation rule (about Z only: the toy's choice, so that the tests see such a rule at work). It is
loaded with one line, ``prt_addon.methods.load(path)``, and nothing else names it.
"""

from __future__ import annotations

import colorsys

import numpy as np

from ... import effects, reasons
from ...reasons import Reason
from .. import register
from ..diffuse import IRRADIANCE_GLSL
from ..diffuse.unshadowed import Unshadowed

#: One colour over the whole object at least this saturated wants the poster look.
SATURATION = 0.9

reasons.add_wording(
    {
        "poster_flat": "one flat colour of saturation {saturation:.0%} (at least {limit:.0%}): a poster look",
        "poster_not_flat": "its colours are not one flat, saturated colour: no poster look",
    }
)


def measure(probe: effects.Probe, name: str) -> effects.Measured:
    """Whether object ``name`` is of one flat colour of saturation at least :data:`SATURATION`."""
    lo, hi = probe.scene.ranges[name]
    first = probe.scene.triangles[:, 0]
    colours = np.unique(np.round(probe.scene.albedo[(first >= lo) & (first < hi)], 6), axis=0)
    if len(colours) != 1:
        return effects.Measured(False, [Reason("poster_not_flat")])
    saturation = colorsys.rgb_to_hsv(*(float(c) for c in colours[0]))[1]
    needed = saturation >= SATURATION
    values = {"saturation": saturation, "limit": SATURATION}
    return effects.Measured(needed, [Reason("poster_flat" if needed else "poster_not_flat", values)])


POSTER = effects.register(
    effects.Effect("poster", "a poster look", weight=16.0, topic="poster", measure=measure)
)


def contrast(irradiance: np.ndarray) -> np.ndarray:
    """The poster curve ``E^2 / (E + 1)`` of a non-negative irradiance."""
    e = np.maximum(irradiance, 0.0)
    return e * e / (e + 1.0)


class Poster(Unshadowed):  # its transfer is the unshadowed one: only the relight is its own
    name = "TEST_POSTER"
    label = "Poster"
    description = "Unshadowed diffuse light through a contrast curve (a test method)"
    provides = frozenset({"poster"})
    rotation = "Z"
    glsl = (IRRADIANCE_GLSL, "poster.glsl")
    order = 15
    enum_number = 9001

    def relight(self, values, lighting, *, rotation=0.0, view=None, surface: dict) -> np.ndarray:
        lmax = int(np.sqrt(values.shape[1])) - 1
        irradiance = np.asarray(values, dtype=np.float64) @ lighting.rotated(rotation, lmax)
        return (surface["albedo"] / np.pi * contrast(irradiance)).astype(np.float32)


METHOD = register(Poster())
