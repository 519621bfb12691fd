"""Transfer methods: one package a method (or a family of methods), and the registry.

A transfer method turns a scene (:class:`prt_addon.scene.SceneArrays`) into per-vertex transfer
and relights it. It declares what it models, reads and stores on its class
(:class:`~.protocol.TransferMethod`); the pipeline, Auto, the bridge, the API and the GPU side
work from those declarations and this registry only, and never name a method. A method's
package holds everything that is its own: its helpers, codec, GLSL files, reason wordings
(:func:`prt_addon.reasons.add_wording`) and the needs it adds to Auto
(:func:`prt_addon.effects.register`). ``docs/architecture.md`` walks through adding one.

The packages shipped (:data:`PACKAGES`):

``diffuse``
    ``UNSHADOWED``, ``SHADOWED``, ``INTERREFLECTED``: diffuse SH transfer vectors (Sloan,
    Kautz and Snyder 2002).
``allfreq``
    ``ALL_FREQUENCY``, ``ALL_FREQUENCY_INTERREFLECTED``: visibility on a cube grid (Ng,
    Ramamoorthi and Hanrahan 2003).
``glossy``
    ``GLOSSY``: transfer matrices relit through the Principled BSDF's specular lobe, compressed
    by CPCA (Sloan 2002 and 2003).

A package outside this folder (another add-on's, a test's) is added with :func:`load`.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.util
import os
import sys

from .protocol import ROTATIONS, GPULighting, GPUPayload, Settings, Transfer, TransferMethod, bands

__all__ = [
    "Settings",
    "Transfer",
    "GPUPayload",
    "GPULighting",
    "TransferMethod",
    "bands",
    "register",
    "unregister",
    "get",
    "names",
    "items",
    "cheapest",
    "load",
    "unload",
    "Loaded",
    "PACKAGES",
]

#: The method packages of this folder, imported (and so registered) with it.
PACKAGES = ("diffuse", "allfreq", "glossy")

_REGISTRY: dict[str, TransferMethod] = {}


def register(method: TransferMethod) -> TransferMethod:
    """Add a method instance to the registry (by its ``name``); returns it. Its declarations
    are checked here, so a mistake fails at import, not at the first bake."""
    from .. import bases, codecs, effects, reasons

    if not method.name or not method.codec:
        raise ValueError(f"a transfer method needs a name and a codec, got {method!r}")
    if method.name in _REGISTRY and _REGISTRY[method.name] is not method:
        raise ValueError(f"a transfer method named {method.name!r} is already registered")
    taken = {m.enum_number: m.name for m in _REGISTRY.values() if m.name != method.name}
    if method.enum_number <= 0 or method.enum_number in taken:
        raise ValueError(
            f"transfer method {method.name!r} needs a unique enum_number above 0"
            f" (taken: {sorted(taken)}); it is stored in .blend files"
        )
    if method.rotation not in ROTATIONS:
        raise ValueError(f"transfer method {method.name!r}: rotation must be one of {ROTATIONS}")
    if method.scope not in ("OBJECT", "SCENE") or method.rays not in (None, "occluded", "intersect"):
        raise ValueError(
            f"transfer method {method.name!r}: scope must be 'OBJECT' or 'SCENE' and rays None,"
            f" 'occluded' or 'intersect', got {method.scope!r} and {method.rays!r}"
        )
    unworded = [
        code for code in (method.max_lmax_reason, method.fixed_rays_reason) if code not in reasons.WORDING
    ]
    if unworded:
        raise ValueError(f"transfer method {method.name!r} names reason codes without a wording: {unworded}")
    unknown = sorted(set(method.provides) - set(effects.names()))
    if unknown:
        raise ValueError(
            f"transfer method {method.name!r} provides unknown effects {unknown}; register them"
            f" first (prt_addon.effects.register); known: {', '.join(effects.names())}"
        )
    if not method.glsl:
        raise ValueError(f"transfer method {method.name!r} names no GLSL file")
    bases.get(method.basis)  # both must exist
    codecs.get(method.codec)
    _REGISTRY[method.name] = method
    return method


def unregister(name: str) -> None:
    """Remove a method from the registry (add-ons extending the registry, tests)."""
    _REGISTRY.pop(name, None)


def get(name: str) -> TransferMethod:
    """The registered method ``name``; ``KeyError`` naming the known ones otherwise."""
    try:
        return _REGISTRY[name]
    except KeyError:
        raise KeyError(f"unknown transfer method {name!r}; registered: {', '.join(names())}") from None


def items() -> list[TransferMethod]:
    """Registered methods in the UI's order (:attr:`TransferMethod.order`, cheapest first)."""
    return sorted(_REGISTRY.values(), key=lambda method: (method.order, method.name))


def names() -> list[str]:
    """Registered method names in the UI's order."""
    return [method.name for method in items()]


def cheapest(needs, weights: dict) -> TransferMethod:
    """The method Auto bakes an object with that needs the effects ``needs``: the cheapest
    (:attr:`~TransferMethod.order`) of those that model the most of them, each effect counted
    by its weight (``weights``: effect -> weight, :attr:`prt_addon.effects.Effect.weight`), so
    that where no method models every need the ones that matter most are kept."""
    needs = set(needs)
    candidates = [m for m in items() if m.automatic]
    if not candidates:
        raise LookupError("no transfer method is registered for Auto")

    def score(method):
        return sum(weights.get(effect, 0.0) for effect in needs & set(method.provides))

    best = max(score(m) for m in candidates)
    return next(m for m in candidates if score(m) == best)  # items() is cheapest first


@dataclasses.dataclass
class Loaded:
    """What :func:`load` added: the package's module name and the names of the methods, codecs,
    effects and reason codes it registered (:func:`unload` takes them out again)."""

    module: str
    methods: list
    codecs: list
    effects: list
    wordings: list


def _registered() -> tuple:
    from .. import codecs, effects, reasons

    return set(_REGISTRY), set(codecs.names()), set(effects.names()), set(reasons.WORDING)


def load(path: str) -> Loaded:
    """Import the method package at ``path`` (a folder with an ``__init__.py``) as a subpackage
    of this one, so its relative imports (``from .. import register``, ``from ..diffuse import
    SHVectorMethod``) reach this registry. ValueError when it is no package or loaded already;
    a package that fails to import leaves nothing registered (the error is raised)."""
    folder = os.path.abspath(path).rstrip(os.sep)
    name = f"{__name__}.{os.path.basename(folder)}"
    init = os.path.join(folder, "__init__.py")
    if not os.path.isfile(init):
        raise ValueError(f"no method package at {path!r} (a folder with an __init__.py)")
    if name in sys.modules:
        raise ValueError(f"a method package named {name!r} is loaded already; unload it first")
    spec = importlib.util.spec_from_file_location(name, init, submodule_search_locations=[folder])
    before = _registered()
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module

    def added() -> Loaded:
        return Loaded(name, *(sorted(now - was) for now, was in zip(_registered(), before, strict=True)))

    try:
        spec.loader.exec_module(module)
    except BaseException:
        unload(added())  # what it registered before it failed, and its modules
        raise
    return added()


def unload(loaded: Loaded) -> None:
    """Take out what :func:`load` added (methods, codecs, effects, reason codes, modules)."""
    from .. import codecs, effects, reasons

    for name in loaded.methods:
        unregister(name)
    for name in loaded.codecs:
        codecs.unregister(name)
    for name in loaded.effects:
        effects.unregister(name)
    for code in loaded.wordings:
        reasons.remove_wording(code)
    for module in [m for m in sys.modules if m == loaded.module or m.startswith(loaded.module + ".")]:
        del sys.modules[module]


for _package in PACKAGES:  # each registers its methods, codecs, wordings and effects
    importlib.import_module(f"{__name__}.{_package}")
