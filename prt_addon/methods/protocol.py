"""What a transfer method is: its declarations and the data it exchanges with the rest.

A method declares on its class (:class:`TransferMethod`) everything the pipeline, Auto, the
bridge, the viewport and the staleness rules need to know about it, as data: the effects it
models (Auto picks the cheapest method that models what a scene needs), what it reads from the
scene, whether and how it casts rays, whether it bakes per object or for the whole scene, its
lighting basis and how that may turn, its band limits, its codec and GLSL files. Nothing outside
its package asks for its name or its basis. ``docs/architecture.md`` walks through adding one.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import os
import sys

import numpy as np

from .. import auto, bases, codecs
from ..reasons import Reason

__all__ = [
    "Settings",
    "Transfer",
    "GPUPayload",
    "GPULighting",
    "TransferMethod",
    "ROTATIONS",
    "bands",
    "bounce_words",
]

#: How a method's lighting may turn with a rotated environment or object: any rotation, or about
#: Z only (a grid whose stored band is where its lights turn about Z).
ROTATIONS = ("ANY", "Z")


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
        The scene's lighting (equirect linear radiance), for methods with ``'environment'`` in
        their :attr:`~TransferMethod.inputs` (None: not known, e.g. a uniform sky).
    target : float
        The bake's relative error target (what a method's own automatic choices aim at).
    memory : int or None
        Bytes an interreflected bake may hold beyond its result (None: within about twice the
        stored transfer; ``docs/engine.md``, interreflection).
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

    ``values`` is the method's own array (for the diffuse SH methods: ``(V, n)`` or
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
    """What the GPU side needs to draw a method's transfer (no GPU objects: arrays only); made
    by :meth:`TransferMethod.payload`.

    Attributes
    ----------
    source : str
        The method's GLSL (its :attr:`~TransferMethod.glsl` files): it defines
        ``vec3 prt_radiance(int vertex, vec3 albedo, vec3 position, vec3 normal, vec3 to_eye)``
        (see ``gpu_shaders/prt_vert.glsl``).
    variant : str
        Shader cache key, a GLSL identifier: the stem of the method's last GLSL file and a
        digest of the source and the defines (one compiled shader per distinct pair, shared by
        methods that draw alike).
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
    albedo_linear : bool
        Whether ``prt_radiance`` is ``albedo`` times what it returns for an albedo of 1 (diffuse
        transfer); False where it is affine in it (a specular part that the albedo does not
        scale): a per-pixel albedo then evaluates it at 0 and 1.
    pixel_specular : bool
        Whether the GLSL draws part of its radiance per pixel: it defines ``vec4
        prt_vertex_specular(int vertex, vec3 normal, vec3 to_eye, out int material, out vec3
        base)`` and ``vec3 prt_pixel_specular(int material, vec4 values, vec3 normal, vec3
        to_eye)``, and leaves that part out of ``prt_radiance`` where ``PRT_PIXEL_SPECULAR`` is
        defined (every variant but the per-vertex read-back); the vertex's ``values`` reach the
        pixel interpolated, and the pixel adds its part less the interpolated ``base`` (what its
        part replaces of the vertex's radiance).
    """

    source: str
    variant: str
    defines: dict
    textures: dict
    lighting_vec4: int
    frame_textures: tuple = ()
    object_textures: tuple = ()
    state: object = dataclasses.field(default=None, repr=False, compare=False)
    albedo_linear: bool = True
    pixel_specular: bool = False


@dataclasses.dataclass
class GPULighting:
    """A method's lighting for one rotation on the GPU: the block's rows and, for methods with
    ``frame_textures``, their texels (sampler name -> ``(N, 4)`` float32).

    For methods with ``object_textures``: ``per_object(payload)`` gives an object's texels under
    this lighting (sampler name -> ``(N, 4)`` float32), and ``key`` identifies the lighting (equal
    keys: equal texels, so a GPU cache may keep them while the light stands still).

    ``frame_key``: None, or what identifies ``textures`` (equal keys: equal texels, so the GPU
    side keeps them uploaded while only the rotation changes, e.g. a prefiltered environment).

    ``pixel_lights``: None, or ``(directions, energies, spreads)``, ``(P, 3)``, ``(P, 3)`` and
    ``(P,)`` float64, of the lights whose direct light the draw adds per pixel through shadow maps
    (:mod:`prt_addon.shadowmap`), in the bake's frame and scaled, with their angular sizes
    (``BrightLights.spread``); the rows then mark them for the vertex stage to leave out in
    the shader variant that draws them (every other variant keeps them per vertex).
    """

    rows: np.ndarray
    textures: dict = dataclasses.field(default_factory=dict)
    per_object: object = dataclasses.field(default=None, repr=False, compare=False)
    key: object = None
    pixel_lights: tuple | None = None
    frame_key: object = None


@functools.cache
def _read_glsl(path: str) -> str:
    with open(path, encoding="utf-8") as handle:
        return handle.read()


class TransferMethod:
    """Base of every transfer method: subclasses set the declarations below and implement
    :meth:`compute`, :meth:`encode`, :meth:`decode`, :meth:`relight`, :meth:`gpu_payload` and
    :meth:`gpu_lighting`."""

    # -- identity ---------------------------------------------------------------------------
    #: Registry key, stored in bake records (never rename a registered method).
    name: str = ""
    #: Title Case label and one-line description for the UI.
    label: str = ""
    description: str = ""
    #: Its cost among the methods: Auto takes the cheapest that models what a scene needs, and
    #: the UI lists them in this order.
    order: int = 100
    #: The number .blend files store for this method in enum settings: unique, never reused,
    #: never changed (0 is Auto; 1 to 3 are the first release's methods).
    enum_number: int = 0

    # -- what it models ---------------------------------------------------------------------
    #: The effects it models (:mod:`prt_addon.effects`: 'shadows', 'bounces', 'sharp_light',
    #: 'specular', ...). Auto measures which a scene needs and takes the cheapest method that
    #: models them (:func:`prt_addon.methods.cheapest`).
    provides: frozenset = frozenset()
    #: Whether Auto may choose it (False: only when asked for by name).
    automatic: bool = True

    # -- what it reads ----------------------------------------------------------------------
    #: Scene inputs: 'normals', 'occluders', 'environment' (the World's lighting, at bake time)
    #: and surface inputs of :attr:`prt_addon.scene.SceneArrays.surface` ('albedo', 'specular').
    #: A surface input other than albedo is part of the bake (a change of it makes it stale).
    inputs: frozenset = frozenset({"normals"})
    #: Ray queries it casts: None, 'occluded' or 'intersect'.
    rays: str | None = None
    #: Whether ``Settings.samples`` (rays per vertex) matters to it (Auto chooses it then).
    uses_samples: bool = False
    #: The reason a method that takes no ray count gives for its rays (Auto's 'samples' topic).
    fixed_rays_reason: str = "samples_closed_form"
    #: 'OBJECT': computed per object; 'SCENE': once for all its objects together.
    scope: str = "OBJECT"
    #: Whether it gathers bounced light from the vertices its rays hit (coarse occluders near
    #: the object are split for the bake: :func:`prt_addon.pipeline.bounce_sources`; Auto adds
    #: bounces while they matter).
    interreflects: bool = False
    #: Whether relighting depends on the view direction.
    view_dependent: bool = False
    #: Vertices the automatic adaptive detail pool holds at least when an object of this method
    #: is refined (:func:`prt_addon.adaptive.adapt`; 0: the default pool).
    detail_pool: int = 0

    # -- its lighting -----------------------------------------------------------------------
    #: Lighting basis (:mod:`prt_addon.bases`), and how that lighting may turn (:data:`ROTATIONS`).
    basis: str = "SH"
    rotation: str = "ANY"
    #: The highest order it stores, and the reason code that says so when a bake asks for more.
    max_lmax: int = 30
    max_lmax_reason: str = "lmax_method_top"

    # -- storage and drawing ----------------------------------------------------------------
    #: A registered codec (:mod:`prt_addon.codecs`).
    codec: str = ""
    #: GLSL files, relative to the folder of the module of the class that sets this (or absolute,
    #: such as another package's ``IRRADIANCE_GLSL``), joined in order; together they define
    #: ``prt_radiance`` (see :class:`GPUPayload`).
    glsl: tuple = ()
    #: What besides lmax sets the size of the method's GPU textures (named when no lmax fits).
    gpu_resolution = ""
    #: The method's own options and their defaults (``api.bake(options=...)``).
    OPTIONS: dict = {}

    def check_options(self, options: dict | None) -> dict:
        """This method's options from ``options`` (keys of other methods are left out), with
        defaults filled in; ValueError for a bad value."""
        return {key: (options or {}).get(key, default) for key, default in self.OPTIONS.items()}

    def split_pixel_lights(self, lighting, rotation: float, options: dict | None):
        """``(lighting without its per-pixel lights' direct light, pixel_lights)``: what a path
        that adds those lights itself (by tracing them, Lighting to Image) relights with, and
        the lights as ``GPULighting.pixel_lights`` at ``rotation`` (None: there are none, and
        the lighting is returned as it is)."""
        return lighting, None

    def pixel_light_count(self, options: dict | None) -> int:
        """How many of the environment's brightest lights its draw adds per pixel, through shadow
        maps, instead of from its transfer (:mod:`prt_addon.shadowmap`; 0: none). Adaptive
        detail leaves their direct light out of what it refines."""
        return 0

    # -- planning ---------------------------------------------------------------------------
    def default_lmax(self, environment, environment_name: str, target: float) -> tuple[int, list]:
        """lmax and its reasons when neither the user nor Auto's pilots choose it: the band limit
        of the environment's lighting at ``target`` (4 without one), at most :attr:`max_lmax`."""
        if environment is None:
            return min(4, self.max_lmax), [Reason("lmax_no_environment", {"lmax": min(4, self.max_lmax)})]
        choice = bases.get("SH").choose_order(environment, target, search=auto.LMAX_RANGE[1])
        lmax = min(max(2, choice.lmax), self.max_lmax)
        values = {
            "image": environment_name,
            "lmax": choice.lmax,
            "what": "irradiance" if choice.kind == "diffuse" else "radiance",
            "error_percent": 100 * choice.error,
            "captured_percent": 100.0 * float(choice.band_fraction[: choice.lmax + 1].sum()),
        }
        reasons = [Reason("lmax_environment", values)]
        if not choice.reached:
            reasons.append(
                Reason("lmax_environment_missed", {"target_percent": 100 * choice.target, "lmax": lmax})
            )
        return lmax, reasons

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

    def gpu_textures(self, n_vertices: int, settings: Settings, channels: int) -> list[int]:
        """Texels of each texture a draw of one object of ``n_vertices`` reads, at most what
        :meth:`compute` with ``settings`` will make (``channels``: 3 where bounces colour the
        transfer); a table that does not grow with the vertices (materials, lighting) counts as
        1 (one texture part). For the bake's up-front check against what the viewport reads
        (:func:`prt_addon.pipeline.check_gpu_budget`); empty: not checked."""
        return []

    # -- storage ---------------------------------------------------------------------------
    def encode(self, transfer: Transfer) -> codecs.Encoded:
        """The computed transfer through the method's codec."""
        return codecs.get(self.codec).encode(transfer.values)

    def decode(self, encoded: codecs.Encoded):
        """The method's values from stored blocks (what :meth:`relight` takes)."""
        return codecs.get(self.codec).decode(encoded)

    # -- relighting ------------------------------------------------------------------------
    def project(self, image, lmax: int, options: dict | None = None):
        """The environment as this method relights with it, at the bake's order and options (by
        default its basis's projection; the bridge caches it under :meth:`lighting_key`). The
        result has ``scaled(factor)``."""
        return bases.get(self.basis).project(image, lmax)

    def lighting_key(self, lmax: int, options: dict | None = None) -> tuple:
        """What :meth:`project`'s result depends on besides the image (a cache key): which
        ``project`` it is (methods that inherit one share its result), the basis and the order."""
        project = type(self).project
        return (project.__module__, project.__qualname__, self.basis, int(lmax))

    def relight(self, values, lighting, *, rotation: float = 0.0, view=None, surface: dict) -> np.ndarray:
        """Outgoing radiance per vertex, ``(V, 3)`` float32 linear RGB, clamped at 0.

        ``lighting`` is the environment in the method's basis (:meth:`project`), ``rotation``
        radians about Z in the Mapping node's sense, or for a method whose :attr:`rotation` is
        'ANY' a (3, 3) lookup rotation (:mod:`prt_addon.frames`); ``view`` a world-space eye
        point (ignored by view-independent methods), ``surface`` per-vertex inputs
        (``'albedo'``: (V, 3), ``'positions'``, ``'normals'``: (V, 3) world space).
        """
        raise NotImplementedError

    def gpu_payload(self, values) -> GPUPayload:
        """What the GPU draws of ``values``: :meth:`payload` with the method's textures."""
        raise NotImplementedError

    def gpu_lighting(self, lighting, rotation: float, lmax: int, options: dict | None = None):
        """The lighting block's ``(lighting_vec4, 4)`` float32 rows for one rotation, or a
        :class:`GPULighting` with per-frame textures too."""
        raise NotImplementedError

    def glsl_source(self) -> str:
        """The method's GLSL: its :attr:`glsl` files (relative to the module of the class that
        names them, so a subclass elsewhere draws as its base does), joined."""
        owner = next(c for c in type(self).__mro__ if "glsl" in c.__dict__)
        folder = os.path.dirname(os.path.abspath(sys.modules[owner.__module__].__file__))
        return "".join(_read_glsl(os.path.normpath(os.path.join(folder, name))) for name in self.glsl)

    def payload(self, *, defines: dict, textures: dict, lighting_vec4: int, **extra) -> GPUPayload:
        """The :class:`GPUPayload` of this method's GLSL with these defines and textures (the one
        way a payload is made, so its variant always follows what the shader is compiled from)."""
        source = self.glsl_source()
        key = repr((source, sorted(defines.items()), int(lighting_vec4))).encode()
        digest = hashlib.blake2b(key, digest_size=6).hexdigest()
        return GPUPayload(
            source=source,
            variant=f"{os.path.splitext(os.path.basename(self.glsl[-1]))[0]}_{digest}",
            defines=dict(defines),
            textures=textures,
            lighting_vec4=int(lighting_vec4),
            **extra,
        )

    def summary(self, record: dict) -> str:
        """A few words on a stored bake for status lines, e.g. ``'shadowed, 9 SH bands, 1024 rays'``
        (no jargon: the band count is ``lmax + 1``)."""
        text = f"{self.label.lower()}, {bands(record.get('lmax'))}"
        if self.uses_samples and record.get("samples"):
            text += f", {record['samples']} rays"
        if self.interreflects:
            text += ", " + bounce_words(record)
        return text


def bounce_words(record: dict) -> str:
    """``'2 bounces'``: the bounce count of a stored bake in words."""
    count = int(record.get("bounces", 0))
    return f"{count} bounce" + ("" if count == 1 else "s")


def bands(lmax) -> str:
    """``'9 SH bands'`` for lmax 8: the words status lines use for a band limit."""
    if lmax is None:
        return "SH bands unknown"
    count = int(lmax) + 1
    return f"{count} SH band" + ("" if count == 1 else "s")
