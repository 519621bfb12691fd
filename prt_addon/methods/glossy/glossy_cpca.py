"""Glossy transfer as attribute blocks: the diffuse SH vectors, and the transfer matrices by
clustered PCA (:mod:`.cpca`).

Layout (schema versions 1 and 2):

- the diffuse transfer exactly as :mod:`.sh_vector` stores it (``prt_T*`` or ``prt_R*G*B*``);
- ``prt_W0``, ``prt_W1``, ...: the CPCA weights of the packed matrices (16 a ``FLOAT4X4``);
- ``prt_cluster`` (INT): each vertex's cluster; ``prt_material`` (INT): its row of ``materials``;
- tables: ``cpca_means`` ``(K, D)``, ``cpca_bases`` ``(K, n', D)`` float32 with ``D = n n``
  (row-major matrices: with interreflection they are not symmetric), or ``D = 3 n n`` for a
  matrix per colour channel, channel-major (schema version 2: coloured bounced light), and ``materials``
  ``(M, 10)`` float32 (Base Color, then :data:`prt_addon.methods.glossy.SPECULAR`'s 7 inputs).
"""

from __future__ import annotations

import math
import sys

import numpy as np

from ...codecs import Block, Encoded, check_blocks, register, sh_vector
from . import cpca

__all__ = ["NAME", "VERSION", "GlossyValues", "encode", "decode"]

NAME = "glossy_cpca"
#: 2: matrices per colour channel, and sharp materials' visibility bits (``prt_Q*``, meta
#: ``sharp_words``, ``sharp_grid``; table ``sharp``: each material's own roughness or -1).
#: 3: materials whose lookup adds the pixels' detail to the SH lobe look the World up too (table
#: ``sharp``: their own roughness; ``sharp_alone``: 1 where the lookup is the World's reflection
#: alone, as every version 2 lookup was).
VERSION = 3
FLOATS = 16


class GlossyValues:
    """A glossy bake's arrays.

    Attributes
    ----------
    diffuse : (V, n_d) or (V, n_d, 3) float32
        Diffuse SH transfer (shadowed or interreflected).
    model : :class:`.cpca.CPCA`
        The transfer matrices (rows of ``n n``, row-major; ``3 n n`` for a matrix per colour
        channel), compressed.
    material : (V,) int32
        Each vertex's row of ``materials``.
    materials : (M, 10) float32
        Base Color and the specular inputs of each material the object's vertices use.
    lmax : int
        Band limit of the matrices.
    sharp : (M,) float32
        Each material's own roughness where it looks the World up per pixel (:mod:`.sharp`;
        where it is sharper than ``lmax`` holds, its row of ``materials`` holds the
        clamped roughness its SH lobe takes), else -1.
    alone : (M,) bool
        Where the World's reflection is that lookup alone (the vertices' matrices hold what
        blocked directions bring); elsewhere the lookup adds what is finer than the vertices.
        Default: every material with a lookup (version 2 bakes).
    words : (V, W) uint32 or None
        Visibility bits on the ``6 x grid x grid`` cube grid, where any material looks the World up.
    grid : int
        Face size of that grid.
    """

    def __init__(
        self, diffuse, model, material, materials, lmax, *, sharp=None, alone=None, words=None, grid=None
    ):
        self.diffuse = np.asarray(diffuse, dtype=np.float32)
        self.model = model
        self.material = np.asarray(material, dtype=np.int32)
        self.materials = np.asarray(materials, dtype=np.float32).reshape(-1, 10)
        self.lmax = int(lmax)
        m = len(self.materials)
        self.sharp = (
            np.full(m, -1.0, np.float32) if sharp is None else np.asarray(sharp, np.float32).reshape(m)
        )
        self.alone = (
            self.sharp >= 0 if alone is None else np.asarray(alone, dtype=bool).reshape(m) & (self.sharp >= 0)
        )
        self.words = None if words is None else np.ascontiguousarray(words, dtype=np.uint32)
        self.grid = int(grid) if grid is not None else 32
        if (self.sharp >= 0).any() and (self.words is None or len(self.words) != len(self.diffuse)):
            raise ValueError("glossy transfer: sharp materials need the vertices' visibility bits")

    def __len__(self) -> int:
        return len(self.diffuse)


def _weight_names(count: int) -> list[str]:
    return [f"prt_W{g}" for g in range(math.ceil(count / FLOATS))]


def encode(values: GlossyValues) -> Encoded:
    diffuse = sh_vector.encode(values.diffuse)
    model = values.model
    n_vectors = model.n_vectors
    names = _weight_names(n_vectors)
    padded = np.zeros((len(values), len(names) * FLOATS), dtype=np.float32)
    padded[:, :n_vectors] = model.weights
    blocks = list(diffuse.blocks)
    blocks += [
        Block(name, "FLOAT4X4", padded[:, g * FLOATS : (g + 1) * FLOATS]) for g, name in enumerate(names)
    ]
    blocks.append(Block("prt_cluster", "INT", model.cluster))
    blocks.append(Block("prt_material", "INT", values.material))
    meta = {
        "diffuse": diffuse.meta,
        "lmax": values.lmax,
        "n_vectors": int(n_vectors),
        "n_clusters": int(model.n_clusters),
    }
    tables = {"cpca_means": model.means, "cpca_bases": model.bases, "materials": values.materials}
    sharp = values.words is not None and bool((values.sharp >= 0).any())
    if sharp:  # raw bit patterns, 16 words an attribute, as the all-frequency bits
        words = values.words
        groups = math.ceil(words.shape[1] / FLOATS)
        padded = np.zeros((len(words), groups * FLOATS), dtype="<u4")
        padded[:, : words.shape[1]] = words
        raw = padded.view(np.float32)
        blocks += [
            Block(f"prt_Q{g}", "FLOAT4X4", raw[:, g * FLOATS : (g + 1) * FLOATS]) for g in range(groups)
        ]
        meta.update({"sharp_words": int(words.shape[1]), "sharp_grid": int(values.grid)})
        tables["sharp"] = values.sharp
        tables["sharp_alone"] = values.alone.astype(np.float32)
    # a bake with scalar matrices and no sharp materials stays readable by schema version 1
    channels = model.means.shape[1] // max(1, (values.lmax + 1) ** 4)
    return Encoded(NAME, VERSION if sharp else 2 if channels == 3 else 1, blocks, meta, tables)


def decode(encoded: Encoded) -> GlossyValues:
    if encoded.version > VERSION:
        raise ValueError(f"glossy transfer of schema version {encoded.version} needs a newer add-on")
    meta = encoded.meta
    diffuse = sh_vector.decode(Encoded(sh_vector.NAME, sh_vector.VERSION, encoded.blocks, meta["diffuse"]))
    by_name = {b.name: b for b in encoded.blocks}
    names = [*_weight_names(int(meta["n_vectors"])), "prt_cluster", "prt_material"]
    missing = [name for name in names if name not in by_name]
    if missing:
        raise ValueError(f"glossy transfer attributes {', '.join(missing)} are missing; bake again")
    check_blocks([by_name[name] for name in names], len(diffuse), "glossy transfer")
    n_vectors = int(meta["n_vectors"])
    if names[:-2]:
        weights = np.concatenate([by_name[name].data for name in names[:-2]], axis=1)[:, :n_vectors]
    else:
        weights = np.zeros((len(diffuse), 0), dtype=np.float32)
    tables = encoded.tables
    model = cpca.CPCA(
        means=np.asarray(tables["cpca_means"], dtype=np.float32),
        bases=np.asarray(tables["cpca_bases"], dtype=np.float32),
        cluster=by_name["prt_cluster"].data[:, 0].astype(np.int32),
        weights=np.ascontiguousarray(weights, dtype=np.float32),
    )
    n2 = (int(meta["lmax"]) + 1) ** 4
    if model.means.ndim != 2 or model.means.shape[1] not in (n2, 3 * n2):
        raise ValueError("glossy transfer: the matrix tables do not match the band limit; bake again")
    if len(model.means) and int(model.cluster.max(initial=0)) >= len(model.means):
        raise ValueError("glossy transfer: a vertex names a cluster the tables do not have; bake again")
    words, grid, sharp, alone = None, None, None, None
    if meta.get("sharp_words"):
        n_words = int(meta["sharp_words"])
        names = [f"prt_Q{g}" for g in range(math.ceil(n_words / FLOATS))]
        missing = [name for name in names if name not in by_name]
        if missing or "sharp" not in tables:
            raise ValueError("glossy transfer: the sharp reflections' visibility is missing; bake again")
        check_blocks([by_name[name] for name in names], len(diffuse), "glossy transfer")
        raw = np.concatenate([by_name[name].data for name in names], axis=1)
        words = np.ascontiguousarray(raw).view("<u4")[:, :n_words].astype(np.uint32)
        grid, sharp = int(meta["sharp_grid"]), tables["sharp"]
        if encoded.version >= 3 and "sharp_alone" not in tables:
            raise ValueError("glossy transfer: which materials' lookups stand alone is missing; bake again")
        alone = np.asarray(tables["sharp_alone"]) > 0.5 if "sharp_alone" in tables else None
    return GlossyValues(
        diffuse,
        model,
        by_name["prt_material"].data[:, 0],
        tables["materials"],
        int(meta["lmax"]),
        sharp=sharp,
        alone=alone,
        words=words,
        grid=grid,
    )


register(sys.modules[__name__])
