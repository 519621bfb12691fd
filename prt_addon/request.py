"""What a bake is asked for: the one request type, made by the UI, the API and the farm alike.

A :class:`Request` holds the objects to bake and every setting a user may give, and checks them
all when it is made (a bad value is a ``ValueError`` naming it, before anything is read or
traced). The bridge adds what it reads from the scene (the World's lighting, the GPU's limits);
:func:`prt_addon.pipeline.run` takes it from there.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from . import adaptive, auto, methods
from .raytrace import BACKENDS

__all__ = ["AUTO", "SHADOWS", "Request", "request_methods"]

#: Methods a request may ask for: AUTO chooses one per object.
AUTO = "AUTO"
#: Under Auto, how shadows are baked: as the lighting needs, always smooth, always sharp (the
#: 'sharp_light' effect measured, or fixed off or on).
SHADOWS = {"AUTO": {}, "SMOOTH": {"sharp_light": False}, "SHARP": {"sharp_light": True}}


def request_methods() -> list[str]:
    """``'AUTO'`` and every registered method, in the UI's order."""
    return [AUTO] + methods.names()


def _limits(name: str, value) -> adaptive.Limits:
    """An object's refinement limits from a :class:`~prt_addon.adaptive.Limits` or a
    ``(budget, min_edge)`` pair; ValueError naming the object for a bad one."""
    try:
        budget, min_edge = (value.budget, value.min_edge) if isinstance(value, adaptive.Limits) else value
        budget = None if budget is None else int(budget)
        min_edge = float(min_edge)
    except (TypeError, ValueError):
        raise ValueError(
            f"object {name!r}: limits must be (detail budget, smallest edge), e.g. (None, 0.0), got {value!r}"
        ) from None
    if (budget is not None and budget < 0) or not min_edge >= 0.0:
        raise ValueError(
            f"object {name!r}: the detail budget must be None (automatic) or 0 or more vertices and the"
            f" smallest edge 0 or more, got {budget!r} and {min_edge!r}"
        )
    return adaptive.Limits(budget, min_edge)


@dataclasses.dataclass
class Request:
    """What a bake is asked for.

    Attributes
    ----------
    names : list of str
        Objects to bake (keys of ``SceneArrays.ranges``).
    method : str
        'AUTO' or a registered method name.
    lmax, samples : int or None
        None: chosen (Auto's pilot, or the environment's band limit).
    bounces : int or None
        None: automatic for methods that interreflect (added while a bounce adds more than
        ``auto.BOUNCE_SHARE * target`` of the light); N: exactly N (N > 0: such methods only).
        The API and the UI take 0 for automatic (``api.bake_request``).
    target : float
        Relative error target of every automatic choice.
    refine : {'AUTO', True, False}
        Split coarse bounce sources: when a pilot says it matters, always, or never (warn).
    adaptive : {'AUTO', True, False}
        Adaptive detail (:mod:`prt_addon.adaptive`): refine each baked object where its light
        varies across its triangles, when the detail pilot says it misses the target ('AUTO'),
        always letting the refinement decide where (True), or never (False).
    limits : dict
        ``name -> adaptive.Limits`` (or ``(budget, min_edge)``): how far each object may be
        refined (default :class:`prt_addon.adaptive.Limits`).
    shadows : {'AUTO', 'SMOOTH', 'SHARP'}
        Under Auto: sharp shadows where the lighting has a concentrated peak, or always smooth,
        or always sharp (:data:`SHADOWS`: the 'sharp_light' effect measured, or fixed).
    backend : {'AUTO', 'EMBREE', 'BVH'}
        The ray backend asked for (the bridge resolves 'AUTO').
    threads : int or None
        Worker threads (None: every core).
    memory : int or None
        Bytes an interreflected bake may hold beyond its result; None: about twice the stored
        transfer in all (``docs/engine.md``, interreflection).
    options : dict
        Methods' own options (e.g. the all-frequency method's ``relight``); each method takes the
        keys it knows (:attr:`prt_addon.methods.TransferMethod.OPTIONS`).
    environment : (H, W, 3) ndarray or None
        The scene's lighting (equirect linear radiance); None is a uniform white sky. Read by
        the bridge, not asked for.
    environment_name : str
        For reasons ("chosen for forest.exr").
    gpu_limits : (int, int) or None
        ``(part_texels, samplers)``: the texels of one GPU texture and how many of them a draw
        may read (the bridge sets what its shaders read); None: no check.
    """

    names: list
    method: str = AUTO
    lmax: int | None = None
    samples: int | None = None
    bounces: int | None = None
    target: float = auto.DEFAULT_TARGET
    refine: object = "AUTO"
    adaptive: object = "AUTO"
    limits: dict = dataclasses.field(default_factory=dict)
    shadows: str = "AUTO"
    backend: str = "AUTO"
    threads: int | None = None
    memory: int | None = None
    options: dict = dataclasses.field(default_factory=dict)
    environment: np.ndarray | None = dataclasses.field(default=None, repr=False)
    environment_name: str = ""
    gpu_limits: tuple[int, int] | None = None

    def __post_init__(self):
        known = request_methods()
        if self.method not in known:
            raise ValueError(f"method must be one of {', '.join(known)}, got {self.method!r}")
        self.names = list(self.names)
        if not self.names:
            raise ValueError("no objects to bake")
        if self.lmax is not None and not 0 <= int(self.lmax) <= 30:
            raise ValueError(f"lmax must be between 0 and 30, got {self.lmax!r}")
        if self.samples is not None and int(self.samples) < 1:
            raise ValueError(f"samples must be a positive integer or None (automatic), got {self.samples!r}")
        self._check_bounces()
        if not 0.0 < float(self.target) < 1.0:
            raise ValueError(
                f"the error target must be between 0 and 1 (e.g. 0.02 for 2%), got {self.target!r}"
            )
        if self.refine not in (True, False, "AUTO"):
            raise ValueError(f"refine must be True, False or 'AUTO', got {self.refine!r}")
        if self.adaptive not in (True, False, "AUTO"):
            raise ValueError(f"adaptive must be True, False or 'AUTO', got {self.adaptive!r}")
        self.limits = {name: _limits(name, value) for name, value in dict(self.limits or {}).items()}
        if self.shadows not in SHADOWS:
            raise ValueError(f"shadows must be {', '.join(map(repr, SHADOWS))}, got {self.shadows!r}")
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {self.backend!r}")
        if self.threads is not None and int(self.threads) < 0:
            raise ValueError(f"threads must be 0 or more (0 or None: every core), got {self.threads!r}")
        self.threads = int(self.threads) or None if self.threads is not None else None
        if self.memory is not None and int(self.memory) < 0:
            raise ValueError(f"memory must be 0 or more bytes, or None (automatic), got {self.memory!r}")
        self.memory = int(self.memory) or None if self.memory is not None else None  # 0: automatic
        self.options = dict(self.options or {})
        known = {key for method in methods.items() for key in method.OPTIONS}
        unknown = sorted(set(self.options) - known)
        if unknown:
            raise ValueError(
                f"unknown option {unknown[0]!r}; the methods' options are {', '.join(sorted(known))}"
            )
        for method in methods.items():
            method.check_options(self.options)  # a bad value is an error now, not after the pilots

    def _check_bounces(self) -> None:
        if self.bounces is None:
            return  # automatic
        if int(self.bounces) < 0:
            raise ValueError(f"bounces must be 0 or more, or None (automatic), got {self.bounces!r}")
        self.bounces = int(self.bounces)
        if self.bounces > 0 and self.method != AUTO and not methods.get(self.method).interreflects:
            which = ", ".join(m.name for m in methods.items() if m.interreflects)
            raise ValueError(f"bounces > 0 needs a method that interreflects ({which}) or 'AUTO'")

    @property
    def forced_effects(self) -> dict:
        """Effects the user fixed (modelled or not) instead of Auto measuring them."""
        return dict(SHADOWS[self.shadows])

    @property
    def needs_environment(self) -> bool:
        """Whether planning reads the environment: a band limit or a pilot to choose, or the
        bounce-source pilot of an interreflecting method."""
        if self.lmax is None or self.needs_choice:
            return True
        method = methods.get(self.method)
        return "environment" in method.inputs or (method.interreflects and self.refine == "AUTO")

    @property
    def needs_choice(self) -> bool:
        """Whether Auto's pilots run: for the method, or for the rays of a ray-casting method."""
        return self.method == AUTO or (self.samples is None and methods.get(self.method).uses_samples)
