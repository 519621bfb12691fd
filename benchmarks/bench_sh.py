"""Speed of the SH core: projection, rotation build and apply, evaluation, deringing.

Writes benchmarks/results/sh.md. Run: ./dev bench (or python benchmarks/bench_sh.py in a venv).
Times are the best of several runs on a shared machine; compare ratios within one run only.
"""

from __future__ import annotations

import time

import numpy as np
from common import best_time, bundled_hdris, load_hdri, machine, write

from prt_addon import sh, windowing
from prt_addon.bases import bandlimit


def main() -> None:
    image = load_hdri(bundled_hdris()["city"])
    rng = np.random.default_rng(0)
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    rotation = q * np.sign(np.diag(r))
    if np.linalg.det(rotation) < 0:
        rotation = -rotation
    lines = [
        "# SH core benchmarks",
        "",
        f"Machine: {machine()}. Command: `./dev bench`. Best of 7 runs unless noted.",
        "",
        "## Projection of a 1024x512 RGB map (`sh.project_equirect`)",
        "",
        "| lmax | first call (builds the per-size tables), ms | later calls, ms |",
        "|---:|---:|---:|",
    ]
    for lmax in (2, 4, 8, 16, 30):
        sh._row_integrals.cache_clear()
        sh._column_integrals.cache_clear()
        start = time.perf_counter()
        sh.project_equirect(image, lmax)
        cold = time.perf_counter() - start
        warm = best_time(lambda lmax=lmax: sh.project_equirect(image, lmax))
        lines.append(f"| {lmax} | {1e3 * cold:.1f} | {1e3 * warm:.1f} |")

    lines += [
        "",
        "## Rotation (`sh.rotation_matrix`): build, and apply to RGB coefficients (`M @ c`)",
        "",
        "| lmax | build, general R, ms | build, about Z, ms | apply, ms |",
        "|---:|---:|---:|---:|",
    ]
    for lmax in (2, 4, 6, 8, 10, 12, 16, 20):
        coeffs = rng.normal(size=(sh.n_coeffs(lmax), 3))
        general = best_time(lambda lmax=lmax: sh.rotation_matrix(rotation, lmax), number=20)
        about_z = best_time(lambda lmax=lmax: sh.rotation_matrix_z(0.3, lmax), number=20)
        matrix = sh.rotation_matrix(rotation, lmax)
        apply = best_time(lambda m=matrix, c=coeffs: m @ c, number=200)
        lines.append(f"| {lmax} | {1e3 * general:.3f} | {1e3 * about_z:.3f} | {1e3 * apply:.4f} |")

    lines += [
        "",
        "## Evaluation (`sh.evaluate_basis`, 100k directions)",
        "",
        "| lmax | float64, M directions/s | float32, M directions/s |",
        "|---:|---:|---:|",
    ]
    directions = windowing.fibonacci_sphere(100_000)
    for lmax in (2, 4, 8, 16, 30):
        t64 = best_time(lambda lmax=lmax: sh.evaluate_basis(directions, lmax), repeat=3)
        t32 = best_time(lambda lmax=lmax: sh.evaluate_basis(directions, lmax, dtype=np.float32), repeat=3)
        lines.append(f"| {lmax} | {0.1 / t64:.2f} | {0.1 / t32:.2f} |")

    lines += ["", "## Deringing (`windowing.dering_window`, city map) and band choice", ""]
    lines += ["| lmax | dering, ms |", "|---:|---:|"]
    for lmax in (2, 4, 8, 12):
        coeffs = sh.project_equirect(image, lmax)
        lines.append(
            f"| {lmax} | {1e3 * best_time(lambda c=coeffs: windowing.dering_window(c), repeat=3):.0f} |"
        )
    choose = best_time(lambda: bandlimit.choose_lmax(image, 0.01), repeat=3)
    lines += ["", f"`bandlimit.choose_lmax` (1024x512, spectrum to lmax 48): {1e3 * choose:.0f} ms.", ""]
    print(write("sh.md", "\n".join(lines)))


if __name__ == "__main__":
    main()
