"""Lighting bases: how an environment is projected, turned and truncated.

A basis module provides one object with the :class:`LightingBasis` interface and registers it
here: spherical harmonics (:mod:`.sh`) and the cube-map grid with Haar wavelets (:mod:`.cube`).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

__all__ = ["LightingBasis", "register", "get", "names"]


class LightingBasis(Protocol):
    """What a lighting basis provides (see :class:`.sh.SHBasis` for the reference one)."""

    #: Registry key, e.g. ``'SH'``.
    name: str
    #: One line for users.
    label: str

    def project(self, image: np.ndarray, order: int):
        """The environment ``image`` (equirect, ``(H, W, 3)`` linear radiance, row 0 at the top)
        in this basis, with ``order`` terms or bands: a lighting object for the methods."""

    def uniform(self, order: int, radiance: float = 1.0):
        """The constant environment of ``radiance`` (used when a scene has no environment)."""

    def choose_order(self, image: np.ndarray, target: float, *, search: int):
        """The smallest order that represents ``image`` within ``target`` (a result with
        ``lmax``, ``error``, ``reached`` and ``describe()``)."""


_REGISTRY: dict[str, LightingBasis] = {}


def register(basis: LightingBasis) -> LightingBasis:
    """Add a basis to the registry (by its ``name``); returns it."""
    if basis.name in _REGISTRY and _REGISTRY[basis.name] is not basis:
        raise ValueError(f"a lighting basis named {basis.name!r} is already registered")
    _REGISTRY[basis.name] = basis
    return basis


def get(name: str) -> LightingBasis:
    """The registered basis ``name``; ``KeyError`` naming the known ones otherwise."""
    try:
        return _REGISTRY[name]
    except KeyError:
        raise KeyError(f"unknown lighting basis {name!r}; registered: {', '.join(_REGISTRY)}") from None


def names() -> list[str]:
    return list(_REGISTRY)


from . import cube, sh  # noqa: E402  (each registers itself)

__all__ += ["cube", "sh"]
