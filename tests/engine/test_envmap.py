"""Environment-map loading and sanitizing (engine only, no bpy)."""

import math
import warnings

import numpy as np
import pytest
from helpers import bundled_hdris

from prt_addon import envmap, sh

OpenEXR = pytest.importorskip("OpenEXR")
RNG = np.random.default_rng(11)


def write_exr(path, channels):
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, channels) as exr:
        exr.write(str(path))


@pytest.fixture
def rgb():
    return RNG.uniform(0.0, 4.0, size=(6, 12, 3)).astype(np.float32)


@pytest.mark.parametrize("layout", ["RGB", "RGBA", "separate", "layered", "half"])
def test_exr_channel_layouts(tmp_path, rgb, layout):
    path = tmp_path / f"{layout}.exr"
    if layout == "RGB":
        write_exr(path, {"RGB": rgb})
    elif layout == "RGBA":
        write_exr(path, {"RGBA": np.concatenate([rgb, np.ones_like(rgb[..., :1])], -1)})
    elif layout == "separate":
        write_exr(
            path,
            {
                "R": rgb[..., 0].copy(),
                "G": rgb[..., 1].copy(),
                "B": rgb[..., 2].copy(),
                "A": np.ones_like(rgb[..., 0]),
            },
        )
    elif layout == "layered":  # Blender's multilayer naming
        write_exr(
            path,
            {f"ViewLayer.Combined.{c}": rgb[..., i].copy() for i, c in enumerate("RGB")}
            | {"ViewLayer.Depth.Z": rgb[..., 0].copy()},
        )
    else:
        write_exr(path, {"RGB": rgb.astype(np.float16)})
    image = envmap.load(path)
    assert image.shape == (6, 12, 3) and image.dtype == np.float32
    np.testing.assert_allclose(image, rgb, rtol=1e-3 if layout == "half" else 0)


def test_exr_luminance_only_becomes_grey(tmp_path, rgb):
    path = tmp_path / "y.exr"
    write_exr(path, {"Y": rgb[..., 0].copy()})
    image = envmap.load(path)
    np.testing.assert_array_equal(image, np.repeat(rgb[..., :1], 3, axis=-1))


def test_exr_without_colour_channels_is_a_clear_error(tmp_path, rgb):
    path = tmp_path / "depth.exr"
    write_exr(path, {"Z": rgb[..., 0].copy()})
    with pytest.raises(ValueError, match=r"depth\.exr: no R, G, B or Y channels \(found Z\)"):
        envmap.load(path)


def encode_rgbe(image):
    """Test-side RGBE encoder (Ward's format), independent of the loader."""
    peak = image.max(axis=-1)
    mantissa, exponent = np.frexp(peak)
    scale = np.where(peak > 1e-32, mantissa * 256.0 / np.maximum(peak, 1e-38), 0.0)
    out = np.zeros(image.shape[:2] + (4,), dtype=np.uint8)
    out[..., :3] = np.clip(np.floor(image * scale[..., None]), 0, 255)
    out[..., 3] = np.where(peak > 1e-32, exponent + 128, 0)
    return out


def rle_scanline(channel):
    out = bytearray()
    i = 0
    while i < len(channel):
        run = 1
        while i + run < len(channel) and run < 127 and channel[i + run] == channel[i]:
            run += 1
        if run >= 3:
            out += bytes([128 + run, channel[i]])
            i += run
        else:
            j = i
            while (
                j < len(channel)
                and j - i < 128
                and not (j + 2 < len(channel) and channel[j] == channel[j + 1] == channel[j + 2])
            ):
                j += 1
            out += bytes([j - i]) + bytes(channel[i:j])
            i = j
    return bytes(out)


def write_hdr(path, image, *, rle, exposure=None):
    rgbe = encode_rgbe(image)
    h, w = image.shape[:2]
    header = b"#?RADIANCE\n# test\nFORMAT=32-bit_rle_rgbe\n" + (
        f"EXPOSURE={exposure}\n".encode() if exposure else b""
    )
    body = bytearray(header + b"\n" + f"-Y {h} +X {w}\n".encode())
    for row in rgbe:
        if rle:
            body += bytes([2, 2, w >> 8, w & 255])
            for c in range(4):
                body += rle_scanline(row[:, c])
        else:
            body += row.tobytes()
    path.write_bytes(bytes(body))


@pytest.mark.parametrize("rle", [False, True])
def test_hdr_round_trip(tmp_path, rle):
    image = RNG.uniform(0.0, 50.0, size=(9, 40, 3)).astype(np.float32)
    image[2, 5:30] = [1.0, 2.0, 3.0]  # runs for the RLE encoder
    image[3, :] = 0.0
    path = tmp_path / "map.hdr"
    write_hdr(path, image, rle=rle)
    loaded = envmap.load(path)
    assert loaded.shape == image.shape
    # RGBE shares one exponent per pixel: the step is at most (pixel peak) / 128.
    step = image.max(axis=-1, keepdims=True) / 128
    assert np.all(np.abs(loaded - image) <= step + 1e-7)
    assert np.all(loaded[3] == 0.0)


def test_hdr_exposure_is_divided_out(tmp_path):
    image = np.full((2, 8, 3), 4.0, dtype=np.float32)
    path = tmp_path / "exposed.hdr"
    write_hdr(path, image, rle=False, exposure=2.0)
    np.testing.assert_allclose(envmap.load(path), 2.0, rtol=1 / 128)


def test_hdr_bad_files(tmp_path):
    path = tmp_path / "flipped.hdr"
    path.write_bytes(b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n+Y 2 +X 2\n" + bytes(16))
    with pytest.raises(ValueError, match="resolution line"):
        envmap.load(path)
    path.write_bytes(b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y 4 +X 4\n" + bytes(10))
    with pytest.raises(ValueError, match="truncated"):
        envmap.load(path)


def test_missing_and_unreadable_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.exr"):
        envmap.load(tmp_path / "nope.exr")
    text = tmp_path / "notes.exr"
    text.write_text("not an image")
    with pytest.raises(ValueError, match=r"notes\.exr: not an OpenEXR or Radiance HDR file"):
        envmap.load(text)
    broken = tmp_path / "broken.exr"
    broken.write_bytes(b"\x76\x2f\x31\x01" + bytes(20))
    with pytest.raises(ValueError, match=r"broken\.exr: unreadable OpenEXR file"):
        envmap.load(broken)


def test_bad_pixels_are_sanitized_with_a_count(tmp_path, rgb):
    rgb[0, 0] = [np.nan, np.inf, -2.0]
    rgb[1, 1, 0] = -np.inf
    path = tmp_path / "bad.exr"
    write_exr(path, {"RGB": rgb})
    with pytest.warns(
        envmap.EnvmapWarning, match=r"bad\.exr: replaced 4 values by 0 \(1 NaN, 2 infinite, 1 negative\)"
    ):
        image = envmap.load(path)
    assert np.isfinite(image).all() and (image >= 0).all()
    assert image[0, 0].tolist() == [0, 0, 0] and image[1, 1, 0] == 0
    np.testing.assert_array_equal(image[2:], rgb[2:])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        raw = envmap.load(path, sanitize_pixels=False)
    assert np.isnan(raw[0, 0, 0])


def test_all_zero_map_projects_to_zero_and_says_why_no_lmax():
    from prt_addon.bases import bandlimit

    black = np.zeros((8, 16, 3), dtype=np.float32)
    assert np.all(sh.project_equirect(black, 4) == 0)
    with pytest.raises(ValueError, match="black"):
        bandlimit.choose_lmax(black)


def test_blender_pixel_buffers_are_flipped_to_top_down():
    h, w = 3, 4
    rgba = np.arange(h * w * 4, dtype=np.float32).reshape(h, w, 4)  # bottom-up, as Blender stores it
    image = envmap.from_blender_pixels(rgba.ravel(), w, h, 4)
    np.testing.assert_array_equal(image, rgba[::-1, :, :3])
    grey = envmap.from_blender_pixels(np.arange(h * w, dtype=np.float32), w, h, 1)
    assert grey.shape == (h, w, 3) and np.all(grey[..., 0] == grey[..., 2])
    with pytest.raises(ValueError, match="expected 4x3x4"):
        envmap.from_blender_pixels(np.zeros(5), w, h, 4)


def test_bundled_hdris_load():
    maps = bundled_hdris()
    assert sorted(maps) == ["city", "courtyard", "forest", "interior", "night", "studio", "sunrise", "sunset"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", envmap.EnvmapWarning)  # a few tiny negative values in some maps
        city = envmap.load(maps["city"])
    assert city.shape == (512, 1024, 3) and city.dtype == np.float32
    assert city.max() > 3e4  # the sun
    mean = sh.project_equirect(city, 0)[0] / math.sqrt(4 * math.pi)
    assert 0.05 < mean.mean() < 2.0
