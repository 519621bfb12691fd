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
sh
    Real spherical harmonics: evaluation, projection of equirectangular maps, rotation,
    clamped-cosine convolution.
envmap
    Reading EXR and HDR environment maps, Blender pixel buffers, sanitizing.
windowing
    Windows against ringing and the non-negative deringing window.
bandlimit
    Choosing the band count a lighting environment needs.
transfer
    Diffuse transfer vectors (unshadowed, shadowed, interreflected) by Monte Carlo ray casting.
methods
    The transfer-method registry: one module a method (compute, encode, relight, GPU payload).
bases
    Lighting bases (spherical harmonics): projection, rotation, choice of bands.
codecs
    How a method's arrays become attribute blocks, with a schema version.
pipeline
    A bake on arrays: plan, refine, compute, encode, with one progress and cancel object.
auto
    Automatic settings from short pilots, with structured reasons (reasons).
progress
    Progress reports and the engine's ``Cancelled``.
scene
    The scene as arrays and its fingerprints.
refine
    Splitting coarse bounce sources for interreflection.
raytrace
    Ray-casting backends: which one is available, and Embree occlusion and nearest-hit queries
    with brute-force numpy references used by the tests.
blas
    Keeping numpy's OpenBLAS to one thread while the baker's threads run.
"""

__all__ = [
    "auto",
    "bandlimit",
    "bases",
    "blas",
    "codecs",
    "envmap",
    "methods",
    "pipeline",
    "progress",
    "raytrace",
    "reasons",
    "refine",
    "scene",
    "sh",
    "transfer",
    "windowing",
]

from . import (
    auto,
    bandlimit,
    bases,
    blas,
    codecs,
    envmap,
    methods,
    pipeline,
    progress,
    raytrace,
    reasons,
    refine,
    scene,
    sh,
    transfer,
    windowing,
)
