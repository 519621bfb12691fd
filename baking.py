"""Blender glue for baking diffuse transfer: scene geometry in, mesh attributes out.

Everything that touches bpy runs on the main thread: :func:`gather_scene` reads the evaluated
depsgraph into numpy arrays, :func:`compute` runs the engine (which may use worker threads and
never sees bpy), and :func:`store` writes the results. Nothing is written before every object's
transfer is computed, so a cancelled or failed bake leaves every mesh as it was.

Storage (point domain, saved in the .blend, listed under Data > Attributes):

- ``prt_T0``, ``prt_T1``, ...: ``FLOAT4X4`` attributes, 16 transfer coefficients each in flat SH
  index order (``l * (l + 1) + m``), zero-padded; ``ceil((lmax + 1)^2 / 16)`` of them. Scalar
  transfer (unshadowed, shadowed): albedo is applied when relighting.
- ``prt_R0..``, ``prt_G0..``, ``prt_B0..``: the same per colour channel, for interreflected
  transfer when bounces between coloured surfaces make it colour-dependent (with grey albedos
  only, interreflected transfer is stored as scalar ``prt_T*`` too).

Where: on the object's own mesh when the evaluated mesh has the same vertices (no modifier adds
or removes any) and no other object uses that mesh; otherwise on a companion mesh
``PRT <object>`` made from the evaluated object (``Object.prt.transfer_mesh`` points to it), so
the transfer stays bound to the vertices the viewport shows across save and reload, and linked
duplicates (which see different occluders) each keep their own.

Albedo: the Base Color of the Principled BSDF feeding the material output; when that input is
linked (a texture), the material's viewport display colour is used instead and the report says so.
Occluders: every mesh object visible in the view layer and enabled for rendering (as Cycles
sees the scene), evaluated (modifiers, geometry nodes, instances), in world space.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import time

import numpy as np

from .prt_addon import raytrace, sh, transfer

__all__ = ["SceneGeometry", "gather_scene", "make_tracer", "compute", "store", "read_transfer", "status"]

DEFAULT_ALBEDO = (0.8, 0.8, 0.8)
ATTRIBUTE_FLOATS = 16
MODES = ("UNSHADOWED", "SHADOWED", "INTERREFLECTED")
#: Modes a bake may be asked for: AUTO chooses one of MODES per object (prt_addon/auto.py).
REQUEST_MODES = ("AUTO",) + MODES
#: Default relative error target of automatic choices (lmax, samples, mode).
DEFAULT_TARGET = 0.02
#: Coarse bounce sources are split until their triangles are at most this many times the
#: interreflected object's (median longest edges), in at most MAX_SPLITS x MAX_SPLITS parts.
REFINE_RATIO = 4.0
MAX_SPLITS = 8
#: Orders the pilot chooses lmax from.
AUTO_LMAX_RANGE = (2, 10)


@dataclasses.dataclass
class SceneGeometry:
    """World-space triangles of the occluders, with per-object vertex ranges."""

    points: np.ndarray  # (P, 3) float64
    normals: np.ndarray  # (P, 3) float64
    triangles: np.ndarray  # (T, 3) int64
    albedo: np.ndarray  # (T, 3) float64
    ranges: dict  # object name -> (first vertex, end vertex) for each non-instanced object
    warnings: list
    fingerprint: str  # geometry and albedo of all occluders

    def object_fingerprint(self, name: str) -> str:
        start, stop = self.ranges[name]
        return _digest(self.points[start:stop], self.normals[start:stop])


def _digest(*arrays) -> str:
    """Fingerprint of arrays; floats are quantized to about 1e-6 of their magnitude, so that
    moving something and moving it back (float round-off) does not count as a change."""
    h = hashlib.blake2b(digest_size=16)
    for a in arrays:
        if a.dtype.kind == "f":
            peak = float(np.abs(a).max()) if a.size else 0.0
            unit = 2.0 ** (math.floor(math.log2(peak)) - 20) if peak > 0 else 1.0
            a = np.round(np.nan_to_num(a) / unit).astype(np.int64)
        h.update(np.ascontiguousarray(a, dtype=np.int64).tobytes())
    return h.hexdigest()


def material_albedo(material, warnings: list) -> tuple[float, float, float]:
    """Linear RGB albedo of a material (see the module docstring)."""
    if material is None:
        return DEFAULT_ALBEDO
    import bpy

    # Before 5.0 a material may have a node tree that is switched off; from 5.0 nodes are always on.
    legacy_off = bpy.app.version < (5, 0, 0) and not material.use_nodes
    tree = None if legacy_off else material.node_tree
    if tree is not None:
        output = next((n for n in tree.nodes if n.type == "OUTPUT_MATERIAL" and n.is_active_output), None)
        surface = output.inputs["Surface"] if output else None
        if surface is not None and surface.is_linked:
            node = surface.links[0].from_node
            if node.type == "BSDF_PRINCIPLED":
                base = node.inputs["Base Color"]
                if not base.is_linked:
                    return tuple(float(x) for x in base.default_value[:3])
                warnings.append(
                    f"material {material.name!r}: Base Color is textured; using its viewport display colour"
                )
    return tuple(float(x) for x in material.diffuse_color[:3])


def _mesh_arrays(obj_eval, warnings: list):
    """Local-space vertices, vertex normals, triangles and per-triangle albedo of an evaluated object."""
    mesh = obj_eval.to_mesh()
    try:
        mesh.calc_loop_triangles()
        n_verts, n_tris = len(mesh.vertices), len(mesh.loop_triangles)
        co = np.empty(n_verts * 3, dtype=np.float64)
        mesh.vertices.foreach_get("co", co)
        normals = np.empty(n_verts * 3, dtype=np.float64)
        mesh.vertex_normals.foreach_get("vector", normals)
        tris = np.empty(n_tris * 3, dtype=np.int64)
        mesh.loop_triangles.foreach_get("vertices", tris)
        mats = np.empty(n_tris, dtype=np.int64)
        mesh.loop_triangles.foreach_get("material_index", mats)
        palette = np.array(
            [material_albedo(slot.material, warnings) for slot in obj_eval.material_slots] or [DEFAULT_ALBEDO]
        )
        albedo = palette[np.clip(mats, 0, len(palette) - 1)]
        return co.reshape(-1, 3), normals.reshape(-1, 3), tris.reshape(-1, 3), albedo
    finally:
        obj_eval.to_mesh_clear()


def gather_scene(depsgraph, *, include: set | None = None) -> SceneGeometry:
    """Every visible, render-enabled mesh (plus the objects in ``include``) in world space."""
    include = include or set()
    warnings: list = []
    cache: dict = {}
    parts = []
    ranges = {}
    count = 0
    for inst in depsgraph.object_instances:
        obj = inst.object
        if obj.type != "MESH" or not inst.show_self:
            continue
        original = obj.original
        if original.hide_render and original.name not in include:
            continue
        key = obj.name
        if key not in cache:
            cache[key] = _mesh_arrays(obj, warnings)
        co, normals, tris, albedo = cache[key]
        if len(co) == 0:
            continue
        m = np.array(inst.matrix_world, dtype=np.float64)
        world = co @ m[:3, :3].T + m[:3, 3]
        normal_matrix = (
            np.linalg.inv(m[:3, :3]).T if abs(np.linalg.det(m[:3, :3])) > 1e-300 else np.zeros((3, 3))
        )
        wn = normals @ normal_matrix.T
        lengths = np.linalg.norm(wn, axis=1, keepdims=True)
        wn = np.where(lengths > 0, wn / np.where(lengths > 0, lengths, 1.0), 0.0)
        if np.linalg.det(m[:3, :3]) < 0:  # a mirroring transform flips the winding
            tris = tris[:, [0, 2, 1]]
        if not inst.is_instance:
            ranges[original.name] = (count, count + len(world))
        parts.append((world, wn, tris + count, albedo, not original.hide_render, tris))
        count += len(world)
    if parts:
        points = np.concatenate([p[0] for p in parts])
        normals = np.concatenate([p[1] for p in parts])
        triangles = np.concatenate([p[2] for p in parts])
        albedo = np.concatenate([p[3] for p in parts])
    else:
        points, normals = np.zeros((0, 3)), np.zeros((0, 3))
        triangles, albedo = np.zeros((0, 3), dtype=np.int64), np.zeros((0, 3))
    bad = ~np.isfinite(points).all(axis=1)
    if bad.any():
        warnings.append(f"{int(bad.sum())} vertices with NaN or infinite coordinates are ignored")
        points = np.where(bad[:, None], 0.0, points)
    # Degenerate triangles never occlude; drop them from the tracer (Embree ignores them anyway).
    a, b, c = (points[triangles[:, i]] for i in range(3)) if len(triangles) else (np.zeros((0, 3)),) * 3
    area = np.linalg.norm(np.cross(b - a, c - a), axis=1) if len(triangles) else np.zeros(0)
    keep = (area > 0) & ~bad[triangles].any(axis=1) if len(triangles) else np.zeros(0, dtype=bool)
    triangles, albedo = triangles[keep], albedo[keep]
    # The fingerprint covers the render-enabled occluders only, so it does not depend on which
    # render-disabled objects a particular bake or status check includes.
    stable = [p for p in parts if p[4]]
    fingerprint = _digest(
        *(np.concatenate([p[i] for p in stable]) if stable else np.zeros((0, 3)) for i in (0, 5, 3))
    )
    return SceneGeometry(
        points=points,
        normals=normals,
        triangles=triangles,
        albedo=albedo,
        ranges=ranges,
        warnings=sorted(set(warnings)),
        fingerprint=fingerprint,
    )


def make_tracer(geometry: SceneGeometry, backend: str):
    """An object with ``occluded`` and ``intersect`` for the resolved backend ('EMBREE' or 'BVH')."""
    if len(geometry.triangles) == 0:
        return None
    if backend == "EMBREE":
        return raytrace.EmbreeOccluder(geometry.points, geometry.triangles)
    from .bvh import BVHOccluder

    return BVHOccluder(geometry.points, geometry.triangles)


@dataclasses.dataclass
class BakeResult:
    name: str
    transfer: np.ndarray  # (V, n) or (V, n, 3) float32
    mode: str
    lmax: int
    samples: int
    bounces: int
    rays: int
    seconds: float
    bounce_energy: list
    reasons: dict = dataclasses.field(default_factory=dict)


class _NoHits:
    """Tracer stand-in for a scene without triangles: nothing is ever hit."""

    @staticmethod
    def occluded(origins, directions):
        return np.zeros(len(origins), dtype=bool)

    @staticmethod
    def intersect(origins, directions):
        n = len(origins)
        return np.full(n, -1, dtype=np.int64), np.zeros(n), np.zeros(n)


def compute(
    geometry: SceneGeometry,
    names: list,
    *,
    mode: str,
    lmax: int,
    samples: int,
    bounces: int | None,
    tracer,
    threads: int | None,
    progress=None,
    bounce_threshold: float = 0.01,
) -> list:
    """Transfer for the objects ``names`` (which must be in ``geometry.ranges``). No bpy here.

    ``bounce_threshold``: with ``bounces=None``, interreflection stops once a bounce adds less
    than this share of the light.
    """
    tracer = tracer or _NoHits()
    results = []
    if mode == "INTERREFLECTED":
        start = time.perf_counter()
        counter = _RayCounter(tracer.intersect)
        full, energies = transfer.interreflected_transfer(
            geometry.points,
            geometry.normals,
            geometry.triangles,
            geometry.albedo,
            lmax,
            intersect=counter,
            samples=samples,
            bounces=bounces,
            bounce_threshold=bounce_threshold,
            progress=progress,
            threads=threads,
        )
        seconds = time.perf_counter() - start
        if np.array_equal(full[:, :, 0], full[:, :, 1]) and np.array_equal(full[:, :, 0], full[:, :, 2]):
            full = full[:, :, 0]  # grey surfaces only: the transfer is the same for every channel
        for name in names:
            lo, hi = geometry.ranges[name]
            share = (hi - lo) / max(1, len(geometry.points))
            results.append(
                BakeResult(
                    name,
                    full[lo:hi],
                    mode,
                    lmax,
                    samples,
                    len(energies) - 1,
                    int(counter.rays * share),
                    seconds * share,
                    energies,
                )
            )
        return results
    for name in names:
        lo, hi = geometry.ranges[name]
        start = time.perf_counter()
        if mode == "UNSHADOWED":
            values = transfer.unshadowed_exact(geometry.normals[lo:hi], lmax).astype(np.float32)
            rays = 0
        else:
            counter = _RayCounter(tracer.occluded)
            values = transfer.transfer_vectors(
                geometry.points[lo:hi],
                geometry.normals[lo:hi],
                lmax,
                samples=samples,
                occluded=counter,
                offset=transfer.default_offset(geometry.points),
                progress=progress,
                threads=threads,
            )
            rays = counter.rays
        results.append(
            BakeResult(name, values, mode, lmax, samples, 0, rays, time.perf_counter() - start, [1.0])
        )
    return results


class _RayCounter:
    """Wraps a query and counts the rays it was asked (thread-safe enough: += on ints under the GIL)."""

    def __init__(self, query):
        self.query = query
        self.rays = 0

    def __call__(self, origins, directions):
        self.rays += len(origins)
        return self.query(origins, directions)


# ---------------------------------------------------------------------------------------------
# Storage


def _attribute_names(n_coeffs: int, colored: bool) -> list:
    groups = math.ceil(n_coeffs / ATTRIBUTE_FLOATS)
    prefixes = ("prt_R", "prt_G", "prt_B") if colored else ("prt_T",)
    return [f"{p}{i}" for p in prefixes for i in range(groups)]


def _remove_prt_attributes(mesh) -> None:
    for name in [a.name for a in mesh.attributes if a.name.startswith(("prt_T", "prt_R", "prt_G", "prt_B"))]:
        mesh.attributes.remove(mesh.attributes[name])


def storage_mesh_needed(obj, depsgraph) -> bool:
    """True when the transfer must go to a companion mesh (see the module docstring)."""
    obj_eval = obj.evaluated_get(depsgraph)
    evaluated = obj_eval.to_mesh()
    try:
        same = len(evaluated.vertices) == len(obj.data.vertices)
    finally:
        obj_eval.to_mesh_clear()
    return not same or obj.data.users > 1


def store(obj, depsgraph, result: BakeResult, *, backend: str, geometry: SceneGeometry, lmax_reason: str):
    """Write one object's transfer and its bake settings, with the reasons of automatic choices
    (``Object.prt.bake_reasons``), on the main thread."""
    import bpy

    values = result.transfer
    colored = values.ndim == 3
    n = values.shape[1]
    names = _attribute_names(n, colored)
    groups = len(names) // (3 if colored else 1)
    padded_n = groups * ATTRIBUTE_FLOATS
    if storage_mesh_needed(obj, depsgraph):
        old = obj.prt.transfer_mesh
        target = bpy.data.meshes.new_from_object(
            obj.evaluated_get(depsgraph), preserve_all_data_layers=False, depsgraph=depsgraph
        )
        target.name = f"PRT {obj.name}"
        obj.prt.transfer_mesh = target
        if old is not None and old.users == 0:
            bpy.data.meshes.remove(old)
        storage = "COMPANION"
    else:
        if obj.prt.transfer_mesh is not None:
            old = obj.prt.transfer_mesh
            obj.prt.transfer_mesh = None
            if old.users == 0:
                bpy.data.meshes.remove(old)
        target = obj.data
        storage = "MESH"
    if len(target.vertices) != len(values):
        raise RuntimeError(
            f"object {obj.name!r}: {len(values)} transfer vectors for {len(target.vertices)} vertices"
        )
    _remove_prt_attributes(target)
    channels = [values[:, :, c] for c in range(3)] if colored else [values]
    finite = np.nan_to_num(np.asarray(channels, dtype=np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    for c, channel in enumerate(finite):
        block = np.zeros((len(values), padded_n), dtype=np.float32)
        block[:, :n] = channel
        for g in range(groups):
            attribute = target.attributes.new(names[c * groups + g], "FLOAT4X4", "POINT")
            attribute.data.foreach_set("value", np.ascontiguousarray(block[:, g * 16 : (g + 1) * 16]).ravel())
    settings = obj.prt
    settings.is_baked = True
    settings.baked_mode = result.mode
    settings.baked_lmax = result.lmax
    settings.baked_samples = result.samples
    settings.baked_bounces = result.bounces
    settings.baked_backend = backend
    settings.baked_colored = colored
    settings.baked_storage = storage
    settings.geometry_hash = geometry.object_fingerprint(obj.name)
    settings.scene_hash = geometry.fingerprint
    settings.lmax_reason = lmax_reason
    settings.bake_reasons = "; ".join(f"{key}: {text}" for key, text in result.reasons.items())
    settings.bake_serial += 1
    return storage


def read_transfer(obj) -> np.ndarray:
    """The stored transfer of ``obj``: ``(V, n)`` or ``(V, n, 3)`` float32."""
    settings = obj.prt
    if not settings.is_baked:
        raise ValueError(f"object {obj.name!r} has no PRT bake")
    mesh = settings.transfer_mesh if settings.baked_storage == "COMPANION" else obj.data
    if mesh is None:
        raise ValueError(f"object {obj.name!r}: its PRT companion mesh is missing; bake again")
    n = sh.n_coeffs(settings.baked_lmax)
    names = _attribute_names(n, settings.baked_colored)
    missing = [name for name in names if name not in mesh.attributes]
    if missing:
        raise ValueError(
            f"object {obj.name!r}: transfer attributes {', '.join(missing)} are missing; bake again"
        )
    groups = len(names) // (3 if settings.baked_colored else 1)
    channels = []
    for c in range(3 if settings.baked_colored else 1):
        block = np.empty((len(mesh.vertices), groups * 16), dtype=np.float32)
        for g in range(groups):
            flat = np.empty(len(mesh.vertices) * 16, dtype=np.float32)
            mesh.attributes[names[c * groups + g]].data.foreach_get("value", flat)
            block[:, g * 16 : (g + 1) * 16] = flat.reshape(-1, 16)
        channels.append(block[:, :n])
    return np.stack(channels, axis=2) if settings.baked_colored else channels[0]


def status(obj, depsgraph, geometry: SceneGeometry | None = None) -> tuple[str, str]:
    """('NOT_BAKED' | 'BAKED' | 'STALE', reason)."""
    settings = obj.prt
    if not settings.is_baked:
        return "NOT_BAKED", "not baked"
    geometry = geometry or gather_scene(depsgraph, include={obj.name})
    if obj.name not in geometry.ranges:
        return "STALE", "the object is hidden or has no geometry"
    if geometry.object_fingerprint(obj.name) != settings.geometry_hash:
        return "STALE", "the object's geometry or transform changed"
    if settings.baked_mode != "UNSHADOWED" and geometry.fingerprint != settings.scene_hash:
        return "STALE", "the occluders (other objects, their materials or transforms) changed"
    return (
        "BAKED",
        f"{settings.baked_mode.lower()}, lmax {settings.baked_lmax}, {settings.baked_samples} samples",
    )


# ---------------------------------------------------------------------------------------------
# A bake job: prepare (main thread), run (any thread, no bpy), finish (main thread)


class BakeJob:
    """One bake of several objects, split so that a modal operator can run the middle part in a
    worker thread. ``cancel()`` may be called from any thread."""

    def __init__(
        self,
        context,
        objects,
        *,
        mode,
        lmax,
        samples,
        bounces,
        backend,
        threads=None,
        print_progress=False,
        target=DEFAULT_TARGET,
        refine="AUTO",
    ):
        import bpy

        from . import environment
        from .prt_addon import bandlimit

        if mode not in REQUEST_MODES:
            raise ValueError(f"mode must be one of {', '.join(REQUEST_MODES)}, got {mode!r}")
        if samples is not None and int(samples) < 1:
            raise ValueError(f"samples must be a positive integer or None (automatic), got {samples!r}")
        if not 0.0 < float(target) < 1.0:
            raise ValueError(f"the error target must be between 0 and 1 (e.g. 0.02 for 2%), got {target!r}")
        if bounces is None or int(bounces) < 0:
            raise ValueError(f"bounces must be 0 (automatic for INTERREFLECTED) or more, got {bounces!r}")
        if int(bounces) > 0 and mode not in ("INTERREFLECTED", "AUTO"):
            raise ValueError("bounces > 0 needs mode='INTERREFLECTED' (or 'AUTO')")
        names = []
        for item in objects:
            obj = bpy.data.objects.get(item) if isinstance(item, str) else item
            if obj is None:
                raise ValueError(f"no object named {item!r}")
            if obj.type != "MESH":
                raise ValueError(
                    f"object {obj.name!r} is a {obj.type.lower()}, not a mesh; only meshes can be baked"
                )
            if not obj.visible_get():
                raise ValueError(f"object {obj.name!r} is hidden; show it to bake it")
            if obj.name not in names:
                names.append(obj.name)
        if not names:
            raise ValueError("no objects to bake")
        self.names = names
        self.mode = mode
        self.target = float(target)
        self.samples = None if samples is None else int(samples)
        self.bounces = None if (mode in ("INTERREFLECTED", "AUTO") and int(bounces) == 0) else int(bounces)
        self.backend = raytrace.resolve_backend(backend)
        self.threads = 1 if self.backend == "BVH" else threads
        self.depsgraph = context.evaluated_depsgraph_get()
        env = environment.world_environment(context.scene)
        image = environment.image_to_array(env[0]) if env is not None else None
        self.needs_choice = mode == "AUTO" or (self.samples is None and mode != "UNSHADOWED")
        if lmax is not None:
            if int(lmax) < 0 or int(lmax) > 30:
                raise ValueError(f"lmax must be between 0 and 30, got {lmax!r}")
            self.lmax, self.lmax_reason = int(lmax), "set by the user"
        elif self.needs_choice:
            self.lmax, self.lmax_reason = None, "chosen by the pilot"  # set in run()
        elif image is None:
            self.lmax, self.lmax_reason = 4, "no Environment Texture in the World: default lmax 4"
        else:
            choice = bandlimit.choose_lmax(image, self.target, lmax_search=10)
            self.lmax = max(2, choice.lmax)
            self.lmax_reason = f"chosen for {env[0].name}: {choice.describe()}"
        # The lighting the pilots judge under (uniform white without an environment); only the
        # automatic choices and the bounce-source check (interreflection) need it.
        self.coeffs = None
        if self.needs_choice or mode == "INTERREFLECTED":
            top = self.lmax if self.lmax is not None else AUTO_LMAX_RANGE[1]
            if image is not None:
                from .prt_addon import sh

                self.coeffs = sh.project_equirect(image, top)
            else:
                self.coeffs = np.zeros(((top + 1) ** 2, 3))
                self.coeffs[0] = 2.0 * np.sqrt(np.pi)  # radiance 1 in every direction
        self.choices = None
        self.pilot_seconds = 0.0
        self.warnings: list = []
        self.notes: list = []  # what the bake did that the report should say (not a problem)
        if refine not in (True, False, "AUTO"):
            raise ValueError(f"refine must be True, False or 'AUTO', got {refine!r}")
        self.refine = refine
        self.geometry = gather_scene(self.depsgraph, include=set(names))
        empty = [name for name in names if name not in self.geometry.ranges]
        if empty:
            raise ValueError(f"object {empty[0]!r} has no vertices to bake")
        self._cancel = False
        self._print_progress = print_progress
        self._printed = -1
        self.done = 0
        self.total = sum(hi - lo for lo, hi in (self.geometry.ranges[n] for n in names))
        if mode in ("INTERREFLECTED", "AUTO"):
            self.total = len(self.geometry.points)  # a guess for AUTO until the choices are made
        self.results = None
        self.error = None
        self.started = None
        self.seconds = 0.0

    def cancel(self) -> None:
        self._cancel = True

    def _progress(self, done, total):
        self.done = self._base + done
        if self._print_progress:
            tenth = int(10 * self.done / max(1, self.total))
            if tenth > self._printed:
                self._printed = tenth
                print(self.status_line(), flush=True)
        return self._cancel

    def status_line(self) -> str:
        """``'PRT bake: 45%, about 12 s left (Esc to cancel)'``."""
        fraction = self.done / max(1, self.total)
        if not self.started or fraction <= 0:
            return "PRT bake: starting (Esc to cancel)"
        elapsed = time.perf_counter() - self.started
        left = elapsed * (1 - fraction) / fraction
        return f"PRT bake: {100 * fraction:.0f}%, about {left:.0f} s left (Esc to cancel)"

    def _plan(self, tracer) -> list:
        """Groups to compute: ``(mode, names, samples, bounces, reasons by name)``."""
        ranges = self.geometry.ranges
        if not self.needs_choice:
            groups = [(self.mode, [name], self.samples or 0, self.bounces) for name in self.names]
            if self.mode == "INTERREFLECTED":
                groups = [(self.mode, list(self.names), self.samples, self.bounces)]
            return [(mode, names, samples, bounces, {}) for mode, names, samples, bounces in groups]
        from .prt_addon import auto

        decided = auto.choose(
            self.geometry.points,
            self.geometry.normals,
            self.geometry.triangles,
            self.geometry.albedo,
            ranges,
            self.names,
            self.coeffs,
            occluded=tracer.occluded,
            intersect=tracer.intersect,
            lmax=self.lmax,
            lmax_range=AUTO_LMAX_RANGE,
            target=self.target,
            mode=self.mode,
            samples=self.samples,
            threads=self.threads,
        )
        if self.lmax is None:
            self.lmax, self.lmax_reason = decided.lmax, decided.lmax_reason
        self.choices = decided.choices
        plan = []
        bounced = [name for name in self.names if self.choices[name].mode == "INTERREFLECTED"]
        for name in self.names:
            choice = self.choices[name]
            if choice.mode != "INTERREFLECTED":
                plan.append((choice.mode, [name], choice.samples, 0, {name: choice.reasons}))
        if bounced:
            samples = max(self.choices[name].samples for name in bounced)
            for name in bounced:  # interreflection is one bake of all of them, at the largest count
                if self.choices[name].samples < samples:
                    self.choices[name].reasons["samples"] += (
                        f"; baked with {samples}, the count another interreflected object needs"
                    )
            bounces = self.bounces  # None: automatic
            if bounces is not None:
                for name in bounced:
                    self.choices[name].reasons["bounces"] = f"set by the user: {bounces}"
            plan.append(
                (
                    "INTERREFLECTED",
                    bounced,
                    samples,
                    bounces,
                    {name: self.choices[name].reasons for name in bounced},
                )
            )
        return plan

    def _bounce_sources(self, bounced, tracer):
        """The geometry and tracer interreflection gathers from: coarse occluders near an
        interreflected object split (``refine``, prt_addon/refine.py) so that their triangles
        are at most :data:`REFINE_RATIO` times the object's, or named in a warning."""
        from .prt_addon import auto, refine

        geometry = self.geometry
        pairs = auto.coarse_bounce_sources(geometry.points, geometry.triangles, geometry.ranges, bounced)
        if not pairs:
            return geometry, tracer
        if self.refine is False:
            for pair in pairs:
                self.warnings.append(
                    f"{pair['source']}: its triangles near {pair['receiver']} are"
                    f" {pair['source_edge'] / pair['receiver_edge']:.0f} times larger than {pair['receiver']}'s"
                    f" (longest edges {pair['source_edge']:.3g} against {pair['receiver_edge']:.3g}); the light it"
                    " reflects is interpolated from its vertices, so subdivide it for accurate bounces"
                )
            return geometry, tracer
        splits_by_source: dict = {}
        for pair in pairs:
            n = math.ceil(pair["source_edge"] / (REFINE_RATIO * pair["receiver_edge"]))
            splits_by_source[pair["source"]] = max(
                splits_by_source.get(pair["source"], 1), min(MAX_SPLITS, n)
            )
        splits = np.ones(len(geometry.triangles), dtype=np.int64)
        first = geometry.triangles[:, 0]
        for source, n in splits_by_source.items():
            lo, hi = geometry.ranges[source]
            splits[(first >= lo) & (first < hi)] = n
        points, normals, triangles, albedo = refine.subdivide(
            geometry.points, geometry.normals, geometry.triangles, geometry.albedo, splits
        )
        refined = dataclasses.replace(
            geometry, points=points, normals=normals, triangles=triangles, albedo=albedo
        )
        refined_tracer = make_tracer(refined, self.backend)
        effect_text = ""
        if self.refine == "AUTO":  # split only where it changes the lit result at the target
            pilot_start = time.perf_counter()
            receivers = sorted({pair["receiver"] for pair in pairs})
            effect = auto.refinement_effect(
                (geometry.points, geometry.normals, geometry.triangles, geometry.albedo),
                (points, normals, triangles, albedo),
                geometry.ranges,
                receivers,
                self.coeffs,
                coarse_intersect=tracer.intersect,
                fine_intersect=refined_tracer.intersect,
                threads=self.threads,
            )
            self.pilot_seconds += time.perf_counter() - pilot_start
            worst = max(effect, key=effect.get)
            if effect[worst] < 0.25 * self.target:
                self.notes.append(
                    f"bounce sources not split: splitting {', '.join(splits_by_source)} changes the lighting of"
                    f" {worst} by {100 * effect[worst]:.2f}% (under {100 * 0.25 * self.target:.2f}%, a quarter of"
                    " the target)"
                )
                return geometry, tracer
            effect_text = f"; it changes the lighting of {worst} by {100 * effect[worst]:.1f}%"
        for source, n in splits_by_source.items():
            pair = next(p for p in pairs if p["source"] == source)
            self.notes.append(
                f"{source}: split {n} x {n} for the bounces (its triangles near {pair['receiver']} are"
                f" {pair['source_edge'] / pair['receiver_edge']:.0f} times larger than {pair['receiver']}'s;"
                f" bounced light is interpolated from the vertices it hits{effect_text})"
            )
        return refined, refined_tracer

    def run(self) -> None:
        """The expensive part (engine only; safe in a worker thread). Sets ``results`` or ``error``."""
        self.started = time.perf_counter()
        try:
            tracer = make_tracer(self.geometry, self.backend) if self.mode != "UNSHADOWED" else None
            pilot_start = time.perf_counter()
            plan = self._plan(tracer)
            self.pilot_seconds = time.perf_counter() - pilot_start if self.choices else 0.0
            ranges = self.geometry.ranges
            bounced = [name for mode, names, *_ in plan if mode == "INTERREFLECTED" for name in names]
            bounce_geometry, bounce_tracer = self._bounce_sources(bounced, tracer)
            size = {
                "INTERREFLECTED": lambda names: len(bounce_geometry.points),
                "SHADOWED": lambda names: sum(ranges[n][1] - ranges[n][0] for n in names),
                "UNSHADOWED": lambda names: 0,
            }
            self.total = max(1, sum(size[mode](names) for mode, names, *_ in plan))
            results = []
            self._base = 0
            for mode, names, samples, bounces, reasons in plan:
                bouncing = mode == "INTERREFLECTED"
                batch = compute(
                    bounce_geometry if bouncing else self.geometry,
                    names,
                    mode=mode,
                    lmax=self.lmax,
                    samples=samples,
                    bounces=bounces,
                    tracer=bounce_tracer if bouncing else tracer,
                    threads=self.threads,
                    progress=self._progress,
                    bounce_threshold=0.5 * self.target if self.choices else 0.01,
                )
                for result in batch:
                    result.reasons = reasons.get(result.name, {})
                results += batch
                self._base += size[mode](names)
            self.results = results
        except KeyboardInterrupt:
            self.error = "cancelled"
        except Exception as exc:  # reported to the user by finish()
            self.error = f"{type(exc).__name__}: {exc}"
        self.seconds = time.perf_counter() - self.started

    def finish(self, context) -> dict:
        """Write the results (main thread) and return the report; raises on cancel or error."""
        import bpy

        if self.error == "cancelled":
            raise KeyboardInterrupt("bake cancelled; nothing was changed")
        if self.error is not None:
            raise RuntimeError(f"bake failed, nothing was changed: {self.error}")
        report_objects = {}
        for result in self.results:
            obj = bpy.data.objects[result.name]
            storage = store(
                obj,
                self.depsgraph,
                result,
                backend=self.backend,
                geometry=self.geometry,
                lmax_reason=self.lmax_reason,
            )
            report_objects[result.name] = {
                "mode": result.mode,
                "lmax": result.lmax,
                "samples": result.samples,
                "bounces": result.bounces,
                "bounce_energy": [round(e, 6) for e in result.bounce_energy],
                "vertices": len(result.transfer),
                "storage": storage,
                "rays": result.rays,
                "lmax_reason": self.lmax_reason,
                "reasons": dict(result.reasons),
                "measures": dict(self.choices[result.name].measures) if self.choices else {},
            }
        rays = sum(r.rays for r in self.results)
        return {
            "objects": report_objects,
            "mode": self.mode,
            "lmax": self.lmax,
            "lmax_reason": self.lmax_reason,
            "samples": self.samples if self.samples is not None else "AUTO",
            "target": self.target,
            "backend": self.backend,
            "time_s": round(self.seconds, 4),
            "pilot_s": round(self.pilot_seconds, 4),
            "rays": rays,
            "rays_per_second": rays / self.seconds if self.seconds > 0 and rays else 0.0,
            "warnings": list(self.geometry.warnings) + self.warnings,
            "notes": list(self.notes),
        }


def vertex_albedo(obj, mesh) -> np.ndarray:
    """Per-vertex albedo ``(V, 3)``: the mean of the albedos of the faces around each vertex."""
    warnings: list = []
    mesh.calc_loop_triangles()
    n_tris = len(mesh.loop_triangles)
    tris = np.empty(n_tris * 3, dtype=np.int64)
    mesh.loop_triangles.foreach_get("vertices", tris)
    mats = np.empty(n_tris, dtype=np.int64)
    mesh.loop_triangles.foreach_get("material_index", mats)
    slots = obj.material_slots
    palette = np.array([material_albedo(slot.material, warnings) for slot in slots] or [DEFAULT_ALBEDO])
    per_tri = palette[np.clip(mats, 0, len(palette) - 1)]
    total = np.zeros((len(mesh.vertices), 3))
    count = np.zeros(len(mesh.vertices))
    corners = tris.reshape(-1, 3)
    for k in range(3):
        np.add.at(total, corners[:, k], per_tri)
        np.add.at(count, corners[:, k], 1.0)
    loose = count == 0
    total[loose] = palette[0]
    count[loose] = 1.0
    return total / count[:, None]


def transfer_bytes(obj) -> int:
    """Bytes the object's transfer takes in the .blend (its FLOAT4X4 attributes); 0 if not baked."""
    settings = obj.prt
    if not settings.is_baked:
        return 0
    mesh = settings.transfer_mesh if settings.baked_storage == "COMPANION" else obj.data
    if mesh is None:
        return 0
    names = _attribute_names(sh.n_coeffs(settings.baked_lmax), settings.baked_colored)
    return len(mesh.vertices) * ATTRIBUTE_FLOATS * 4 * len(names)
