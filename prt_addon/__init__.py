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
bases
    Lighting bases (spherical harmonics and their band-limit choice; the cube grid with Haar
    wavelets): projection, rotation.
transfer
    Diffuse transfer vectors (unshadowed, shadowed, interreflected) by Monte Carlo ray casting.
effects
    What a bake may model (shadows, bounces, sharp light, ...) and how Auto measures it.
methods
    The transfer-method registry and its protocol: one package a method (its compute, codec,
    relight, GLSL, reasons and Auto rules).
codecs
    How a method's arrays become attribute blocks, with a schema version (the shared SH vector
    layout; methods bring their own).
request
    The one bake request type, checked when it is made.
planning, pipeline
    A bake on arrays: plan, adapt, refine, compute, encode, records, with one progress and
    cancel object.
adaptive
    Detail where the light varies: each baked object refined until its transfer interpolates
    within the target.
emission
    The light emissive faces shed on the baked objects (a constant the relight adds).
uvmaps
    Images in a mesh's UV space: the triangle under each texel, and padding across charts.
auto
    Automatic settings from short pilots, with structured reasons (reasons).
records
    What a bake of an object was (the bake record) and the rules that make it stale.
progress
    Progress reports and the engine's ``Cancelled``.
scene
    The scene as arrays and its fingerprints.
frames
    Rigid objects: the lighting turned into the frame they were baked in.
refine
    Splitting coarse bounce sources for interreflection.
raytrace
    Ray-casting backends: which one is available, and Embree occlusion and nearest-hit queries
    with brute-force numpy references used by the tests.
blas
    Keeping numpy's OpenBLAS to one thread while the baker's threads run.
texturing
    Image sampling and the colour nodes' numerics, as Blender computes them.
"""

__all__ = [
    "adaptive",
    "auto",
    "bases",
    "blas",
    "codecs",
    "effects",
    "envmap",
    "frames",
    "methods",
    "pipeline",
    "planning",
    "progress",
    "raytrace",
    "reasons",
    "records",
    "refine",
    "request",
    "scene",
    "sh",
    "texturing",
    "transfer",
    "windowing",
]

from . import (
    adaptive,
    auto,
    bases,
    blas,
    codecs,
    effects,
    envmap,
    frames,
    methods,
    pipeline,
    planning,
    progress,
    raytrace,
    reasons,
    records,
    refine,
    request,
    scene,
    sh,
    texturing,
    transfer,
    windowing,
)
