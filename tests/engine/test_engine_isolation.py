"""The engine (prt_addon) imports and works with bpy, gpu and mathutils unimportable."""

import pytest
from helpers import run_python

ENGINE_WORKS = """
import json
block("bpy", "gpu", "mathutils", "bmesh", "bpy_extras", "gpu_extras" {extra})
import numpy as np
import prt_addon
from prt_addon import raytrace
leaked = sorted(m for m in ("bpy", "gpu", "mathutils") if m in sys.modules)
status = raytrace.embree_status()
result = {{"leaked": leaked, "available": status.available, "auto": raytrace.resolve_backend("AUTO"),
          "describe": raytrace.describe_backend("AUTO")}}
V = np.array([[0, 0, 1], [1, 0, 1], [0, 1, 1.0]]); T = np.array([[0, 1, 2]])
O = np.array([[0.2, 0.2, 0], [0.8, 0.8, 0]]); D = np.array([[0, 0, 1.0], [0, 0, 1]])
result["reference"] = raytrace.occluded_reference(V, T, O, D).tolist()
try:
    result["embree"] = raytrace.EmbreeOccluder(V, T).occluded(O, D).tolist()
except RuntimeError as exc:
    result["embree_error"] = str(exc)
try:
    raytrace.resolve_backend("EMBREE")
    result["embree_request"] = "ok"
except ValueError as exc:
    result["embree_request"] = str(exc)
print(json.dumps(result))
"""


def test_engine_without_blender_modules():
    result = run_python(ENGINE_WORKS.format(extra=""))
    assert result["leaked"] == []
    assert result["available"] is True
    assert result["auto"] == "EMBREE"
    assert result["reference"] == [True, False]
    assert result["embree"] == [True, False]
    assert result["embree_request"] == "ok"


def test_engine_without_embreex_falls_back_to_bvh():
    result = run_python(ENGINE_WORKS.format(extra=', "embreex"'))
    assert result["leaked"] == []
    assert result["available"] is False
    assert result["auto"] == "BVH"
    assert result["describe"].startswith("Blender BVH (Embree unavailable:")
    assert "blocked by the test" in result["describe"]
    assert result["reference"] == [True, False]
    assert "Embree is unavailable" in result["embree_error"]
    assert "was requested but is unavailable" in result["embree_request"]


def test_engine_source_has_no_blender_imports():
    import pathlib
    import re

    pattern = re.compile(r"^\s*(import|from)\s+(bpy|gpu|mathutils|bmesh)\b", re.M)
    offenders = [
        str(p)
        for p in pathlib.Path(__file__).parents[2].joinpath("prt_addon").rglob("*.py")
        if pattern.search(p.read_text())
    ]
    assert offenders == []


@pytest.mark.parametrize("requested", ["auto", "", None, "OPTIX"])
def test_unknown_backend_names_are_rejected(requested):
    from prt_addon import raytrace

    with pytest.raises(ValueError, match="unknown ray backend"):
        raytrace.resolve_backend(requested)
