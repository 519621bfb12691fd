"""Irradiance accuracy of SH lighting for the 8 HDRIs of the bpy wheel, and the band counts the
band-limit rule chooses. Writes benchmarks/results/irradiance.md (the README shows the table).

Reference: brute-force irradiance over all 524,288 pixels (`sh.irradiance_reference`) at 256
spherical-Fibonacci normals; error: relative RMS over those normals.
"""

from __future__ import annotations

import numpy as np
from common import bundled_hdris, load_hdri, machine, write

from prt_addon import sh, windowing
from prt_addon.bases import bandlimit

LMAXES = (1, 2, 4, 6, 8)


def rel_rms(a, b):
    return float(np.sqrt(((a - b) ** 2).sum() / (b**2).sum()))


def main() -> None:
    normals = windowing.fibonacci_sphere(256)
    header = (
        "| HDRI | peak | "
        + " | ".join(f"l={lmax}" for lmax in LMAXES)
        + " | lmax for 5% / 2% / 1% (diffuse) | lmax for 50% (radiance) | dering cost at l=8 |"
    )
    lines = [
        "# Irradiance error of SH lighting (relative RMS, %) against brute force",
        "",
        f"Machine: {machine()}. Command: `./dev bench`.",
        "",
        header,
        "|---|---:|" + "---:|" * len(LMAXES) + "---|---|---|",
    ]
    for name, path in bundled_hdris().items():
        image = load_hdri(path)
        reference = sh.irradiance_reference(image, normals)
        coeffs = sh.project_equirect(image, max(LMAXES))
        errors = [
            rel_rms(sh.reconstruct(sh.irradiance(coeffs[: (l + 1) ** 2]), normals), reference) for l in LMAXES
        ]
        chosen = [bandlimit.choose_lmax(image, t) for t in (0.05, 0.02, 0.01)]
        radiance = bandlimit.choose_lmax(image, 0.5, kind="radiance")
        deringed = windowing.apply_window(coeffs, windowing.dering_window(coeffs))
        dering_error = rel_rms(sh.reconstruct(sh.irradiance(deringed), normals), reference)
        lines.append(
            f"| {name} | {image.max():.3g} | "
            + " | ".join(f"{100 * e:.2f}" for e in errors)
            + " | "
            + " / ".join(str(c.lmax) for c in chosen)
            + f" | {radiance.lmax if radiance.reached else '> 16'} ({100 * radiance.error:.0f}%)"
            + f" | {100 * errors[-1]:.2f} -> {100 * dering_error:.2f} |"
        )
    lines += [
        "",
        "Diffuse choice: smallest lmax whose Parseval estimate of the irradiance error is below the target",
        "(`bandlimit.choose_lmax(image, target)`). Radiance choice: the same for the radiance itself",
        "(`kind='radiance'`); sun maps keep most of their energy above any practical band. Dering cost:",
        "irradiance error at lmax 8 without and with the non-negativity window (`windowing.dering_window`).",
        "",
    ]
    print(write("irradiance.md", "\n".join(lines)))


if __name__ == "__main__":
    main()
