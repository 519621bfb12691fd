"""Loading environment maps: OpenEXR and Radiance HDR files, Blender image pixels, sanitizing.

References
----------
- OpenEXR through the ``OpenEXR`` Python bindings (Academy Software Foundation, 3.x API).
- Radiance RGBE ("HDR") format: Ward, "Real Pixels", Graphics Gems II, 1991, and the Radiance
  file-format notes (header, ``-Y H +X W`` resolution line, new-style run-length scanlines).

All loaders return ``(H, W, 3)`` float32 linear RGB with row 0 at the **top** of the image (+Z
for an equirectangular map), the layout :func:`prt_addon.sh.project_equirect` expects.
"""

from __future__ import annotations

import os
import re
import warnings

import numpy as np

__all__ = ["EnvmapWarning", "load", "load_exr", "load_hdr", "from_blender_pixels", "sanitize"]


class EnvmapWarning(UserWarning):
    """Something in an environment map was repaired (the message says what and how much)."""


def load(path, *, sanitize_pixels: bool = True) -> np.ndarray:
    """Read an environment map.

    Parameters
    ----------
    path : str or os.PathLike
        An OpenEXR (``.exr``) or Radiance HDR (``.hdr``, ``.pic``) file; the type is taken from
        the file's magic bytes, not its extension.
    sanitize_pixels : bool
        Replace NaN, infinite and negative values by 0 with an :class:`EnvmapWarning` that counts
        them (default). With False they are returned as read.

    Returns
    -------
    (H, W, 3) ndarray of float32
        Linear RGB, row 0 at the top.

    Raises
    ------
    FileNotFoundError
        When the file does not exist.
    ValueError
        When the file is not a readable EXR or HDR image (the message names the file and why).
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"environment map not found: {path}")
    with open(path, "rb") as handle:
        magic = handle.read(10)
    if magic[:4] == b"\x76\x2f\x31\x01":
        image = load_exr(path)
    elif magic.startswith(b"#?"):
        image = load_hdr(path)
    else:
        raise ValueError(f"{path}: not an OpenEXR or Radiance HDR file (unknown magic bytes {magic[:4]!r})")
    if sanitize_pixels:
        image, _ = sanitize(image, name=path)
    return image


def _pick_channels(names: list[str], path: str) -> tuple[list[str], bool]:
    """Channel names for R, G, B (or a luminance ``Y``), and whether it is grey."""
    # Layered names ("ViewLayer.Combined.R") end in the channel letter; take the first layer
    # that has all of R, G, B.
    layers: dict[str, set[str]] = {}
    for name in names:
        prefix, _, letter = name.rpartition(".")
        layers.setdefault(prefix, set()).add(letter)
    for prefix in sorted(layers, key=lambda p: (p != "", len(p), p)):
        letters = layers[prefix]
        join = (prefix + ".") if prefix else ""
        if {"R", "G", "B"} <= letters:
            return [join + "R", join + "G", join + "B"], False
        if "Y" in letters:
            return [join + "Y"], True
    raise ValueError(f"{path}: no R, G, B or Y channels (found {', '.join(sorted(names)) or 'none'})")


def load_exr(path) -> np.ndarray:
    """Read an OpenEXR file's RGB (or luminance Y, copied to RGB) as ``(H, W, 3)`` float32.

    Channel names ``R/G/B``, ``RGBA``, layered ``Layer.R`` ... and ``Y`` are understood; alpha and
    other channels are ignored. Half, float and uint channels are converted to float32.
    """
    path = os.fspath(path)
    try:
        import OpenEXR
    except ImportError as exc:  # pragma: no cover - the add-on bundles the wheel
        raise ValueError(f"{path}: the OpenEXR package is not installed ({exc})") from exc
    try:
        with OpenEXR.File(path, separate_channels=True) as exr:
            header = exr.header()
            channels = {name: ch.pixels for name, ch in exr.channels().items()}
    except Exception as exc:
        raise ValueError(f"{path}: unreadable OpenEXR file ({exc})") from exc
    data_window, display_window = header.get("dataWindow"), header.get("displayWindow")
    if data_window is not None and display_window is not None:
        if not all(
            np.array_equal(np.asarray(a), np.asarray(b))
            for a, b in zip(data_window, display_window, strict=True)
        ):
            raise ValueError(
                f"{path}: cropped EXR (data window {data_window} differs from display window {display_window})"
            )
    picked, grey = _pick_channels(list(channels), path)
    planes = [np.asarray(channels[name], dtype=np.float32) for name in picked]
    if grey:
        planes = planes * 3
    image = np.stack(planes, axis=-1)
    if image.ndim != 3 or image.shape[0] < 1 or image.shape[1] < 1:
        raise ValueError(f"{path}: empty image")
    return np.ascontiguousarray(image)


_RES_LINE = re.compile(rb"^-Y (\d+) \+X (\d+)$")


def load_hdr(path) -> np.ndarray:
    """Read a Radiance RGBE file (flat or run-length encoded) as ``(H, W, 3)`` float32.

    Only the standard orientation ``-Y H +X W`` (rows top to bottom) is accepted. An
    ``EXPOSURE=`` line in the header is divided out, so values are radiance as recorded.
    """
    path = os.fspath(path)
    with open(path, "rb") as handle:
        data = handle.read()
    pos, exposure = 0, 1.0
    lines = []
    while True:
        end = data.find(b"\n", pos)
        if end < 0:
            raise ValueError(f"{path}: truncated Radiance header")
        line = data[pos:end].strip()
        pos = end + 1
        if not line and lines:
            break
        lines.append(line)
        if line.startswith(b"FORMAT=") and line != b"FORMAT=32-bit_rle_rgbe":
            raise ValueError(f"{path}: unsupported Radiance format {line.decode(errors='replace')}")
        if line.startswith(b"EXPOSURE="):
            exposure *= float(line.split(b"=", 1)[1])
    end = data.find(b"\n", pos)
    match = _RES_LINE.match(data[pos:end].strip()) if end >= 0 else None
    if match is None:
        raise ValueError(f"{path}: unsupported or missing resolution line (only '-Y H +X W' is read)")
    height, width = int(match[1]), int(match[2])
    if height < 1 or width < 1:
        raise ValueError(f"{path}: empty image ({width}x{height})")
    body = np.frombuffer(data, dtype=np.uint8, offset=end + 1)
    rgbe = _decode_rgbe(body, height, width, path)
    mantissa = rgbe[..., :3].astype(np.float32)
    exponent = rgbe[..., 3].astype(np.int32)
    # value = mantissa * 2^(e - 128) / 256, as Blender's own reader decodes it (Ward's original
    # adds 0.5 to the mantissa; matching Blender keeps PRT and Cycles on the same pixels).
    scale = np.where(exponent == 0, 0.0, np.ldexp(1.0, exponent - 136)).astype(np.float32)
    image = mantissa * scale[..., None]
    image[exponent == 0] = 0.0
    return image / np.float32(exposure)


def _decode_rgbe(body: np.ndarray, height: int, width: int, path: str) -> np.ndarray:
    out = np.empty((height, width, 4), dtype=np.uint8)
    pos = 0
    n = len(body)
    for row in range(height):
        rle = (
            8 <= width < 32768
            and pos + 4 <= n
            and body[pos] == 2
            and body[pos + 1] == 2
            and not body[pos + 2] & 0x80
        )
        if not rle:  # flat scanline (old-style RLE is not supported)
            chunk = body[pos : pos + 4 * width]
            if len(chunk) < 4 * width:
                raise ValueError(f"{path}: truncated pixel data at row {row}")
            out[row] = chunk.reshape(width, 4)
            pos += 4 * width
            continue
        if (int(body[pos + 2]) << 8 | int(body[pos + 3])) != width:
            raise ValueError(f"{path}: scanline {row} has the wrong width")
        pos += 4
        for channel in range(4):
            col = 0
            line = out[row, :, channel]
            while col < width:
                if pos >= n:
                    raise ValueError(f"{path}: truncated run-length data at row {row}")
                count = int(body[pos])
                pos += 1
                if count > 128:  # a run of one value
                    count -= 128
                    if col + count > width or pos >= n:
                        raise ValueError(f"{path}: bad run-length data at row {row}")
                    line[col : col + count] = body[pos]
                    pos += 1
                else:  # a literal stretch
                    if count == 0 or col + count > width or pos + count > n:
                        raise ValueError(f"{path}: bad run-length data at row {row}")
                    line[col : col + count] = body[pos : pos + count]
                    pos += count
                col += count
    return out


def from_blender_pixels(pixels, width: int, height: int, channels: int = 4) -> np.ndarray:
    """Turn a Blender ``Image.pixels`` buffer into ``(H, W, 3)`` float32, row 0 at the top.

    Blender stores rows bottom-up, ``channels`` floats per pixel (RGBA normally); alpha is
    dropped and a 1- or 2-channel image is treated as grey.
    """
    flat = np.asarray(pixels, dtype=np.float32)
    if flat.size != width * height * channels:
        raise ValueError(f"pixel buffer has {flat.size} values, expected {width}x{height}x{channels}")
    image = flat.reshape(height, width, channels)[::-1]
    rgb = np.repeat(image[..., :1], 3, axis=-1) if channels < 3 else image[..., :3]
    return np.ascontiguousarray(rgb)


def sanitize(image, *, name: str = "environment map") -> tuple[np.ndarray, int]:
    """Replace NaN, infinite and negative values by 0.

    Returns
    -------
    (image, count)
        A float32 copy (or the input when nothing was wrong) and the number of values replaced.
        When ``count > 0`` an :class:`EnvmapWarning` says how many and of which kind.
    """
    img = np.asarray(image, dtype=np.float32)
    nan = np.isnan(img)
    inf = np.isinf(img)
    neg = img < 0  # False for NaN; True for -inf
    bad = nan | inf | neg
    count = int(bad.sum())
    if count:
        img = np.where(bad, np.float32(0.0), img)
        kinds = ", ".join(
            f"{n} {kind}"
            for n, kind in (
                (int(nan.sum()), "NaN"),
                (int(inf.sum()), "infinite"),
                (int((neg & ~inf).sum()), "negative"),
            )
            if n
        )
        warnings.warn(f"{name}: replaced {count} values by 0 ({kinds})", EnvmapWarning, stacklevel=2)
    return img, count
