"""Colour at surface points from image textures and colour nodes, as Cycles shades them.

The albedo of a textured material is evaluated at each mesh corner (the corner's UV on its
vertex), so bakes, the viewport and renders use the colour Cycles sees there. This module holds
the numerical side only, on numpy arrays; the bridge walks the material's nodes and calls these.

Conventions (Blender's image and node definitions):

- Images are ``(H, W, C)`` arrays with row 0 at the bottom (as ``Image.pixels``), UV (0, 0) at
  the lower-left corner of the lower-left pixel; pixel centres are at ``((i + 0.5) / W,
  (j + 0.5) / H)``. Linear interpolation blends the four nearest centres, closest takes the
  pixel that contains the point; extension REPEAT wraps, EXTEND clamps, CLIP is black outside
  [0, 1], MIRROR reflects.
- Colours are linear RGB (``(N, 3)`` float64). 8-bit images in the sRGB colour space are
  decoded with the sRGB transfer function (IEC 61966-2-1), as Blender does on load.
- Hue/Saturation/Value, the Mix blend modes, Invert, Gamma, Bright/Contrast and the Color Ramp
  follow Blender's node definitions (the Blender manual, "Color" and "Converter" nodes); a
  colour read as a factor is its luminance with Rec. 709 weights (Blender's default scene
  luma coefficients).

- Separate Color gives the three components of its mode (RGB, or HSV as Hue/Saturation/Value
  defines them); Math follows Blender's safe operations (a division by 0 and a power of a
  negative base to a non-integer exponent give 0), its Clamp to [0, 1] last.

References: IEC 61966-2-1 (sRGB); Blender manual, Shader Nodes (Image Texture, Mix, Hue/
Saturation/Value, Color Ramp, RGB to BW, Separate Color, Math).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "LUMA",
    "BLEND_MODES",
    "srgb_to_linear",
    "sample_image",
    "sample_image_reference",
    "luminance",
    "mix",
    "hue_saturation_value",
    "invert",
    "gamma",
    "bright_contrast",
    "color_ramp",
    "separate_color",
    "MATH_OPERATIONS",
    "math",
]

#: Rec. 709 luminance weights: a colour read where a factor is expected.
LUMA = np.array([0.2126, 0.7152, 0.0722])


def srgb_to_linear(values: np.ndarray) -> np.ndarray:
    """sRGB-encoded values in [0, 1] to linear (IEC 61966-2-1), any shape, float64."""
    v = np.asarray(values, dtype=np.float64)
    return np.where(v <= 0.04045, v / 12.92, ((np.maximum(v, 0.04045) + 0.055) / 1.055) ** 2.4)


def _check_image(image: np.ndarray) -> np.ndarray:
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[0] < 1 or image.shape[1] < 1 or image.shape[2] < 1:
        raise ValueError(f"an image must be (H, W, C) with H, W, C >= 1, got shape {image.shape}")
    return image


def _wrap(index: np.ndarray, size: int, extension: str) -> tuple[np.ndarray, np.ndarray]:
    """Integer pixel indices folded into [0, size) and a mask of those that exist (CLIP)."""
    if extension == "REPEAT":
        return np.mod(index, size), np.ones(index.shape, dtype=bool)
    if extension == "EXTEND":
        return np.clip(index, 0, size - 1), np.ones(index.shape, dtype=bool)
    if extension == "CLIP":
        inside = (index >= 0) & (index < size)
        return np.clip(index, 0, size - 1), inside
    if extension == "MIRROR":
        period = np.mod(index, 2 * size)
        return np.where(period < size, period, 2 * size - 1 - period), np.ones(index.shape, dtype=bool)
    raise ValueError(f"extension must be REPEAT, EXTEND, CLIP or MIRROR, got {extension!r}")


def sample_image(
    image: np.ndarray, uv: np.ndarray, *, interpolation: str = "Linear", extension: str = "REPEAT"
) -> np.ndarray:
    """The image at UV points.

    Parameters
    ----------
    image : (H, W, C) array
        Row 0 at the bottom (``Image.pixels`` order).
    uv : (N, 2) array_like
        Texture coordinates; non-finite ones give 0.
    interpolation : {'Linear', 'Closest', 'Cubic', 'Smart'}
        Cubic and Smart are evaluated as Linear (they differ only below a pixel's size).
    extension : {'REPEAT', 'EXTEND', 'CLIP', 'MIRROR'}

    Returns
    -------
    (N, C) float64
    """
    image = _check_image(image)
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    h, w, c = image.shape
    finite = np.isfinite(uv).all(axis=1)
    uv = np.where(finite[:, None], uv, 0.0)
    # CLIP is black outside the unit square itself, not only outside the outer pixel centres.
    outside = ((uv < 0.0) | (uv > 1.0)).any(axis=1) if extension == "CLIP" else np.zeros(len(uv), dtype=bool)
    if interpolation == "Closest":
        x, mx = _wrap(np.floor(uv[:, 0] * w).astype(np.int64), w, extension)
        y, my = _wrap(np.floor(uv[:, 1] * h).astype(np.int64), h, extension)
        out = image[y, x].astype(np.float64) * (mx & my)[:, None]
    else:
        if interpolation not in ("Linear", "Cubic", "Smart"):
            raise ValueError(f"interpolation must be Linear, Closest, Cubic or Smart, got {interpolation!r}")
        px, py = uv[:, 0] * w - 0.5, uv[:, 1] * h - 0.5
        x0, y0 = np.floor(px), np.floor(py)
        fx, fy = (px - x0)[:, None], (py - y0)[:, None]
        x0, y0 = x0.astype(np.int64), y0.astype(np.int64)
        out = np.zeros((len(uv), c))
        for dx, wx in ((0, 1.0 - fx), (1, fx)):
            for dy, wy in ((0, 1.0 - fy), (1, fy)):
                x, mx = _wrap(x0 + dx, w, extension)
                y, my = _wrap(y0 + dy, h, extension)
                out += wx * wy * image[y, x].astype(np.float64) * (mx & my)[:, None]
    out[~finite | outside] = 0.0
    return out


def sample_image_reference(image, u: float, v: float, *, extension: str = "REPEAT") -> np.ndarray:
    """One point, bilinear, written out from the definition (tests only): the weighted sum of
    the four pixel centres around ``(u, v)``."""
    image = _check_image(image)
    h, w, c = image.shape
    total = np.zeros(c)
    cx, cy = u * w - 0.5, v * h - 0.5
    for j in range(int(np.floor(cy)), int(np.floor(cy)) + 2):
        for i in range(int(np.floor(cx)), int(np.floor(cx)) + 2):
            weight = max(0.0, 1.0 - abs(cx - i)) * max(0.0, 1.0 - abs(cy - j))
            if extension == "REPEAT":
                ii, jj = i % w, j % h
            elif extension == "EXTEND":
                ii, jj = min(max(i, 0), w - 1), min(max(j, 0), h - 1)
            else:
                raise ValueError("the reference knows REPEAT and EXTEND")
            total += weight * np.asarray(image[jj, ii], dtype=np.float64)
    return total


def luminance(rgb: np.ndarray) -> np.ndarray:
    """``(N, 3)`` colours to ``(N,)`` factors (Rec. 709 weights, :data:`LUMA`)."""
    return np.asarray(rgb, dtype=np.float64)[..., :3] @ LUMA


def _blend(mode: str, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    if mode == "MIX":
        return b
    if mode == "MULTIPLY":
        return a * b
    if mode == "ADD":
        return a + b
    if mode == "SUBTRACT":
        return a - b
    if mode == "SCREEN":
        return 1.0 - (1.0 - a) * (1.0 - b)
    if mode == "DIFFERENCE":
        return np.abs(a - b)
    if mode == "DARKEN":
        return np.minimum(a, b)
    if mode == "LIGHTEN":
        return np.maximum(a, b)
    if mode == "DIVIDE":
        return np.where(b != 0.0, a / np.where(b != 0.0, b, 1.0), a)
    if mode == "OVERLAY":
        return np.where(a < 0.5, 2.0 * a * b, 1.0 - 2.0 * (1.0 - a) * (1.0 - b))
    raise ValueError(f"blend mode {mode!r} is not evaluated (known: {', '.join(BLEND_MODES)})")


#: The Mix node's colour blend modes evaluated here (the others make the bridge warn).
BLEND_MODES = (
    "MIX",
    "MULTIPLY",
    "ADD",
    "SUBTRACT",
    "SCREEN",
    "DIFFERENCE",
    "DARKEN",
    "LIGHTEN",
    "DIVIDE",
    "OVERLAY",
)


def mix(mode: str, factor, a, b, *, clamp: bool = False, clamp_factor: bool = True) -> np.ndarray:
    """Blender's Mix (colour): ``lerp(a, blend(a, b), factor)`` per channel; ``factor`` ``(N,)``
    or scalar (clamped to [0, 1] unless ``clamp_factor`` is off); ``a``, ``b`` ``(N, 3)``;
    ``clamp`` clamps the result to [0, 1]. Every mode mixes as the node does (the blend
    result weighted by the factor)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    t = np.asarray(factor, dtype=np.float64)
    t = np.clip(t, 0.0, 1.0) if clamp_factor else t
    t = t[..., None] if t.ndim else t
    out = a + t * (_blend(mode, a, b) - a)
    return np.clip(out, 0.0, 1.0) if clamp else out


def _rgb_to_hsv(rgb: np.ndarray) -> np.ndarray:
    r, g, b = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    cmax = np.max(rgb, axis=1)
    cmin = np.min(rgb, axis=1)
    delta = cmax - cmin
    v = cmax
    s = np.where(cmax > 0.0, delta / np.where(cmax > 0.0, cmax, 1.0), 0.0)
    safe = np.where(delta > 0.0, delta, 1.0)
    h = np.where(
        cmax == r,
        (g - b) / safe,
        np.where(cmax == g, 2.0 + (b - r) / safe, 4.0 + (r - g) / safe),
    )
    h = np.where(delta > 0.0, np.mod(h / 6.0, 1.0), 0.0)
    return np.stack([h, s, v], axis=1)


def _hsv_to_rgb(hsv: np.ndarray) -> np.ndarray:
    h, s, v = hsv[:, 0], hsv[:, 1], hsv[:, 2]
    h6 = np.mod(h, 1.0) * 6.0
    i = np.floor(h6).astype(np.int64) % 6
    f = h6 - np.floor(h6)
    p, q, t = v * (1.0 - s), v * (1.0 - s * f), v * (1.0 - s * (1.0 - f))
    table = np.stack(
        [
            np.stack([v, t, p], axis=1),
            np.stack([q, v, p], axis=1),
            np.stack([p, v, t], axis=1),
            np.stack([p, q, v], axis=1),
            np.stack([t, p, v], axis=1),
            np.stack([v, p, q], axis=1),
        ]
    )
    return table[i, np.arange(len(h))]


def hue_saturation_value(color, hue=0.5, saturation=1.0, value=1.0, factor=1.0) -> np.ndarray:
    """Blender's Hue/Saturation/Value node: the hue shifted by ``hue - 0.5`` (turns), the
    saturation scaled (clamped to [0, 1]), the value scaled, mixed with the input by ``factor``,
    negatives cut to 0. Inputs broadcast over ``(N,)``."""
    color = np.asarray(color, dtype=np.float64).reshape(-1, 3)
    hsv = _rgb_to_hsv(color)
    hsv[:, 0] = np.mod(hsv[:, 0] + np.asarray(hue, dtype=np.float64) + 0.5, 1.0)
    hsv[:, 1] = np.clip(hsv[:, 1] * np.asarray(saturation, dtype=np.float64), 0.0, 1.0)
    hsv[:, 2] = hsv[:, 2] * np.asarray(value, dtype=np.float64)
    f = np.asarray(factor, dtype=np.float64)
    f = f[:, None] if f.ndim else f
    out = f * _hsv_to_rgb(hsv) + (1.0 - f) * color
    return np.maximum(out, 0.0)


def invert(color, factor=1.0) -> np.ndarray:
    """Blender's Invert Color: ``lerp(c, 1 - c, factor)``."""
    color = np.asarray(color, dtype=np.float64)
    f = np.asarray(factor, dtype=np.float64)
    f = f[:, None] if f.ndim else f
    return color + f * (1.0 - 2.0 * color)


def gamma(color, exponent=1.0) -> np.ndarray:
    """Blender's Gamma node: ``c ** exponent`` for ``c > 0`` (others unchanged)."""
    color = np.asarray(color, dtype=np.float64)
    e = np.asarray(exponent, dtype=np.float64)
    e = e[:, None] if e.ndim else e
    return np.where(color > 0.0, np.maximum(color, 0.0) ** e, color)


def bright_contrast(color, bright=0.0, contrast=0.0) -> np.ndarray:
    """Blender's Brightness/Contrast: ``max(0, (1 + contrast) c + bright - contrast / 2)``."""
    color = np.asarray(color, dtype=np.float64)
    b = np.asarray(bright, dtype=np.float64)
    k = np.asarray(contrast, dtype=np.float64)
    b = b[:, None] if b.ndim else b
    k = k[:, None] if k.ndim else k
    a = 1.0 + k
    return np.maximum(a * color + (b - k * 0.5), 0.0)


def color_ramp(factor, positions, colors, interpolation: str = "LINEAR") -> np.ndarray:
    """Blender's Color Ramp (RGB colour mode): ``factor`` ``(N,)``; ``positions`` ``(K,)`` in
    ascending order with ``colors`` ``(K, 3)``; below the first stop its colour, above the last
    the last's. LINEAR and EASE (``3t^2 - 2t^3``) blend neighbours, CONSTANT holds the stop at
    or below. Other interpolations raise ValueError (the bridge warns)."""
    positions = np.asarray(positions, dtype=np.float64).ravel()
    colors = np.asarray(colors, dtype=np.float64).reshape(-1, 3)
    if len(positions) != len(colors) or not len(positions):
        raise ValueError("a colour ramp needs one colour per stop and at least one stop")
    order = np.argsort(positions, kind="stable")
    positions, colors = positions[order], colors[order]
    f = np.asarray(factor, dtype=np.float64).ravel()
    f = np.where(np.isfinite(f), f, 0.0)
    if len(positions) == 1:
        return np.repeat(colors[:1], len(f), axis=0)
    upper = np.clip(np.searchsorted(positions, f, side="right"), 1, len(positions) - 1)
    lower = upper - 1
    if interpolation == "CONSTANT":
        index = np.clip(np.searchsorted(positions, f, side="right") - 1, 0, len(positions) - 1)
        return colors[index]
    if interpolation not in ("LINEAR", "EASE"):
        raise ValueError(
            f"colour ramp interpolation {interpolation!r} is not evaluated (LINEAR, EASE, CONSTANT)"
        )
    span = positions[upper] - positions[lower]
    t = np.clip((f - positions[lower]) / np.where(span > 0.0, span, 1.0), 0.0, 1.0)
    if interpolation == "EASE":
        t = t * t * (3.0 - 2.0 * t)
    out = colors[lower] + t[:, None] * (colors[upper] - colors[lower])
    out[f <= positions[0]] = colors[0]
    out[f >= positions[-1]] = colors[-1]
    return out


def separate_color(color, mode: str = "RGB") -> np.ndarray:
    """Separate Color's three outputs ``(N, 3)`` (columns Red, Green, Blue; or Hue, Saturation,
    Value in HSV mode) of ``color`` ``(N, 3)``. Other modes (HSL) raise ValueError."""
    rgb = np.asarray(color, dtype=np.float64).reshape(-1, 3)
    if mode == "RGB":
        return rgb.copy()
    if mode == "HSV":
        return _rgb_to_hsv(rgb)
    raise ValueError(f"Separate Color mode {mode!r} is not evaluated (RGB, HSV)")


#: Math node operations :func:`math` evaluates.
MATH_OPERATIONS = ("ADD", "SUBTRACT", "MULTIPLY", "DIVIDE", "POWER", "MINIMUM", "MAXIMUM")


def math(operation: str, a, b, *, clamp: bool = False) -> np.ndarray:
    """Blender's Math node on factors ``(N,)`` (:data:`MATH_OPERATIONS`; others raise
    ValueError): a division by 0 gives 0, a negative base to a non-integer power 0; ``clamp``
    limits the result to [0, 1]."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if operation == "ADD":
        out = a + b
    elif operation == "SUBTRACT":
        out = a - b
    elif operation == "MULTIPLY":
        out = a * b
    elif operation == "DIVIDE":
        out = np.divide(a, b, out=np.zeros(np.broadcast(a, b).shape), where=b != 0.0)
    elif operation == "POWER":
        integral = np.floor(b) == b
        ok = (a >= 0.0) | integral
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            out = np.where(ok, np.power(np.where(ok, a, 1.0), b), 0.0)
        out = np.where(np.isfinite(out), out, 0.0)
    elif operation == "MINIMUM":
        out = np.minimum(a, b)
    elif operation == "MAXIMUM":
        out = np.maximum(a, b)
    else:
        raise ValueError(f"Math operation {operation!r} is not evaluated ({', '.join(MATH_OPERATIONS)})")
    return np.clip(out, 0.0, 1.0) if clamp else out
