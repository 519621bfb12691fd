"""What a bake of an object was, and when it stops being valid: the bake record and the
staleness rules, as data and pure functions.

A :class:`Record` says what the last bake of an object did: the method, its settings and
reasons, the codec and its version, the block names, the fingerprints that make a bake stale,
and the record's own schema version (:data:`SCHEMA`). :func:`make` writes one from a bake's
outcome, :func:`report` the bake's report; :func:`status` compares a record with the scene as
it is now. The bridge stores records as JSON (``Object.prt.bake_record``) and adds only where
the blocks live (:attr:`Record.storage`, :attr:`Record.split`).

Records of schema 1 (the first release: separate ``baked_*`` properties) are upgraded by
:func:`legacy`.
"""

from __future__ import annotations

import dataclasses
import json
import os

import numpy as np

from . import frames, methods
from .codecs import sh_vector
from .reasons import Reason, from_dicts, texts, to_dicts

__all__ = ["SCHEMA", "Record", "legacy", "stored_fields", "make", "report", "summary", "moved", "status"]

#: Version of the bake record layout. 1: the first release's ``baked_*`` properties; 2: JSON.
SCHEMA = 2


@dataclasses.dataclass
class Record:
    """What the last bake of an object did (see the module docstring)."""

    method: str
    lmax: int
    samples: int
    bounces: int
    backend: str
    storage: str  # 'MESH', 'COMPANION' (or 'SIDECAR' for a farm task's file)
    codec: str
    codec_version: int
    codec_meta: dict
    blocks: list  # [name, kind] per attribute
    vertices: int
    tables: dict = dataclasses.field(default_factory=dict)  # name -> [shape, dtype]
    geometry_hash: str = ""
    scene_hash: str = ""
    #: the baked object's surface inputs beyond albedo, for methods that read them ('' otherwise)
    surface_hash: str = ""
    lmax_reason: list = dataclasses.field(default_factory=list)  # of Reason dicts
    reasons: dict = dataclasses.field(default_factory=dict)  # topic -> list of Reason dicts
    options: dict = dataclasses.field(default_factory=dict)  # the method's own options
    #: the object's world matrix at the bake (16 floats, row-major; [] in older records)
    frame: list = dataclasses.field(default_factory=list)
    #: its geometry in its own frame (a rigid move keeps it)
    local_hash: str = ""
    #: no other object's geometry reached it at the bake: it may move without a re-bake
    lone: bool = False
    #: every render-enabled object's world-space fingerprint at the bake (name -> hash)
    occluder_hashes: dict = dataclasses.field(default_factory=dict)
    #: the other objects the reach test's rays hit at the bake (prt_addon.frames.others_in_reach)
    reached: list = dataclasses.field(default_factory=list)
    #: baked at split sites (flat shading, sharp edges, custom normals)
    split: bool = False
    #: the adaptive detail it was given (vertices added, rounds, why it stopped, limits), or {}
    detail: dict = dataclasses.field(default_factory=dict)
    #: the light of the scene's emitters at its vertices is stored with it (``prt_emitted``)
    emitted: bool = False
    schema: int = SCHEMA

    @property
    def bake_matrix(self):
        """The world matrix at the bake as a (4, 4) array, or None for an older record."""
        return np.asarray(self.frame, dtype=np.float64).reshape(4, 4) if len(self.frame) == 16 else None

    @property
    def channels(self) -> int:
        return int(self.codec_meta.get("channels", 1))

    def reason_text(self, topic: str | None = None) -> list[str]:
        """Each reason as its own line (``topic`` None: the lmax reason)."""
        items = self.lmax_reason if topic is None else self.reasons.get(topic, [])
        return [reason.text() for reason in from_dicts({"x": items})["x"]]

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str, where: str) -> Record:
        data = json.loads(text)
        schema = int(data.get("schema", 0))
        if schema > SCHEMA:
            raise ValueError(
                f"{where}: its bake was made by a newer add-on (record schema {schema}); bake again"
            )
        fields = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in fields})


def legacy(props: dict) -> Record | None:
    """A schema-1 record (the first release's separate ``baked_*`` properties, given as a dict
    of their values) upgraded in memory; None without a stored method."""
    mode = props.get("baked_mode")
    if not mode:
        return None
    lmax = int(props.get("baked_lmax", 0))
    channels = 3 if props.get("baked_colored") else 1
    n = (lmax + 1) ** 2
    text = props.get("bake_reasons", "")
    return Record(
        method=str(mode),
        lmax=lmax,
        samples=int(props.get("baked_samples", 0)),
        bounces=int(props.get("baked_bounces", 0)),
        backend=str(props.get("baked_backend", "")),
        storage=str(props.get("baked_storage", "MESH")),
        codec=sh_vector.NAME,  # the first release stored SH vectors only
        codec_version=1,
        codec_meta={"n_coeffs": n, "channels": channels},
        blocks=[[name, "FLOAT4X4"] for name in sh_vector.block_names(n, channels)],
        vertices=-1,
        geometry_hash=str(props.get("geometry_hash", "")),
        scene_hash=str(props.get("scene_hash", "")),
        schema=1,
        lmax_reason=[Reason("legacy", {"text": props.get("lmax_reason", "")}).to_dict()],
        reasons={"record": [Reason("legacy", {"text": text}).to_dict()]} if text else {},
    )


def stored_fields(encoded) -> dict:
    """The record's fields that describe the stored blocks of ``encoded`` (a
    :class:`prt_addon.codecs.Encoded`): codec, version, meta, block names and kinds, vertex
    count, table shapes and dtypes."""
    return {
        "codec": encoded.codec,
        "codec_version": encoded.version,
        "codec_meta": dict(encoded.meta),
        "blocks": [[b.name, b.kind] for b in encoded.blocks],
        "vertices": encoded.n_vertices,
        "tables": {table: [list(t.shape), np.asarray(t).dtype.str] for table, t in encoded.tables.items()},
    }


def _reasons(outcome, name: str) -> dict:
    """``{topic: [Reason]}`` of one object: the plan's and its method's own."""
    group = next(g for g in outcome.plan.groups if name in g.names)
    return {**group.reasons.get(name, {}), **outcome.results[name].reasons}


def _options(outcome, name: str) -> dict:
    result = outcome.results[name]
    if result.options is not None:
        return dict(result.options)
    return dict(next(g for g in outcome.plan.groups if name in g.names).settings.options)


def make(outcome, scene, name: str, *, backend: str) -> Record:
    """The record of one baked object (``storage`` and ``split`` are the bridge's to set)."""
    result, encoded = outcome.results[name], outcome.encoded[name]
    method = methods.get(result.method)
    surface = sorted(set(method.inputs) & set(scene.surface) - {"albedo"})
    reached = outcome.reached.get(name)  # None: not tested (it may not move)
    return Record(
        method=result.method,
        lmax=result.lmax,
        samples=result.samples,
        bounces=result.bounces,
        backend=backend,
        storage="",
        **stored_fields(encoded),
        geometry_hash=scene.object_fingerprint(name),
        scene_hash=scene.fingerprint,
        surface_hash=scene.object_surface_fingerprint(name) if surface else "",
        lmax_reason=[r.to_dict() for r in outcome.plan.lmax_reason],
        reasons=to_dicts(_reasons(outcome, name)),
        options=_options(outcome, name),
        frame=[float(x) for x in scene.frames[name].ravel()] if name in scene.frames else [],
        local_hash=scene.local_hashes.get(name, ""),
        lone=reached is not None and not reached,
        occluder_hashes=dict(scene.object_hashes),
        reached=list(reached or []),
        detail=_detail(outcome.refinements.get(name)),
        emitted=name in outcome.emitted,
    )


def _detail(refinement) -> dict:
    if refinement is None:
        return {}
    return {
        "original": int(refinement.original),
        "added": int(refinement.added),
        "rounds": int(refinement.rounds),
        "stopped": refinement.stopped,
        "error": float(refinement.error),
        "worst": float(refinement.worst),
        "budget": int(refinement.limits.budget),
        "min_edge": float(refinement.limits.min_edge),
    }


def report(outcome, request, *, backend: str, stored: dict, warnings: list) -> dict:
    """The bake report: per object what was baked and why, and the bake's totals.

    ``stored``: name -> where each stored object's blocks went; objects not in it were not
    stored (``warnings`` says why).
    """
    lmax_reason = texts(outcome.plan.lmax_reason)
    objects = {}
    for name, where in stored.items():
        result = outcome.results[name]
        choice = outcome.plan.choices.get(name) if outcome.plan.choices else None
        objects[name] = {
            "method": result.method,
            "lmax": result.lmax,
            "samples": result.samples,
            "bounces": result.bounces,
            "bounce_energy": [round(e, 6) for e in result.bounce_energy],
            "vertices": outcome.encoded[name].n_vertices,
            "storage": where,
            "rays": result.rays,
            "bytes": outcome.encoded[name].nbytes,
            "lmax_reason": lmax_reason,
            "reasons": {topic: texts(items) for topic, items in _reasons(outcome, name).items()},
            "measures": dict(choice.measures) if choice else {},
            "detail": _detail(outcome.refinements.get(name)),
            "emitted": name in outcome.emitted,
        }
    rays = sum(r.rays for r in outcome.results.values())
    return {
        "objects": objects,
        "method": request.method,
        "lmax": outcome.plan.lmax,
        "lmax_reason": lmax_reason,
        "samples": request.samples if request.samples is not None else "AUTO",
        "target": request.target,
        "backend": backend,
        "threads": request.threads or os.cpu_count() or 1,
        "time_s": round(outcome.seconds, 4),
        "pilot_s": round(outcome.pilot_seconds, 4),
        "rays": rays,
        "rays_per_second": rays / outcome.seconds if outcome.seconds > 0 and rays else 0.0,
        "warnings": list(warnings)
        + [w.text() for w in outcome.warnings]
        + [w.text() for r in outcome.results.values() for w in r.warnings],
        "notes": [n.text() for n in outcome.notes],
    }


# -- staleness ------------------------------------------------------------------------------


def summary(record: Record) -> str:
    """A few words on a bake, from its method (``'shadowed, 9 SH bands, 1024 rays'``)."""
    try:
        method = methods.get(record.method)
    except KeyError:
        return f"{record.method.lower()} (unknown method)"
    return method.summary(dataclasses.asdict(record))


def moved(record: Record, matrix) -> bool:
    """Whether an object's world matrix differs from the one it was baked at."""
    baked = record.bake_matrix
    if baked is None:
        return False
    m = np.asarray(matrix, dtype=np.float64)
    return not np.allclose(m, baked, rtol=0.0, atol=1e-7 * max(1.0, float(np.abs(baked).max())))


def _near(scene, name) -> list[str]:
    """Other objects whose bounds come within one object diagonal of ``name``'s."""
    lo, hi = scene.ranges[name]
    points = scene.points[lo:hi]
    low, high = points.min(axis=0), points.max(axis=0)
    pad = float(np.linalg.norm(high - low))
    low, high = low - pad, high + pad
    near = []
    for other, (a, b) in scene.ranges.items():
        if other == name or b <= a:
            continue
        others = scene.points[a:b]
        if (others.min(axis=0) <= high).all() and (others.max(axis=0) >= low).all():
            near.append(other)
    return near


def _occluder_change(record: Record, scene, name: str, candidates=None) -> str | None:
    """The first other object added, removed or changed since the bake, in words (or None)."""
    before, now = record.occluder_hashes, scene.object_hashes
    names = sorted((set(before) | set(now)) - {name}) if candidates is None else sorted(candidates)
    for other in names:
        if other not in before and other in now:
            return f"{other} was added near it"
        if other in before and other not in now:
            return f"{other} was removed or hidden"
        if before.get(other) != now.get(other):
            return f"{other} changed (moved, edited or its material)"
    return None


def status(record: Record | None, scene, name: str) -> tuple[str, str]:
    """``('NOT_BAKED' | 'BAKED' | 'STALE', reason)`` of object ``name``'s bake against the
    scene as it is now (:class:`prt_addon.scene.SceneArrays`, gathered as the bake gathered it)."""
    if record is None:
        return "NOT_BAKED", "not baked"
    if name not in scene.ranges:
        return "STALE", "the object is hidden or has no geometry"
    method = methods.get(record.method) if record.method in methods.names() else None
    if record.local_hash and record.occluder_hashes:  # a record that knows its frame
        stale = _frame_status(record, method, scene, name)
        if stale is not None:
            return "STALE", stale
    else:
        if scene.object_fingerprint(name) != record.geometry_hash:
            return "STALE", "the object's geometry or transform changed"
        if (method is None or method.rays is not None) and scene.fingerprint != record.scene_hash:
            return "STALE", "the occluders (other objects, their materials or transforms) changed"
    if record.surface_hash and scene.object_surface_fingerprint(name) != record.surface_hash:
        return "STALE", "its materials' specular inputs (Metallic, Roughness, IOR, Specular) changed"
    return "BAKED", summary(record) + (", moved with its bake" if moved(record, scene.frames[name]) else "")


def _frame_status(record: Record, method, scene, name: str) -> str | None:
    """Why a record with its frame is stale, or None: its own mesh changed; it moved although
    other objects shadow or light it; a method that turns about Z only was tilted; an occluder
    changed."""
    if scene.local_hashes.get(name) != record.local_hash:
        return "its mesh changed since the bake (edited, modifiers or deformation)"
    lone = record.lone or (method is not None and method.rays is None)
    has_moved = moved(record, scene.frames[name])
    if has_moved and not lone:
        which = ", ".join(record.reached[:3]) + (" and others" if len(record.reached) > 3 else "")
        return f"it moved relative to the objects that shadow or light it ({which})"
    if has_moved and method is not None and method.rotation == "Z":
        if frames.z_angle(frames.relative_rotation(record.bake_matrix, scene.frames[name])) is None:
            return f"it was tilted: its {method.label} bake turns with it about Z only; bake it again"
    if method is not None and method.rays is None:
        return None  # no rays: nothing else reaches its transfer
    near = _near(scene, name)
    if lone and has_moved and near:
        return f"it moved near {near[0]}, which may shadow it now"
    # what can change its light: the objects that reached it, and any object near it now
    return _occluder_change(record, scene, name, candidates=set(near) | set(record.reached) - {"instances"})
