"""What a scene may need a bake to model, and how Auto measures it.

An :class:`Effect` is a named part of light transport (shadows, bounces, sharp light, specular
reflection, ...). Transfer methods declare the effects they model
(:attr:`prt_addon.methods.TransferMethod.provides`); Auto measures per object which effects
change its lit result at the error target and bakes it with the cheapest method that models
them (:func:`prt_addon.methods.cheapest`). Auto's pilots measure shadows and bounces
(:mod:`prt_addon.auto`); every other effect brings its own :attr:`Effect.measure`, registered
by whoever defines it (Auto for sharp light, a method's package for what only it models).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

from .reasons import Reason

__all__ = ["Effect", "Measured", "Probe", "register", "unregister", "get", "names", "items"]


@dataclasses.dataclass
class Measured:
    """One effect measured for one object: whether the object needs it, why (its reasons, shown
    under the effect's topic) and the numbers behind it (the report's measures)."""

    needed: bool
    reasons: list  # of Reason
    measures: dict = dataclasses.field(default_factory=dict)


@dataclasses.dataclass
class Probe:
    """What an effect's measure may look at for one bake.

    Attributes
    ----------
    scene : prt_addon.scene.SceneArrays
    environment : (H, W, 3) ndarray or None
        The World's lighting (equirect linear radiance; None: a uniform sky).
    lighting : (n, 3) ndarray
        The pilots' SH lighting (the environment's, or the uniform sky), to Auto's highest order.
    target : float
        The bake's relative error target.
    cache : dict
        Shared by every measure of the bake (what one measure computes once for all objects).
    """

    scene: object
    environment: object
    lighting: object
    target: float
    cache: dict = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True)
class Effect:
    """A part of light transport a bake may model.

    Attributes
    ----------
    name : str
        Registry key, e.g. 'shadows' (methods list it in ``provides``).
    label : str
        Words for reasons, e.g. 'sharp shadows'.
    weight : float
        How much it matters where no method models all of an object's needs: the method that
        models the needs of the largest total weight wins (:func:`prt_addon.methods.cheapest`).
    topic : str
        The reasons topic its measurement is shown under (the panel's line).
    after : frozenset of str
        Effects that must be needed for this one to matter (sharp light only where shadows
        matter); it is measured only then.
    measure : callable or None
        ``measure(probe, name) -> Measured or None`` (None: nothing to measure for that object,
        e.g. no material inputs); None: measured by Auto's pilots.
    """

    name: str
    label: str
    weight: float
    topic: str
    after: frozenset = frozenset()
    measure: Callable | None = dataclasses.field(default=None, compare=False)

    def forced(self, needed: bool) -> Measured:
        """The measurement when the user fixed whether the effect is modelled."""
        return Measured(bool(needed), [Reason("user")])


_REGISTRY: dict[str, Effect] = {}


def register(effect: Effect) -> Effect:
    """Add an effect (by its ``name``); a name taken by another effect is a ValueError."""
    if effect.name in _REGISTRY and _REGISTRY[effect.name] != effect:
        raise ValueError(f"an effect named {effect.name!r} is already registered")
    unknown = sorted(set(effect.after) - set(_REGISTRY))
    if unknown:
        raise ValueError(f"effect {effect.name!r} comes after unknown effects {unknown}")
    _REGISTRY[effect.name] = effect
    return effect


def unregister(name: str) -> None:
    _REGISTRY.pop(name, None)


def get(name: str) -> Effect:
    try:
        return _REGISTRY[name]
    except KeyError:
        raise KeyError(f"unknown effect {name!r}; registered: {', '.join(_REGISTRY)}") from None


def names() -> list[str]:
    """Registered effects in the order they are measured."""
    return list(_REGISTRY)


def items() -> list[Effect]:
    return list(_REGISTRY.values())
