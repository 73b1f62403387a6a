"""reconstruction/exr.py's own decoder of scanline FLOAT EXRs against the OpenEXR
library, bit for bit, on every layout it takes, and its fallback for the others."""
from __future__ import annotations

import numpy as np
import OpenEXR
import pytest

from blender import exrmeta
from prs_mocap.reconstruction import exr


def _ir_image(rng: np.random.Generator, H: int = 70, W: int = 53) -> np.ndarray:
    """(H, W, 3) float32: black with a few bright discs and faint noise bands, like a render."""
    img = np.zeros((H, W, 3), np.float32)
    yy, xx = np.mgrid[:H, :W]
    for _ in range(3):
        cy, cx, r = rng.uniform(0, H), rng.uniform(0, W), rng.uniform(2, 6)
        img[(yy - cy) ** 2 + (xx - cx) ** 2 < r * r] += rng.uniform(0.2, 3.0, 3).astype(np.float32)
    img[20:23] += rng.uniform(0, 0.004, (3, W, 3)).astype(np.float32)
    img[5, 7] = -0.0                          # a sign bit alone must survive too
    return img


def _library(path) -> dict[str, np.ndarray]:
    with OpenEXR.File(str(path), separate_channels=True) as f:
        return {k: np.asarray(v.pixels) for k, v in f.channels().items()}


def _same_bits(a: dict, b: dict) -> bool:
    return set(a) == set(b) and all(np.array_equal(a[k].view(np.uint32), b[k].view(np.uint32)) for k in a)


@pytest.mark.parametrize("compression", ["NO_COMPRESSION", "ZIPS_COMPRESSION", "ZIP_COMPRESSION"])
def test_library_written_files_decode_bit_for_bit(tmp_path, compression):
    rng = np.random.default_rng(3)
    img = _ir_image(rng)
    path = tmp_path / "a.exr"
    header = {"compression": getattr(OpenEXR, compression), "type": OpenEXR.scanlineimage}
    chans = {"R": img[..., 0].copy(), "G": img[..., 1].copy(), "B": img[..., 2].copy()}
    with OpenEXR.File(header, chans) as f:
        f.write(str(path))
    fast = exr._read_scanline_float(path.read_bytes())
    assert fast is not None and _same_bits(fast[0], _library(path))


def test_render_composites_decode_bit_for_bit(tmp_path):
    """The composites blender/render.py writes (exrmeta.write_rgb), black chunks and lit ones,
    several images so that the cache of black chunks is exercised."""
    rng = np.random.default_rng(5)
    for k in range(4):
        path = tmp_path / f"c{k}.exr"
        exrmeta.write_rgb(str(path), _ir_image(rng, 493, 659))
        fast = exr._read_scanline_float(path.read_bytes())
        assert fast is not None and _same_bits(fast[0], _library(path))
        img = exr.read_exr(path)
        lib = _library(path)
        assert np.array_equal(img.view(np.uint32), ((lib["R"] + lib["G"] + lib["B"]) / np.float32(3.0)).view(np.uint32))
        # the lines it reports unlit are all zero in the file
        assert not np.any(np.stack([lib[c] for c in "RGB"])[:, ~fast[1]].view(np.uint32))


def test_other_layouts_fall_back_to_the_library(tmp_path):
    rng = np.random.default_rng(7)
    img = _ir_image(rng)[..., 0].copy()
    path = tmp_path / "piz.exr"
    with OpenEXR.File({"compression": OpenEXR.PIZ_COMPRESSION, "type": OpenEXR.scanlineimage}, {"Y": img}) as f:
        f.write(str(path))
    assert exr._read_scanline_float(path.read_bytes()) is None
    assert np.array_equal(exr.read_exr(path).view(np.uint32), img.view(np.uint32))


def test_truncated_file_is_a_clear_error(tmp_path):
    path = tmp_path / "cut.exr"
    exrmeta.write_rgb(str(path), _ir_image(np.random.default_rng(9), 64, 48))
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(exr.ExrError, match="cut.exr"):
        exr.read_exr(path, what="capture 'x' camera 'cam1'")


def test_bad_files_are_errors_naming_them_and_decoder_bugs_propagate(tmp_path, monkeypatch):
    """A corrupt chunk and a file that is no EXR are ExrErrors naming the file; an exception
    of the decoder itself (here a TypeError planted in it) is not caught."""
    path = tmp_path / "bad.exr"
    exrmeta.write_rgb(str(path), _ir_image(np.random.default_rng(11), 64, 48))
    data = bytearray(path.read_bytes())
    data[-40:] = bytes(40)                    # the last chunk's zlib stream zeroed
    path.write_bytes(bytes(data))
    assert exr._read_scanline_float(bytes(data)) is None
    with pytest.raises(exr.ExrError, match=r"capture 'x' camera 'cam1' \(.*bad.exr\): cannot read EXR"):
        exr.read_exr(path, what="capture 'x' camera 'cam1'")
    junk = tmp_path / "junk.exr"
    junk.write_bytes(b"not an image" * 10)
    with pytest.raises(exr.ExrError, match="junk.exr: cannot read EXR"):
        exr.read_exr(junk)
    good = tmp_path / "good.exr"
    exrmeta.write_rgb(str(good), _ir_image(np.random.default_rng(12), 64, 48))

    def planted(*_a):
        raise TypeError("a decoder bug")
    monkeypatch.setattr(exr, "_unzip", planted)
    with pytest.raises(TypeError, match="a decoder bug"):
        exr.read_exr(good)
