"""Why a bake did what it did: structured reasons, each code worded once.

Automatic choices (:mod:`prt_addon.auto`, the effects' measures), the bounce-source check
(:mod:`prt_addon.planning`), the methods and user settings produce :class:`Reason` values, a
code and the numbers behind it. The bake report, the object panel, the status bar and the
stored bake record all show :meth:`Reason.text`, so a reason is worded exactly once
(:data:`WORDING`: the engine's codes here, each method package's added by it with
:func:`add_wording`), and a UI can lay out each reason as its own wrapped paragraph instead of
splitting prose.

Fractions are stored as fractions (0.02, not 2) and formatted as percentages by the wording.
"""

from __future__ import annotations

import dataclasses
from typing import Any

__all__ = ["Reason", "WORDING", "add_wording", "remove_wording", "texts", "from_dicts", "to_dicts"]

#: The wording of every reason code; ``{name}`` fields are filled from :attr:`Reason.values`.
#: Percentages use the ``%`` format (``{share:.2%}`` of 0.0141 is ``1.41%``).
WORDING: dict[str, str] = {
    # settings the user fixed
    "user": "set by the user",
    # a reason stored as text by the first release (bake record schema 1)
    "legacy": "{text}",
    "user_bounces": "set by the user: {bounces}",
    # band limit
    "lmax_pilot": (
        "lmax {lmax}: truncating the lit transfer there changes it by at most {error:.2%} ({object})"
        " against lmax {top}, within {budget:.2%} (the target over sqrt 2)"
    ),
    "lmax_top": "lmax {top} is the highest considered",
    "lmax_environment": (
        "chosen for {image}: lmax {lmax}: {what} error {error_percent:.3g}%, {captured_percent:.4g}% of the energy"
    ),
    "lmax_environment_missed": "target {target_percent:.3g}% not reached by lmax {lmax}",
    "lmax_no_environment": "no Environment Texture in the World: default lmax {lmax}",
    "lmax_method_top": "lmax {lmax}, the highest {method} stores",
    # what an object needs (Auto's pilots: shadows and bounces)
    "shadows_negligible": (
        "shadowing changes its lighting by {effect:.2%} (under {limit:.2%}, {share:.0%} of the target):"
        " convex with nothing near it, so the closed form suffices"
    ),
    "shadows_and_bounces": (
        "shadowing changes its lighting by {effect:.1%} and the first bounce adds {bounce:.1%} (over {threshold:.1%})"
    ),
    "shadows_no_bounces": (
        "shadowing changes its lighting by {effect:.1%}; the first bounce adds only {bounce:.2%} (under {threshold:.1%})"
    ),
    "need_unmet": "{method} does not model {effect}: no method models it together with the rest",
    # records made before effects had names (their codes, so that they still read)
    "mode_unshadowed": (
        "shadowing changes its lighting by {effect:.2%} (under {limit:.2%}, {share:.0%} of the target):"
        " convex with nothing near it, so the closed form suffices"
    ),
    "mode_interreflected": (
        "shadowing changes its lighting by {effect:.1%} and the first bounce adds {bounce:.1%} (over {threshold:.1%})"
    ),
    "mode_shadowed": (
        "shadowing changes its lighting by {effect:.1%}; the first bounce adds only {bounce:.2%} (under {threshold:.1%})"
    ),
    # lighting basis
    "lighting_peaked": (
        "the {lights} brightest texels of the lighting hold {share:.0%} of its light (at least {limit:.0%}):"
        " sharp shadows matter"
    ),
    "lighting_smooth": (
        "the {lights} brightest texels of the lighting hold {share:.0%} of its light (under {limit:.0%}):"
        " smooth lighting, spherical harmonics"
    ),
    # rays
    "samples_closed_form": "none: the closed form casts no rays",
    "samples_noise": (
        "noise {noise:.2%} at {pilot} rays (two independent pilots); {samples} rays bring it to about {expected:.2%}"
    ),
    "samples_within_budget": "within the {budget:.2%} left of the target",
    "samples_at_most": "the most allowed",
    "samples_at_least": "{samples}, the fewest a bake casts (shadowing does not matter here, so no noise was measured)",
    "samples_shared": "baked with {samples}, the count another interreflected object needs",
    # bounces
    "bounces_none": "none",
    "bounces_auto": "added while a bounce adds more than {threshold:.1%} of the light",
    # bounce sources (notes and warnings of the bake)
    "refine_skipped": (
        "bounce sources not split: splitting {sources} changes the lighting of {object} by {effect:.2%}"
        " (under {limit:.2%}, {share:.0%} of the target)"
    ),
    "refine_split": (
        "{source}: split {splits} x {splits} for the bounces (its triangles near {receiver} are {ratio:.0f}"
        " times larger than {receiver}'s; bounced light is interpolated from the vertices it hits)"
    ),
    "refine_split_measured": (
        "{source}: split {splits} x {splits} for the bounces (its triangles near {receiver} are {ratio:.0f}"
        " times larger than {receiver}'s; bounced light is interpolated from the vertices it hits; it changes"
        " the lighting of {object} by {effect:.1%})"
    ),
    "coarse_source": (
        "{source}: its triangles near {receiver} are {ratio:.0f} times larger than {receiver}'s (longest edges"
        " {source_edge:.3g} against {receiver_edge:.3g}); the light it reflects is interpolated from its"
        " vertices, so subdivide it for accurate bounces"
    ),
}


def add_wording(codes: dict) -> None:
    """Add reason codes and their wordings (a method's package adds its own when it is
    imported); a code worded otherwise already is a ValueError."""
    for code, text in codes.items():
        if WORDING.get(code, text) != text:
            raise ValueError(f"reason code {code!r} is worded already")
    WORDING.update(codes)


def remove_wording(code: str) -> None:
    """Take a code out again (a method package unloaded)."""
    WORDING.pop(code, None)


@dataclasses.dataclass(frozen=True)
class Reason:
    """A reason code and the values its wording needs.

    Parameters
    ----------
    code : str
        A key of :data:`WORDING`.
    values : dict
        Numbers (fractions, counts) and names the wording refers to; JSON-serializable.
    """

    code: str
    values: dict[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        if self.code not in WORDING:
            raise ValueError(f"unknown reason code {self.code!r}")

    def text(self) -> str:
        """The reason in words (one sentence, no trailing period)."""
        return WORDING[self.code].format(**self.values)

    def to_dict(self) -> dict:
        return {"code": self.code, "values": dict(self.values)}

    @classmethod
    def from_dict(cls, data: dict) -> Reason:
        return cls(str(data["code"]), dict(data.get("values", {})))


def texts(reasons) -> str:
    """Several reasons of one topic as one line (``'; '`` between them), for reports."""
    return "; ".join(reason.text() for reason in reasons)


def to_dicts(reasons_by_topic: dict) -> dict:
    """``{topic: [Reason]}`` as JSON-ready ``{topic: [{code, values}]}``."""
    return {topic: [r.to_dict() for r in reasons] for topic, reasons in reasons_by_topic.items()}


def from_dicts(data: dict) -> dict:
    """Inverse of :func:`to_dicts`; unknown codes (a newer add-on's record) are dropped."""
    out = {}
    for topic, items in data.items():
        out[topic] = [Reason.from_dict(item) for item in items if item.get("code") in WORDING]
    return out
