"""Blender-independent PRT engine.

Everything in this package uses numpy (and, where installed, embreex) only: it never imports
``bpy``, ``gpu`` or ``mathutils``, so the same code runs inside Blender, in a plain Python
process, and in the tests with those modules blocked.

Conventions used throughout the engine
---------------------------------------
- Coordinates are Blender's: right-handed, Z up, metres (scene units).
- Arrays are C-contiguous numpy arrays; shapes and dtypes are given in each docstring.
- Radiance is linear scene-referred RGB (Blender's scene linear, Rec.709 primaries).

Modules
-------
raytrace
    Ray-casting backends: which one is available, and Embree occlusion queries with a
    brute-force numpy reference used by the tests.
"""

__all__ = ["raytrace"]

from . import raytrace  # noqa: E402  (re-exported submodule)
