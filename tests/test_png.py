"""PNG encoding in the C core (core/png.c through pipeline.formats.png.PngStream / png_bytes) and the
pyramid's group-by-group decoding: files that OpenImageIO (libpng) and zlib read back exactly,
the same bytes for any stripe split and thread count, runs coded compactly, corrupt data refused."""
import struct
import zlib

import numpy as np
import pytest

from pipeline.formats import image as images, png as png_format
from pipeline.errors import InputError
from pipeline.formats.png import PngStream, png_bytes
from pipeline.formats.image import iter_stripes, read_image


def _chunks(data: bytes):
    pos, out = 8, []
    while pos < len(data):
        n = struct.unpack(">I", data[pos:pos + 4])[0]
        out.append((data[pos + 4:pos + 8], data[pos + 8:pos + 8 + n]))
        pos += 12 + n
    return out


def _inflate(data: bytes) -> bytes:
    """The zlib stream of a PNG's IDAT chunks, inflated by zlib (checks the Adler-32 too)."""
    return zlib.decompress(b"".join(d for k, d in _chunks(data) if k == b"IDAT"))


def images_to_test():
    rng = np.random.default_rng(7)
    flat = np.zeros((300, 700, 4), np.uint8)
    flat[50:60, 100:600] = 255
    flat[::7, ::3] = 9
    smooth = (np.linspace(0, 40, 2048)[None, :, None] + rng.integers(0, 2, (90, 2048, 3))
              ).astype(np.uint8)
    return {
        "random_rgb": rng.integers(0, 256, (37, 53, 3), dtype=np.uint8),     # stored blocks
        "random_wide": rng.integers(0, 256, (3, 40000, 3), dtype=np.uint8),  # > 64 KiB rows
        "flat_rgba": flat,
        "one_pixel": np.array([[[5]]], np.uint8),
        "grey_alpha": np.full((5, 1000, 2), 7, np.uint8),
        "rgb16": rng.integers(0, 65536, (20, 30, 3), dtype=np.uint16),
        "smooth_dithered": smooth,
    }


@pytest.mark.parametrize("name", list(images_to_test()))
def test_png_reads_back_exactly_with_libpng_and_zlib(tmp_path, name):
    img = images_to_test()[name]
    data = png_bytes(img)
    path = tmp_path / "a.png"
    path.write_bytes(data)
    back = read_image(path)                                      # OpenImageIO, i.e. libpng
    assert back.dtype == img.dtype and back.shape == img.shape and (back == img).all()
    raw = np.frombuffer(_inflate(data), np.uint8)                # zlib, Adler-32 checked
    h, w, c = img.shape
    assert raw.size == h * (1 + w * c * img.dtype.itemsize)
    ours = np.concatenate(list(iter_stripes(path, 7)))           # the pyramid's decoder
    assert ours.dtype == img.dtype and (ours == img).all()


def test_bytes_do_not_depend_on_stripe_split_or_threads(tmp_path):
    import io
    rng = np.random.default_rng(1)
    img = (np.linspace(0, 90, 3000)[None, :, None] + rng.integers(0, 3, (211, 3000, 3))
           ).astype(np.uint8)
    want = png_bytes(img)
    for threads, cuts in ((1, [211]), (3, [1, 2, 50, 158]), (2, [17] * 12 + [7]), (8, [100, 111])):
        f = io.BytesIO()
        png = PngStream(f, 211, 3000, 3, threads=threads)
        j = 0
        for n in cuts:
            png.write(img[j:j + n])
            j += n
        png.finish()
        assert f.getvalue() == want, (threads, cuts)
    assert len(_chunks(want)) > 5                                # several groups were made


def test_runs_are_coded_compactly_and_noise_is_no_larger_than_stored():
    black = np.zeros((512, 2048, 3), np.uint8)
    assert len(png_bytes(black)) < black.nbytes / 200
    noise = np.random.default_rng(2).integers(0, 256, (256, 1024, 3), dtype=np.uint8)
    assert len(png_bytes(noise)) < noise.nbytes * 1.01


def test_corrupt_group_is_refused_and_foreign_png_is_read(tmp_path):
    img = np.random.default_rng(3).integers(0, 40, (400, 1000, 3), dtype=np.uint8)
    data = bytearray(png_bytes(img))
    path = tmp_path / "bad.png"
    data[len(data) // 2] ^= 0x55                                  # inside a group's IDAT
    path.write_bytes(bytes(data))
    with pytest.raises(InputError):
        list(iter_stripes(path, 64))
    import OpenImageIO as oiio                                    # a PNG from libpng: no groups
    other = tmp_path / "libpng.png"
    out = oiio.ImageOutput.create(str(other))
    assert out.open(str(other), oiio.ImageSpec(1000, 400, 3, oiio.UINT8))
    out.write_image(img)
    out.close()
    assert (np.concatenate(list(iter_stripes(other, 64))) == img).all()


def test_unfilter_undoes_every_png_filter():
    """gaepsi_png_unfilter against a numpy transcription of PNG's five filters."""
    from pipeline import _core
    rng = np.random.default_rng(4)
    rows, rowbytes, bpp = 6, 30, 3
    raw = rng.integers(0, 256, (rows, rowbytes), dtype=np.uint8)
    filtered = np.zeros((rows, rowbytes + 1), np.uint8)
    for j in range(rows):
        ftype = j % 5
        filtered[j, 0] = ftype
        up = raw[j - 1].astype(int) if j else np.zeros(rowbytes, int)
        for i in range(rowbytes):
            a = int(raw[j, i - bpp]) if i >= bpp else 0
            b, c = int(up[i]), (int(up[i - bpp]) if i >= bpp else 0)
            p = a + b - c
            paeth = a if abs(p - a) <= abs(p - b) and abs(p - a) <= abs(p - c) else (
                b if abs(p - b) <= abs(p - c) else c)
            pred = (0, a, b, (a + b) // 2, paeth)[ftype]
            filtered[j, 1 + i] = (int(raw[j, i]) - pred) & 255
    out = np.empty_like(raw)
    lib = _core.lib()
    code = lib.gaepsi_png_unfilter(_core.ptr(filtered, "uint8_t *"), rows, rowbytes, bpp,
                                   _core.ffi.NULL, _core.ptr(out, "uint8_t *"))
    assert code == lib.GAEPSI_OK and (out == raw).all()
    filtered[2, 0] = 9
    assert lib.gaepsi_png_unfilter(_core.ptr(filtered, "uint8_t *"), rows, rowbytes, bpp,
                                   _core.ffi.NULL, _core.ptr(out, "uint8_t *")) == lib.GAEPSI_EINPUT


def test_frames_are_written_in_groups_the_decoder_reads_without_libdeflate(tmp_path, monkeypatch):
    img = np.random.default_rng(5).integers(0, 9, (300, 500, 3), dtype=np.uint8)
    path = tmp_path / "f.png"
    images.write_image(path, img)
    monkeypatch.setattr(png_format, "_libdeflate", lambda: None)      # the OpenImageIO fallback
    assert (np.concatenate(list(iter_stripes(path, 100))) == img).all()
