"""Codecs: how a method's transfer becomes attribute-sized blocks, and back.

A codec turns the arrays a transfer method computes into :class:`Block` s that the Blender bridge
stores as mesh attributes (point domain, one row per vertex) and, where a codec needs them,
per-object tables (cluster bases, for example). Every encoding carries the codec's name and
version, so that a stored bake can be decoded by the codec that wrote it, or refused with a clear
message when the add-on no longer knows that version.

Codecs register here by name (:func:`register`): :mod:`.sh_vector`, the SH vector layout the
diffuse methods, the glossy method's diffuse part and the interreflection gather share, is
here; a method's own codec lives in its package and registers itself when it is imported.
"""

from __future__ import annotations

import dataclasses

import numpy as np

__all__ = ["Block", "Encoded", "BLOCK_KINDS", "register", "unregister", "get", "names", "check_blocks"]

#: Attribute kinds a block may have: Blender attribute type -> (values per vertex, dtype).
BLOCK_KINDS = {
    "FLOAT4X4": (16, np.float32),
    "FLOAT_COLOR": (4, np.float32),
    "FLOAT_VECTOR": (3, np.float32),
    "FLOAT": (1, np.float32),
    "INT": (1, np.int32),
}


@dataclasses.dataclass
class Block:
    """One attribute: its name (``prt_*``), kind (:data:`BLOCK_KINDS`) and ``(V, width)`` data."""

    name: str
    kind: str
    data: np.ndarray

    def __post_init__(self):
        width, dtype = BLOCK_KINDS[self.kind]
        data = np.asarray(self.data)
        if data.dtype != dtype or data.ndim != 2 or data.shape[1] != width:
            data = np.ascontiguousarray(data, dtype=dtype).reshape(len(data), width)
        self.data = data  # may be a view (columns of a padded transfer): never copied here
        if not self.name.startswith("prt_"):
            raise ValueError(f"block names start with 'prt_', got {self.name!r}")


@dataclasses.dataclass
class Encoded:
    """A method's transfer for one object, ready to store.

    Attributes
    ----------
    codec : str
        Registry name of the codec that wrote it.
    version : int
        The codec's schema version at writing time.
    blocks : list of Block
        Per-vertex attributes (all with the same number of rows).
    meta : dict
        What decoding needs besides the blocks (JSON-serializable): coefficient count, channels.
    tables : dict
        Per-object arrays (name -> ndarray), empty for per-vertex codecs.
    """

    codec: str
    version: int
    blocks: list
    meta: dict
    tables: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        names = [b.name for b in self.blocks]
        repeated = sorted({n for n in names if names.count(n) > 1})
        if repeated:  # two blocks of one name would overwrite each other's attribute
            raise ValueError(f"{self.codec}: attribute {repeated[0]} is written by two blocks")

    @property
    def n_vertices(self) -> int:
        return len(self.blocks[0].data) if self.blocks else 0

    @property
    def nbytes(self) -> int:
        return sum(b.data.nbytes for b in self.blocks) + sum(t.nbytes for t in self.tables.values())


def check_blocks(blocks, n_vertices: int, where: str) -> None:
    """Raise ValueError (naming ``where``) unless every block has ``n_vertices`` rows."""
    for block in blocks:
        if len(block.data) != n_vertices:
            raise ValueError(
                f"{where}: block {block.name} has {len(block.data)} rows for {n_vertices} vertices"
            )


_REGISTRY: dict = {}


def register(codec):
    """Add a codec module or object (with ``name``, ``VERSION``, ``encode``, ``decode``)."""
    if codec.NAME in _REGISTRY and _REGISTRY[codec.NAME] is not codec:
        raise ValueError(f"a codec named {codec.NAME!r} is already registered")
    _REGISTRY[codec.NAME] = codec
    return codec


def unregister(name: str) -> None:
    """Remove a codec (a method package unloaded)."""
    _REGISTRY.pop(name, None)


def get(name: str):
    try:
        return _REGISTRY[name]
    except KeyError:
        raise KeyError(f"unknown transfer codec {name!r}; registered: {', '.join(_REGISTRY)}") from None


def names() -> list[str]:
    return list(_REGISTRY)


from . import sh_vector  # noqa: E402  (registers itself)

__all__ += ["sh_vector"]
