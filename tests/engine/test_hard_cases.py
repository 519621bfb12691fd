"""Numerical stability on hard cases (benchmarks/hard_cases.py computes them; the report prints
the same figures): a sun of 3e4 next to a sky of 0.3 against a brute-force reference, float32
against float64 transfer, lmax 20, 1e-3 and 1e3 scales, degenerate triangles and bad normals."""

import os
import sys

import pytest

sys.path.insert(
    0,
    os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))), "benchmarks"),
)
import hard_cases  # noqa: E402

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def sun():
    return hard_cases.case_sun(lmaxes=(2, 8, 20), samples=2048)


def test_sun_next_to_sky_is_finite_and_shown_non_negative(sun):
    rows = {r["lmax"]: r for r in sun["rows"]}
    assert all(r["finite"] for r in rows.values())
    assert sun["shadowed_receivers"] > 0  # the sun's shadow edge is in the scene
    assert rows[2]["min_radiance_raw"] < 0  # a sun rings in SH ...
    assert all(
        r["min_radiance_deringed"] >= -1e-6 * hard_cases.SUN for r in rows.values()
    )  # ... deringing stops it
    # what is shown (clamped) is never worse than the raw result, and improves with lmax
    assert all(r["rmse_clamped"] <= r["rmse_raw"] + 1e-12 for r in rows.values())
    assert rows[20]["rmse_clamped"] < rows[8]["rmse_clamped"] < rows[2]["rmse_clamped"]
    assert rows[20]["rmse_clamped"] < 0.25  # a delta light at lmax 20: 0.078 measured with 4096 rays


def test_float32_transfer_agrees_with_float64():
    rows = {r["lmax"]: r for r in hard_cases.case_float32(samples=256)["rows"]}
    assert rows[8]["dtype"] == "float32"
    assert rows[8]["max_rel_storage"] < 1e-6 and rows[20]["max_rel_storage"] < 1e-6
    assert rows[20]["max_rel_float32_math"] < 1e-5


def test_tiny_and_huge_scales():
    for row in hard_cases.case_scales(samples=256)["rows"]:
        assert row["relative_difference"] < 1e-5, row


def test_degenerate_triangles_and_bad_normals():
    result = hard_cases.case_degenerate()
    assert result["finite"] and result["bad_normal_rows_zero"]
    assert result["max_difference_from_degenerate_triangles"] == 0.0
