"""Farm bakes: one task's transfer in a sidecar file, and the merge that stores sidecars.

A render-farm task opens the big .blend in background Blender and bakes a few named objects;
every render-enabled mesh still occludes (the whole scene, as in any bake). Instead of writing
the objects' meshes it writes a *sidecar*: one ``.npz`` file (numpy's zip of arrays, no pickle)
holding, per object, the encoded blocks and tables of its method's codec, the bake record that
:func:`bridge.storage.write` would store, and the geometry fingerprint the record carries.
Written to a temporary name and renamed, so a killed task leaves no half file.

:func:`merge` stores the sidecars into the open file. It first reads and checks all of them:
an object that is missing, has other vertices, or whose geometry fingerprint no longer matches
(moved, edited, other modifiers since the task ran) is refused with a ``ValueError`` naming the
object and the file, as is an object two sidecars both baked; then, and only then, it writes.
So a refused merge leaves the file as it was.

Layout (format version :data:`VERSION`): ``manifest`` is a uint8 array of UTF-8 JSON
``{"format": "prt-sidecar", "version", "blend", "scene_hash", "objects": {name: {"record",
"codec", "codec_version", "meta", "blocks": [[name, kind], ...], "tables": [...],
"vertices", "refined", "emitted"}}, "report"}``; the arrays are ``o<i>.b<j>`` (object i's
block j, in the listed order), ``o<i>.t.<table name>``, for an object the bake refined
(``"refined"``: its vertex count before, else null) ``o<i>.r.<field>`` (the
:class:`prt_addon.adaptive.Refinement`'s arrays, from which the merge builds its companion),
and where ``"emitted"`` ``o<i>.e`` (the light of the scene's emitters at its vertices).
"""

from __future__ import annotations

import dataclasses
import json
import os

import bpy
import numpy as np

from ..prt_addon import adaptive, codecs, records
from ..prt_addon.records import Record
from . import base_color_bake, storage
from . import scene as bridge_scene
from .job import detail_of

__all__ = ["VERSION", "Sink", "check_folder", "finish", "write", "read", "merge"]

FORMAT = "prt-sidecar"
#: 3: objects the bake refined carry their refinement, and objects the scene's emitters light
#: their emitted light; 2: each object's record is the whole bake
#: record (storage fields included); 1 held only the fields that are not about storage, which are
#: filled from the blocks when it is read.
VERSION = 3
#: The arrays of a refinement a sidecar keeps.
REFINEMENT_ARRAYS = ("sources", "weights", "triangles", "triangle_source", "corner_weights")


class Sink:
    """Collects what :meth:`bridge.job.BakeJob.finish` would store, per object."""

    def __init__(self):
        self.objects: dict[str, tuple] = {}  # name -> (Encoded, Record, Refinement, emitted light)

    def __call__(self, name, encoded, record, detail=None, emitted=None) -> str:
        self.objects[name] = (encoded, record, None if detail is None else detail.refinement, emitted)
        return "SIDECAR"


def check_folder(path: str) -> str:
    """The absolute path of a sidecar to write, its folder made if needed (farm tasks write into
    a fresh ``//prt/``); ``ValueError`` when the folder cannot be made."""
    absolute = os.path.abspath(bpy.path.abspath(path))
    folder = os.path.dirname(absolute)
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError as exc:
        raise ValueError(
            f"sidecar {path!r}: cannot make the folder {folder!r}: {exc.strerror or exc}"
        ) from None
    return absolute


def finish(job, context, path: str) -> dict:
    """A run :class:`bridge.job.BakeJob`'s results into the sidecar ``path`` instead of the
    meshes; the job's report with ``sidecar`` (the absolute path)."""
    sink = Sink()
    report = job.finish(context, sink)
    report["sidecar"] = write(path, sink, scene_hash=job.scene.fingerprint, report=report)
    return report


def write(path: str, sink: Sink, *, scene_hash: str, report: dict) -> str:
    """Write the collected objects to ``path`` (atomically); returns the absolute path."""
    path = check_folder(path)
    arrays, objects = {}, {}
    for i, (name, (encoded, record, refinement, emitted)) in enumerate(sink.objects.items()):
        for j, block in enumerate(encoded.blocks):
            arrays[f"o{i}.b{j}"] = block.data  # a view is written as it is (np.save copies by chunks)
        for table, values in encoded.tables.items():
            arrays[f"o{i}.t.{table}"] = np.asarray(values)
        if refinement is not None:
            for field in REFINEMENT_ARRAYS:
                arrays[f"o{i}.r.{field}"] = np.asarray(getattr(refinement, field))
        if emitted is not None:
            arrays[f"o{i}.e"] = np.asarray(emitted, dtype=np.float32)
        objects[name] = {
            "index": i,
            "record": dataclasses.asdict(record),
            "codec": encoded.codec,
            "codec_version": encoded.version,
            "meta": encoded.meta,
            "blocks": [[b.name, b.kind] for b in encoded.blocks],
            "tables": list(encoded.tables),
            "vertices": encoded.n_vertices,
            "refined": None if refinement is None else int(refinement.original),
            "emitted": emitted is not None,
        }
    manifest = {
        "format": FORMAT,
        "version": VERSION,
        "blend": os.path.basename(bpy.data.filepath),
        "scene_hash": scene_hash,
        "objects": objects,
        "report": report,
    }
    arrays["manifest"] = np.frombuffer(json.dumps(manifest, default=_plain).encode(), dtype=np.uint8)
    partial = path + ".partial"
    with open(partial, "wb") as handle:
        np.savez(handle, **arrays)
    os.replace(partial, path)
    return path


def _plain(value):
    """JSON for numpy scalars and arrays in reports."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def _record(fields: dict, encoded: codecs.Encoded) -> Record:
    """A sidecar's record (format 1's held no storage fields: they are the encoded blocks')."""
    known = {f.name for f in dataclasses.fields(Record)}
    derived = {"storage": "", **records.stored_fields(encoded)}
    return Record(**{**derived, **{k: v for k, v in fields.items() if k in known}})


def _refinement(data, i: int, original: int, record: Record):
    """A sidecar object's :class:`prt_addon.adaptive.Refinement` (its limits and stop from the
    record's ``detail``)."""
    detail = record.detail
    arrays = {field: data[f"o{i}.r.{field}"] for field in REFINEMENT_ARRAYS}
    return adaptive.Refinement(
        **arrays,
        original=int(original),
        added=len(arrays["sources"]) - int(original),
        rounds=int(detail.get("rounds", 0)),
        error=float(detail.get("error", 0.0)),
        worst=float(detail.get("worst", 0.0)),
        stopped=str(detail.get("stopped", "")),
        limits=adaptive.Limits(int(detail.get("budget", 0)), float(detail.get("min_edge", 0.0))),
    )


def read(path: str) -> tuple[dict, dict[str, tuple]]:
    """The manifest and ``{name: (encoded, record, refinement or None, emitted or None)}`` of a sidecar;
    ``ValueError`` naming the file when it is not one, is damaged, or is of a newer format."""
    path = os.path.abspath(bpy.path.abspath(path))
    try:
        with np.load(path, allow_pickle=False) as data:
            manifest = json.loads(bytes(data["manifest"]).decode())
            if manifest.get("format") != FORMAT:
                raise ValueError("not a PRT sidecar")
            if int(manifest.get("version", 0)) > VERSION:
                raise ValueError(f"written by a newer add-on (format {manifest['version']})")
            objects = {}
            for name, entry in manifest["objects"].items():
                i = entry["index"]
                blocks = [
                    codecs.Block(block_name, kind, data[f"o{i}.b{j}"])
                    for j, (block_name, kind) in enumerate(entry["blocks"])
                ]
                tables = {table: data[f"o{i}.t.{table}"] for table in entry["tables"]}
                encoded = codecs.Encoded(
                    entry["codec"], entry["codec_version"], blocks, entry["meta"], tables
                )
                if encoded.n_vertices != entry["vertices"]:
                    raise ValueError(f"object {name!r}: its blocks have other row counts than listed")
                record = _record(entry["record"], encoded)
                original = entry.get("refined")
                refinement = None if original is None else _refinement(data, i, original, record)
                if refinement is not None and len(refinement.sources) != encoded.n_vertices:
                    raise ValueError(f"object {name!r}: its refinement has other vertices than its blocks")
                emitted = data[f"o{i}.e"] if entry.get("emitted") else None
                if emitted is not None and len(emitted) != encoded.n_vertices:
                    raise ValueError(f"object {name!r}: its emitted light has other vertices than its blocks")
                objects[name] = (encoded, record, refinement, emitted)
    except FileNotFoundError:
        raise ValueError(f"sidecar {path!r} does not exist") from None
    except (OSError, KeyError, ValueError, TypeError, json.JSONDecodeError) as exc:
        raise ValueError(f"sidecar {path!r} cannot be read: {exc}") from exc
    return manifest, objects


def merge(paths, context) -> dict:
    """Store every object of the sidecars ``paths`` into the open file (main thread).

    Returns ``{"objects": {name: storage}, "files": [...], "warnings": [...]}``. Raises
    ``ValueError`` naming the object and the file, with nothing changed, when a sidecar cannot be
    read, an object is missing or not a mesh, two sidecars hold the same object, or an object's
    geometry fingerprint differs from the one it was baked with.
    """
    paths = [os.path.abspath(bpy.path.abspath(p)) for p in paths]
    if not paths:
        raise ValueError("no sidecar files to merge")
    found, owner, scene_hashes = {}, {}, {}
    for path in paths:
        manifest, objects = read(path)
        scene_hashes[path] = manifest.get("scene_hash", "")
        for name, item in objects.items():
            if name in owner:
                raise ValueError(
                    f"object {name!r} is in two sidecars, {owner[name]!r} and {path!r}; merge one of them"
                )
            owner[name] = path
            found[name] = item
    for name, path in owner.items():
        obj = bpy.data.objects.get(name)
        if obj is None or obj.type != "MESH":
            raise ValueError(f"sidecar {path!r}: the file has no mesh object named {name!r}")
        if obj.mode == "EDIT":
            raise ValueError(f"sidecar {path!r}: object {name!r} is in Edit Mode; leave it to merge")
        if obj.library is not None or obj.data.library is not None:
            raise ValueError(
                f"sidecar {path!r}: object {name!r} is linked from another file; make it local to store its bake"
            )
    depsgraph = context.evaluated_depsgraph_get()
    scene = bridge_scene.gather(depsgraph, include=set(owner), split=True)  # as the tasks gathered it
    for name, path in owner.items():
        encoded, record, refinement, _emitted = found[name]
        if name not in scene.ranges:
            raise ValueError(f"sidecar {path!r}: object {name!r} has no vertices in this file")
        lo, hi = scene.ranges[name]
        baked = encoded.n_vertices if refinement is None else refinement.original
        if hi - lo != baked:
            raise ValueError(
                f"sidecar {path!r}: object {name!r} has {hi - lo} vertices here, {baked} in the"
                " task's bake; bake it again"
            )
        if scene.object_fingerprint(name) != record.geometry_hash:
            raise ValueError(
                f"sidecar {path!r}: object {name!r} has changed since the task baked it (its geometry"
                " fingerprint differs: moved, edited or other modifiers); bake it again"
            )
    warnings = sorted(
        {
            f"the scene's occluders differ from those of {os.path.basename(path)}'s task: its objects are stale"
            for path, scene_hash in scene_hashes.items()
            if scene_hash and scene_hash != scene.fingerprint
        }
    )
    # the task's file kept no Cycles bake of procedural Base Colors: made here first, before
    # anything is stored, and taken back if it fails
    made: list = []
    states = base_color_bake.snapshot(found)
    try:
        for name in found:
            note = base_color_bake.ensure(bpy.data.objects[name], made)
            if note:
                warnings.append(note)
    except BaseException:
        base_color_bake.restore(states, made)
        raise
    stored = {}
    for name, (encoded, record, refinement, emitted) in found.items():
        detail = None if refinement is None else detail_of(scene, name, refinement)
        stored[name] = storage.write(bpy.data.objects[name], depsgraph, encoded, record, detail, emitted)
    return {"objects": stored, "files": paths, "warnings": warnings}
