"""Data that ships inside the bpy wheel, found without importing bpy (tests, benchmarks)."""

from __future__ import annotations

import glob
import importlib.util
import os


def bundled_hdris() -> dict[str, str]:
    """The 8 CC0 HDRIs of the bpy wheel's studio lights, ``{name: path}`` (empty without bpy)."""
    spec = importlib.util.find_spec("bpy")
    if spec is None or spec.origin is None:
        return {}
    pattern = os.path.join(os.path.dirname(spec.origin), "*", "datafiles", "studiolights", "world", "*.exr")
    return {os.path.splitext(os.path.basename(p))[0]: p for p in sorted(glob.glob(pattern))}
