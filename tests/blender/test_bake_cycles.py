"""PRT transfer against Cycles vertex bakes, per vertex (references committed in tests/data/cycles;
regenerate with tools/cycles_references.py; the full table: benchmarks/accuracy_cycles.py)."""

import importlib
import os
import warnings

import bpy
import numpy as np
import pytest
import scenes
from helpers import ROOT, bundled_hdris

pytestmark = pytest.mark.slow
REFS = os.path.join(ROOT, "tests", "data", "cycles")
# Named tolerances (relative RMSE over Suzanne's vertices, lmax 8, 1024 rays), about 15% above
# what benchmarks/results/cycles_accuracy.md measured, so noise cannot flip them.
SHADOWED = {"forest": 0.037, "city": 0.045, "sunset": 0.030}
INTERREFLECTED = {"forest": 0.051, "city": 0.061, "sunset": 0.043}


def rmse(a, b):
    return float(np.sqrt(((a - b) ** 2).sum() / (b**2).sum()))


@pytest.fixture(scope="module")
def baked(_addon_module):
    api = importlib.import_module(_addon_module + ".api")
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    monkey, _ = scenes.suzanne_on_plane(bpy)
    scenes.environment_world(bpy, bundled_hdris()["forest"])
    out = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        for mode in ("SHADOWED", "INTERREFLECTED"):
            api.bake([monkey], method=mode, lmax=8, samples=1024, adaptive=False)
            out[mode] = {
                (name, rotation): api.relight(monkey, environment=bundled_hdris()[name], rotation=rotation)
                for name in SHADOWED
                for rotation in (0.0, 1.0)
            }
    return out


@pytest.mark.parametrize("name", sorted(SHADOWED))
@pytest.mark.parametrize("rotation", [0.0, 1.0])
def test_shadowed_matches_cycles_direct(baked, name, rotation):
    reference = np.load(os.path.join(REFS, f"{name}_{rotation:.1f}.npz"))["direct"].astype(np.float64)
    error = rmse(baked["SHADOWED"][name, rotation], reference)
    print(f"shadowed {name} rotation {rotation}: {100 * error:.2f}% relative RMSE")
    assert error < SHADOWED[name]


@pytest.mark.parametrize("name", sorted(INTERREFLECTED))
@pytest.mark.parametrize("rotation", [0.0, 1.0])
def test_interreflected_matches_cycles_direct_plus_indirect(baked, name, rotation):
    reference = np.load(os.path.join(REFS, f"{name}_{rotation:.1f}.npz"))["full"].astype(np.float64)
    error = rmse(baked["INTERREFLECTED"][name, rotation], reference)
    print(f"interreflected {name} rotation {rotation}: {100 * error:.2f}% relative RMSE")
    assert error < INTERREFLECTED[name]
    # bounces matter: shadowed transfer alone is clearly further from the full solution
    assert rmse(baked["SHADOWED"][name, rotation], reference) > 1.5 * error


def test_references_are_what_the_script_says():
    for name in SHADOWED:
        for rotation in (0.0, 1.0):
            data = np.load(os.path.join(REFS, f"{name}_{rotation:.1f}.npz"))
            assert data["direct"].shape == data["full"].shape == (7958, 3)
            assert int(data["samples"]) >= 256
            assert data["full"].astype(np.float64).sum() > data["direct"].astype(np.float64).sum()


#: The rotation sweep's subset in CI (benchmarks/rotation_sweep.py has every rotation of every map):
#: city at 2 of its 16 rotations, against Cycles {COLOR, DIRECT, INDIRECT} at 512 samples. The
#: all-frequency bound is its measured error plus a margin (benchmarks/results/rotation_sweep.md).
SWEEP = os.path.join(REFS, "sweep")
ALL_FREQUENCY_CITY = 0.039


@pytest.fixture(scope="module")
def city(_addon_module):
    api = importlib.import_module(_addon_module + ".api")
    bpy.ops.wm.read_homefile(use_factory_startup=True, use_empty=True)
    monkey, _ = scenes.suzanne_on_plane(bpy)
    scenes.environment_world(bpy, bundled_hdris()["city"])
    out = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        for shadows in ("SMOOTH", "AUTO"):
            report = api.bake([monkey], shadows=shadows, adaptive=False)
            refs = [np.load(os.path.join(SWEEP, f"city_{k:02d}of16.npz")) for k in (3, 11)]
            out[shadows] = (
                report["objects"][monkey]["method"],
                [
                    rmse(api.relight(monkey, rotation=float(r["rotation"])), r["full"].astype(np.float64))
                    for r in refs
                ],
            )
    return out


def test_auto_bakes_sharp_shadows_under_city_and_beats_sh_against_cycles(city):
    sh_mode, sh_errors = city["SMOOTH"]
    af_mode, af_errors = city["AUTO"]
    print(f"city sweep subset: SH Auto ({sh_mode}) {sh_errors}, Auto ({af_mode}) {af_errors}")
    assert af_mode == "ALL_FREQUENCY_INTERREFLECTED" and sh_mode == "INTERREFLECTED"
    assert max(af_errors) < ALL_FREQUENCY_CITY
    assert all(a < s for a, s in zip(af_errors, sh_errors, strict=True))
