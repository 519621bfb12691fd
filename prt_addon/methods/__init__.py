"""Transfer methods: one module a method, one registry.

A transfer method turns a scene (:class:`prt_addon.scene.SceneArrays`) into per-vertex transfer
and relights it. Everything the rest of the add-on needs to know about a method, it declares on
its class (:class:`TransferMethod`): what it reads from the scene, whether it casts rays and of
which kind, whether it computes per object or for the whole scene at once, its lighting basis,
its codec (how its arrays become attribute blocks), its GLSL file and the CPU relight the GPU
tests compare the shader with. The bake pipeline (:mod:`prt_addon.pipeline`), the Blender bridge,
the API and the panels work from this registry only, so adding a method is one module here, one
GLSL file (``gpu_shaders/method_<glsl>.glsl``) and its :func:`register` call
(``docs/architecture.md`` has the steps).

Registered now: ``UNSHADOWED``, ``SHADOWED``, ``INTERREFLECTED`` (Sloan, Kautz and Snyder 2002),
all diffuse SH transfer vectors sharing :class:`SHVectorMethod`; ``ALL_FREQUENCY`` and
``ALL_FREQUENCY_INTERREFLECTED`` (Ng, Ramamoorthi and Hanrahan 2003); ``GLOSSY`` (transfer
matrices relit through the Principled BSDF's specular lobe, Sloan 2002 and 2003).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .. import auto, bases, codecs, sh
from ..codecs import sh_vector

__all__ = [
    "Settings",
    "Transfer",
    "GPUPayload",
    "GPULighting",
    "TransferMethod",
    "SHVectorMethod",
    "bands",
    "register",
    "unregister",
    "get",
    "names",
    "items",
]


@dataclasses.dataclass
class Settings:
    """What one compute step is asked for.

    Attributes
    ----------
    lmax : int
        Band limit (or order) of the method's basis.
    samples : int
        Rays per sample site (0 for closed forms).
    bounces : int or None
        Interreflection bounces; None adds bounces while each adds at least ``bounce_threshold``.
    bounce_threshold : float
        Share of the light below which automatic bounces stop.
    threads : int or None
        Worker threads (None: all cores).
    options : dict
        The method's own options (its :attr:`TransferMethod.OPTIONS`, checked).
    environment : (H, W, 3) ndarray or None
        The scene's lighting (equirect linear radiance), for methods that need ``'environment'``
        (None: not known, e.g. a uniform sky).
    target : float
        The bake's relative error target (what a method's own automatic choices aim at).
    memory : int or None
        Bytes an interreflected bake may hold beyond its result (None: within about twice the
        stored transfer; see :func:`prt_addon.transfer.interreflected_transfer`).
    """

    lmax: int
    samples: int = 0
    bounces: int | None = 0
    bounce_threshold: float = auto.BOUNCE_SHARE * auto.DEFAULT_TARGET
    threads: int | None = None
    options: dict = dataclasses.field(default_factory=dict)
    environment: np.ndarray | None = dataclasses.field(default=None, repr=False, compare=False)
    target: float = auto.DEFAULT_TARGET
    memory: int | None = None


@dataclasses.dataclass
class Transfer:
    """One object's computed transfer and what it cost.

    ``values`` is the method's own array (for :class:`SHVectorMethod`: ``(V, n)`` or
    ``(V, n, 3)`` float32 SH transfer vectors).
    """

    method: str
    lmax: int
    values: np.ndarray
    samples: int = 0
    bounces: int = 0
    rays: int = 0
    seconds: float = 0.0
    bounce_energy: list = dataclasses.field(default_factory=lambda: [1.0])
    #: The method's options as baked, with what it resolved (an 'AUTO' size, the layout); None:
    #: the settings' options as they were.
    options: dict | None = None
    #: The method's own choices and why (topic -> [Reason]), added to the object's reasons.
    reasons: dict = dataclasses.field(default_factory=dict)
    #: What the user should fix or know (Reasons whose text names the object), for the report.
    warnings: list = dataclasses.field(default_factory=list)


@dataclasses.dataclass
class GPUPayload:
    """What the GPU side needs to draw a method's transfer (no GPU objects: arrays only).

    Attributes
    ----------
    glsl : str
        The method's GLSL file, ``gpu_shaders/method_<glsl>.glsl``: it defines
        ``vec3 prt_radiance(int vertex, vec3 albedo, vec3 position, vec3 normal, vec3 to_eye)`` (see ``gpu_shaders/prt_vert.glsl``).
    variant : str
        Shader cache key (one compiled shader per distinct variant).
    defines : dict
        Preprocessor defines of the variant.
    textures : dict
        Sampler name -> ``(N, 4)`` float32 texels (wrapped into rows by the GPU side).
    lighting_vec4 : int
        ``vec4`` entries of the lighting block's ``coeffs`` array.
    frame_textures : tuple of str
        Samplers whose texels change with the lighting (:class:`GPULighting`), not per object.
    object_textures : tuple of str
        Samplers whose texels change with the lighting *and* differ per object (e.g. a CPCA
        model's cluster tables applied to the rotated light): made by
        :attr:`GPULighting.per_object` from ``state`` each time the lighting changes.
    state : object
        What ``per_object`` needs of this object (kept after the textures are uploaded).
    """

    glsl: str
    variant: str
    defines: dict
    textures: dict
    lighting_vec4: int
    frame_textures: tuple = ()
    object_textures: tuple = ()
    state: object = dataclasses.field(default=None, repr=False, compare=False)


@dataclasses.dataclass
class GPULighting:
    """A method's lighting for one rotation on the GPU: the block's rows and, for methods with
    ``frame_textures``, their texels (sampler name -> ``(N, 4)`` float32).

    For methods with ``object_textures``: ``per_object(payload)`` gives an object's texels under
    this lighting (sampler name -> ``(N, 4)`` float32), and ``key`` identifies the lighting (equal
    keys: equal texels, so a GPU cache may keep them while the light stands still).
    """

    rows: np.ndarray
    textures: dict = dataclasses.field(default_factory=dict)
    per_object: object = dataclasses.field(default=None, repr=False, compare=False)
    key: object = None


class TransferMethod:
    """Base of every transfer method; subclasses set the class attributes and implement
    :meth:`compute`, :meth:`encode`, :meth:`decode`, :meth:`relight`, :meth:`gpu_payload` and
    :meth:`gpu_lighting`."""

    #: Registry key, stored in bake records (never rename a registered method).
    name: str = ""
    #: Title Case label and one-line description for the UI.
    label: str = ""
    description: str = ""
    #: Lighting basis (:mod:`prt_addon.bases`) and codec (:mod:`prt_addon.codecs`).
    basis: str = "SH"
    codec: str = ""
    #: Scene inputs the method reads: 'normals', 'occluders', 'environment' (the World's lighting,
    #: at bake time) and surface inputs such as 'albedo'.
    needs: frozenset = frozenset({"normals"})
    #: Ray queries it casts: None, 'occluded' or 'intersect'.
    rays: str | None = None
    #: Whether ``Settings.samples`` (rays per vertex) matters to it (Auto chooses it then).
    uses_samples: bool = False
    #: 'OBJECT': computed per object; 'SCENE': once for all its objects together.
    scope: str = "OBJECT"
    #: Whether it gathers bounced light from the vertices its rays hit (then coarse occluders
    #: near the object are split for the bake: :func:`prt_addon.pipeline.bounce_sources`).
    interreflects: bool = False
    #: Whether relighting depends on the view direction (glossy methods).
    view_dependent: bool = False
    #: Position in the UI's lists (cheapest first).
    order: int = 100
    #: The number .blend files store for this method in enum settings: unique, never reused,
    #: never changed (0 is Auto; 1 to 3 are the first release's methods).
    enum_number: int = 0
    #: The method's own options and their defaults (``api.bake(options=...)``).
    OPTIONS: dict = {}

    def check_options(self, options: dict | None) -> dict:
        """This method's options from ``options`` (keys of other methods are left out), with
        defaults filled in; ValueError for a bad value."""
        return {key: (options or {}).get(key, default) for key, default in self.OPTIONS.items()}

    # -- baking ----------------------------------------------------------------------------
    def sites(self, scene, name: str) -> np.ndarray:
        """Indices into ``scene.points`` where the method samples transfer for ``name``."""
        return scene.vertices(name)

    def work(self, scene, names, settings: Settings) -> int:
        """Progress units :meth:`compute` reports for these objects (for the progress bar)."""
        return scene.count(names)

    def compute(self, scene, names, settings: Settings, *, tracer, progress) -> dict:
        """``{name: Transfer}`` for the objects ``names``; calls ``progress(done, total)``
        (which raises :class:`prt_addon.progress.Cancelled` when the bake is cancelled)."""
        raise NotImplementedError

    #: What besides lmax sets the size of the method's GPU textures (named when no lmax fits).
    gpu_resolution = ""

    def gpu_textures(self, n_vertices: int, settings: Settings, channels: int) -> list[int]:
        """Texels of each texture a draw of one object of ``n_vertices`` reads, at most what
        :meth:`compute` with ``settings`` will make (``channels``: 3 where bounces colour the
        transfer); a table that does not grow with the vertices (materials, lighting) counts as
        1 (one texture part). For the bake's up-front check against what the viewport reads
        (:func:`prt_addon.pipeline.check_gpu_budget`); empty: not checked."""
        return []

    # -- storage ---------------------------------------------------------------------------
    def encode(self, transfer: Transfer) -> codecs.Encoded:
        raise NotImplementedError

    def decode(self, encoded: codecs.Encoded) -> np.ndarray:
        raise NotImplementedError

    # -- relighting ------------------------------------------------------------------------
    def project(self, image, lmax: int, options: dict | None = None):
        """The environment as this method relights with it, at the bake's order and options (by
        default its basis's projection; the bridge caches it under :meth:`lighting_key`). The
        result has ``scaled(factor)``."""
        return bases.get(self.basis).project(image, lmax)

    def lighting_key(self, lmax: int, options: dict | None = None) -> tuple:
        """What :meth:`project`'s result depends on besides the image (a cache key)."""
        return (self.basis, int(lmax))

    def relight(self, values, lighting, *, rotation: float = 0.0, view=None, surface: dict) -> np.ndarray:
        """Outgoing radiance per vertex, ``(V, 3)`` float32 linear RGB, clamped at 0.

        ``lighting`` is the environment in the method's basis (:meth:`project`), ``rotation``
        radians about Z in the Mapping node's sense, ``view`` a world-space eye point (ignored by
        view-independent methods), ``surface`` per-vertex inputs (``'albedo'``: (V, 3)).
        """
        raise NotImplementedError

    def gpu_payload(self, values) -> GPUPayload:
        raise NotImplementedError

    def gpu_lighting(self, lighting, rotation: float, lmax: int, options: dict | None = None):
        """The lighting block's ``(lighting_vec4, 4)`` float32 rows for one rotation, or a
        :class:`GPULighting` with per-frame textures too."""
        raise NotImplementedError

    def summary(self, record: dict) -> str:
        """A few words on a stored bake for status lines, e.g. ``'shadowed, 9 SH bands, 1024 rays'``
        (no jargon: the band count is ``lmax + 1``)."""
        return f"{self.label.lower()}, {bands(record.get('lmax'))}"


class SHVectorMethod(TransferMethod):
    """Diffuse transfer as SH vectors (Sloan 2002): radiance ``albedo / pi * max(0, T . L)``.

    Shared by the unshadowed, shadowed and interreflected methods, which differ only in how
    they compute ``T``.
    """

    basis = "SH"
    codec = "sh_vector"
    glsl = "sh_vector"
    needs = frozenset({"normals", "albedo"})

    def gpu_textures(self, n_vertices: int, settings: Settings, channels: int) -> list[int]:
        # the SH vectors' texels, the one texture of these methods
        return [n_vertices * channels * sh_vector.texel_groups(sh.n_coeffs(settings.lmax))]

    def encode(self, transfer: Transfer) -> codecs.Encoded:
        return codecs.get(self.codec).encode(transfer.values)

    def decode(self, encoded: codecs.Encoded) -> np.ndarray:
        return codecs.get(self.codec).decode(encoded)

    def relight(self, values, lighting, *, rotation: float = 0.0, view=None, surface: dict) -> np.ndarray:
        lmax = math.isqrt(values.shape[1]) - 1
        rotated = lighting.rotated(rotation, lmax)
        values = np.asarray(values, dtype=np.float64)
        if values.ndim == 3:
            irradiance = np.einsum("vkc,kc->vc", values, rotated)
        else:
            irradiance = values @ rotated
        return np.maximum(surface["albedo"] / np.pi * irradiance, 0.0).astype(np.float32)

    def gpu_payload(self, values) -> GPUPayload:
        codec = codecs.get(self.codec)
        values = np.asarray(values)
        n = values.shape[1]
        channels = 3 if values.ndim == 3 else 1
        lmax = math.isqrt(n) - 1
        return GPUPayload(
            glsl=self.glsl,
            variant=f"{self.glsl}_l{lmax}_c{channels}",
            defines={
                "PRT_NCOEFF": str(n),
                "PRT_GROUPS": str(codec.texel_groups(n)),
                "PRT_CHANNELS": str(channels),
            },
            textures={"transfer_tex": codec.texels(values)},
            lighting_vec4=n,
        )

    def gpu_lighting(self, lighting, rotation: float, lmax: int, options: dict | None = None) -> np.ndarray:
        coeffs = lighting.rotated(rotation, lmax)
        out = np.zeros((len(coeffs), 4), dtype=np.float32)
        out[:, :3] = coeffs
        return out

    def summary(self, record: dict) -> str:
        text = f"{self.label.lower()}, {bands(record.get('lmax'))}"
        if record.get("samples"):
            text += f", {record['samples']} rays"
        return text


def bands(lmax) -> str:
    """``'9 SH bands'`` for lmax 8: the words status lines use for a band limit."""
    if lmax is None:
        return "SH bands unknown"
    count = int(lmax) + 1
    return f"{count} SH band" + ("" if count == 1 else "s")


_REGISTRY: dict[str, TransferMethod] = {}


def register(method: TransferMethod) -> TransferMethod:
    """Add a method instance to the registry (by its ``name``); returns it."""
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
    bases.get(method.basis)  # both must exist: fail at registration, not at the first bake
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
    """Registered methods in the UI's order (:attr:`TransferMethod.order`)."""
    return sorted(_REGISTRY.values(), key=lambda method: (method.order, method.name))


def names() -> list[str]:
    """Registered method names in the UI's order."""
    return [method.name for method in items()]


from . import allfreq, glossy, interreflected, shadowed, unshadowed  # noqa: E402  (each registers itself)

__all__ += ["allfreq", "glossy", "interreflected", "shadowed", "unshadowed"]
