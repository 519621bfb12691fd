"""The evaluated scene as arrays (:class:`prt_addon.scene.SceneArrays`) and mesh arrays for
drawing. Main thread only; nothing here is kept between calls.

Occluders are every mesh object visible in the view layer and enabled for rendering (as Cycles
sees the scene), evaluated (modifiers, geometry nodes, instances), in world space, plus the
objects a bake names even when they are render-disabled.
"""

from __future__ import annotations

import numpy as np

from ..prt_addon.scene import SceneArrays, digest
from . import materials

__all__ = [
    "gather",
    "mesh_vertices",
    "world_normals",
    "mesh_arrays",
    "split_sites",
    "site_count",
    "triangle_loops",
    "preview_meshes",
    "PreviewMesh",
]


def mesh_vertices(mesh) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Object-space positions and vertex normals ``(V, 3)`` float64 and loop triangles
    ``(T, 3)`` int64 of a mesh (``calc_loop_triangles`` is done here)."""
    mesh.calc_loop_triangles()
    co = np.empty(len(mesh.vertices) * 3, dtype=np.float64)
    mesh.vertices.foreach_get("co", co)
    normals = np.empty(len(mesh.vertices) * 3, dtype=np.float64)
    mesh.vertex_normals.foreach_get("vector", normals)
    tris = np.empty(len(mesh.loop_triangles) * 3, dtype=np.int64)
    mesh.loop_triangles.foreach_get("vertices", tris)
    return co.reshape(-1, 3), normals.reshape(-1, 3), tris.reshape(-1, 3)


def mesh_arrays(obj_eval, warnings: list | None = None, *, split: bool = False, probe: bool = False):
    """Local-space vertices, vertex normals, triangles and per-triangle albedo and specular
    inputs of an evaluated object: ``(V, 3)``, ``(V, 3)`` float64, ``(T, 3)`` int64, ``(T, 3)``
    and ``(T, 7)`` float64 (:data:`materials.DEFAULT_SPECULAR` rows); ``loops``: each triangle's
    corners (``(T, 3)`` int64 mesh loops, in the triangles' corner order); ``plain``: None, or with
    ``split`` where its corner normals split (:func:`split_sites`) the unsplit ``(co, tris)``,
    while the arrays are the split sites' (a vertex per corner normal); ``splits``: whether the
    corner normals split (known with ``split`` or ``probe``), so that a status check of a bake
    made smooth sees the change."""
    mesh = obj_eval.to_mesh()
    try:
        co, normals, tris = mesh_vertices(mesh)
        albedo = materials.triangle_albedo(obj_eval, mesh, warnings)
        specular = materials.triangle_specular(obj_eval, mesh, warnings)
        emission = materials.triangle_emission(obj_eval, mesh, warnings)
        loops = triangle_loops(mesh)
        sites = split_sites(mesh, normals) if split or probe else None
        if sites is None or not split:  # probed: the caller only learns that it would split
            return co, normals, tris, albedo, specular, emission, loops, None, sites is not None
        site_vertex, site_normals, corner_site = sites
        site_tris = corner_site[loops]
        return co[site_vertex], site_normals, site_tris, albedo, specular, emission, loops, (co, tris), True
    finally:
        obj_eval.to_mesh_clear()


#: Corner normals further than this from their vertex's normal count as split (radians).
SPLIT_NORMAL_ANGLE = np.radians(1.0)
#: Corner normals closer than this (per component) are one site.
SITE_NORMAL_STEP = 1e-4


def triangle_loops(mesh) -> np.ndarray:
    """``(T, 3)`` int64 corners of the loop triangles (``calc_loop_triangles`` done)."""
    loops = np.empty(len(mesh.loop_triangles) * 3, dtype=np.int64)
    mesh.loop_triangles.foreach_get("loops", loops)
    return loops.reshape(-1, 3)


def vertex_normals(mesh) -> np.ndarray:
    """A mesh's vertex normals, ``(V, 3)`` float32 (what :func:`split_sites` compares with)."""
    normals = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
    mesh.vertex_normals.foreach_get("vector", normals)
    return normals.reshape(-1, 3)


def split_sites(mesh, normals: np.ndarray):
    """Where flat shading, sharp edges or custom normals give corners of a vertex normals of their
    own (any corner normal further than :data:`SPLIT_NORMAL_ANGLE` from its vertex's), the sites
    a bake computes transfer at: one per distinct (vertex, corner normal). Returns None for a
    smoothly shaded mesh, else ``site_vertex`` ``(S,)`` int64 (the vertex of each site),
    ``site_normals`` ``(S, 3)`` float64 unit and ``corner_site`` ``(L,)`` int64 (each corner's
    site). Deterministic: the same mesh gives the same sites in the same order."""
    if not len(mesh.loops):
        return None
    corner = np.empty(len(mesh.loops) * 3, dtype=np.float32)
    mesh.corner_normals.foreach_get("vector", corner)
    corner = corner.reshape(-1, 3)
    vertex = np.empty(len(mesh.loops), dtype=np.int32)
    mesh.loops.foreach_get("vertex_index", vertex)
    # The smooth test in float32 and in chunks of corners: no float64 copy per corner for the
    # common case of a smooth mesh (a million-vertex grid has four million corners).
    normals32 = np.asarray(normals, dtype=np.float32)
    limit = np.float32(np.cos(SPLIT_NORMAL_ANGLE))
    step = 1 << 20
    if not any(
        np.any(np.einsum("ij,ij->i", corner[lo : lo + step], normals32[vertex[lo : lo + step]]) < limit)
        for lo in range(0, len(vertex), step)
    ):
        return None
    corner = corner.astype(np.float64)
    keys = np.column_stack([vertex.astype(np.float64), np.round(corner / SITE_NORMAL_STEP)])
    unique, first, corner_site = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    corner_site = corner_site.reshape(-1)
    totals = np.zeros((len(unique), 3))
    np.add.at(totals, corner_site, corner)
    lengths = np.linalg.norm(totals, axis=1, keepdims=True)
    site_normals = np.where(lengths > 0, totals / np.where(lengths > 0, lengths, 1.0), corner[first])
    return unique[:, 0].astype(np.int64), site_normals, corner_site


def site_count(obj_eval) -> int:
    """How many transfer rows a bake of this evaluated object stores (its vertices, or its
    split sites: :func:`split_sites`)."""
    mesh = obj_eval.to_mesh()
    try:
        normals = vertex_normals(mesh)  # no positions or triangles: only the count is needed
        sites = split_sites(mesh, normals)
        return len(normals) if sites is None else len(sites[0])
    finally:
        obj_eval.to_mesh_clear()


def world_normals(normals: np.ndarray, m: np.ndarray) -> np.ndarray:
    """Object-space normals ``(V, 3)`` through a 4x4 object-to-world matrix, unit (or zero)."""
    linear = m[:3, :3]
    normal_matrix = np.linalg.inv(linear).T if abs(np.linalg.det(linear)) > 1e-300 else np.zeros((3, 3))
    wn = normals @ normal_matrix.T
    lengths = np.linalg.norm(wn, axis=1, keepdims=True)
    return np.where(lengths > 0, wn / np.where(lengths > 0, lengths, 1.0), 0.0)


def _instances(depsgraph, include: set, split: set, probe: set, warnings: list):
    """Per drawn mesh instance: world points, normals, triangles (local indexing), albedo, the
    original object's name, whether it is an instance and whether it renders."""
    cache: dict = {}
    for inst in depsgraph.object_instances:
        obj = inst.object
        if obj.type != "MESH" or not inst.show_self:
            continue
        original = obj.original
        if original.hide_render and original.name not in include:
            continue
        own = (split is True or original.name in split) and not inst.is_instance
        key = (obj.name, own)
        if key not in cache:
            # The objects a bake names are split at their corner normals; the others need none.
            cache[key] = mesh_arrays(
                obj, warnings, split=own, probe=original.name in probe and not inst.is_instance
            )
        co, normals, tris, albedo, specular, emission, loops, plain, splits = cache[key]
        would_split = splits and plain is None  # probed, not split: marked in its fingerprint
        if len(co) == 0:
            continue
        m = np.array(inst.matrix_world, dtype=np.float64)
        world = co @ m[:3, :3].T + m[:3, 3]
        plain_world, plain_tris = (
            (world, tris) if plain is None else (plain[0] @ m[:3, :3].T + m[:3, 3], plain[1])
        )
        if np.linalg.det(m[:3, :3]) < 0:  # a mirroring transform flips the winding
            tris = tris[:, [0, 2, 1]]
            loops = loops[:, [0, 2, 1]]
            plain_tris = plain_tris[:, [0, 2, 1]]
        if inst.is_instance:
            loops = np.full_like(loops, -1)
        yield (
            world,
            world_normals(normals, m),
            tris,
            albedo,
            specular,
            original.name,
            inst.is_instance,
            not original.hide_render,
            m,
            (co, normals, np.ones(1)) if would_split else (co, normals),
            # what fingerprints hash: the same split or not (an emitter's emission too)
            (plain_world, plain_tris, albedo, *((emission,) if emission.any() else ())),
            loops,
            emission,
        )


def gather(
    depsgraph, *, include: set | None = None, split: set | None = None, probe: set | None = None
) -> SceneArrays:
    """Every visible, render-enabled mesh (plus the objects in ``include``) in world space; the
    objects in ``split`` (``include`` when None; True: every mesh, as a bake gathers them) at
    their split sites where their corner normals split (:func:`split_sites`); for those in ``probe``
    (``include`` when None) whether they would split goes into their local fingerprint."""
    include = include or set()
    split = include if split is None else split
    probe = include if probe is None else probe
    warnings: list = []
    parts, ranges, count = [], {}, 0
    frames, local_hashes, per_object = {}, {}, {}
    for (
        world,
        normals,
        tris,
        albedo,
        specular,
        name,
        is_instance,
        renders,
        m,
        local,
        hashed,
        loops,
        emission,
    ) in _instances(depsgraph, include, split, probe, warnings):
        if not is_instance:
            ranges[name] = (count, count + len(world))
            frames[name] = m
            local_hashes[name] = digest(*local)
        if renders:
            per_object.setdefault(name, []).append(hashed)
        parts.append((world, normals, tris + count, albedo, renders, tris, specular, hashed, loops, emission))
        count += len(world)
    object_hashes = {
        name: digest(*(a for part in group for a in part)) for name, group in sorted(per_object.items())
    }
    if parts:
        points, normals, triangles, albedo = (np.concatenate([p[i] for p in parts]) for i in range(4))
        specular = np.concatenate([p[6] for p in parts])
        loops = np.concatenate([p[8] for p in parts])
        emission = np.concatenate([p[9] for p in parts])
    else:
        points, normals = np.zeros((0, 3)), np.zeros((0, 3))
        triangles, albedo = np.zeros((0, 3), dtype=np.int64), np.zeros((0, 3))
        specular = np.zeros((0, len(materials.DEFAULT_SPECULAR)))
        loops = np.zeros((0, 3), dtype=np.int64)
        emission = np.zeros((0, 3))
    bad = ~np.isfinite(points).all(axis=1)
    if bad.any():
        warnings.append(f"{int(bad.sum())} vertices with NaN or infinite coordinates are ignored")
        points = np.where(bad[:, None], 0.0, points)
    # Degenerate triangles never occlude; drop them from the tracer (Embree ignores them anyway).
    if len(triangles):
        a, b, c = (points[triangles[:, i]] for i in range(3))
        keep = (np.linalg.norm(np.cross(b - a, c - a), axis=1) > 0) & ~bad[triangles].any(axis=1)
        triangles, albedo, specular, loops = triangles[keep], albedo[keep], specular[keep], loops[keep]
        emission = emission[keep]
    # The fingerprint covers the render-enabled occluders only, so it does not depend on which
    # render-disabled objects a particular bake or status check includes.
    stable = [p for p in parts if p[4]]
    fingerprint = digest(
        *(np.concatenate([p[7][i] for p in stable]) if stable else np.zeros((0, 3)) for i in range(3))
    )
    return SceneArrays(
        points=points,
        normals=normals,
        triangles=triangles,
        surface={
            "albedo": albedo,
            "specular": specular,
            **({"emission": emission} if emission.any() else {}),
        },
        ranges=ranges,
        warnings=sorted(set(warnings)),
        fingerprint=fingerprint,
        frames=frames,
        local_hashes=local_hashes,
        object_hashes=object_hashes,
        triangle_loops=loops,
    )


class PreviewMesh:
    """Per-corner arrays of one drawn object or instance for the clay preview."""

    def __init__(self, name, arrays, model, normal_matrix):
        self.name = name
        self.arrays = arrays  # 'pos', 'nor', 'color': (3 T, 3) float32, shared by instances
        self.model = model  # (4, 4) float32 object to world, row-major
        self.normal_matrix = normal_matrix  # (4, 4) float32


def _corner_arrays(obj_eval) -> dict | None:
    """Per-corner position, normal and albedo of an evaluated object's triangles."""
    mesh = obj_eval.to_mesh()
    try:
        mesh.calc_loop_triangles()
        n_tris = len(mesh.loop_triangles)
        if n_tris == 0:
            return None
        verts = np.empty(n_tris * 3, dtype=np.int32)
        loops = np.empty(n_tris * 3, dtype=np.int32)
        mesh.loop_triangles.foreach_get("vertices", verts)
        mesh.loop_triangles.foreach_get("loops", loops)
        co = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
        mesh.vertices.foreach_get("co", co)
        normals = np.empty(len(mesh.loops) * 3, dtype=np.float32)
        mesh.corner_normals.foreach_get("vector", normals)
        albedo = materials.corner_albedo(obj_eval, mesh).astype(np.float32)
        return {
            "pos": co.reshape(-1, 3)[verts],
            "nor": normals.reshape(-1, 3)[loops],
            "color": albedo[loops],
        }
    finally:
        obj_eval.to_mesh_clear()


def preview_meshes(depsgraph, names: set | None = None) -> list:
    """:class:`PreviewMesh` of the visible mesh objects and instances (``names``: original object
    names to draw; None: every visible mesh with ``Object.prt.use_prt``)."""
    arrays: dict = {}
    out = []
    for inst in depsgraph.object_instances:
        obj = inst.object
        if obj.type != "MESH" or not inst.show_self:
            continue
        original = obj.original
        if (names is None and not original.prt.use_prt) or (names is not None and original.name not in names):
            continue
        if obj.name not in arrays:
            arrays[obj.name] = _corner_arrays(obj)
        if arrays[obj.name] is None:
            continue
        model = inst.matrix_world.copy()
        out.append(
            PreviewMesh(
                original.name,
                arrays[obj.name],
                np.array(model, dtype=np.float32),
                np.array(model.inverted_safe().transposed(), dtype=np.float32),
            )
        )
    return out
