"""Reading and writing files: native types, round trips, layouts, ranges, and every failure path."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest

import heightrecon as hr
from heightrecon import io
from heightrecon.conventions import as_convention
from heightrecon.data import bricks_paths
from heightrecon.surfaces import gaussian_bumps, sinusoid


def _heights(shape=(20, 24)):
    return np.asarray(gaussian_bumps(shape), np.float64)


def _normals(shape=(20, 24), disc=None):
    disc = disc or hr.Discretization("centred", "wrap", 2.0)
    return np.asarray(hr.normals_from_height(np.asarray(sinusoid(shape)), disc), np.float64)


def _oiio_write(path, pixels, attributes=None):
    """Write with OpenImageIO directly (an outside tool's file), default colour handling."""
    h, w, c = pixels.shape
    spec = oiio.ImageSpec(w, h, c, io._OIIO_TYPES[pixels.dtype])
    for k, v in (attributes or {}).items():
        spec.attribute(k, v)
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), spec)
    assert out.write_image(pixels)
    assert out.close()


def _files(folder):
    return sorted(p.name for p in Path(folder).iterdir())


# ---------------------------------------------------------------------------------------------
# Native pixel types


@pytest.mark.parametrize(
    "suffix, dtype",
    [
        (".png", np.uint8),
        (".png", np.uint16),
        (".tif", np.uint8),
        (".tif", np.uint16),
        (".tif", np.float32),
        (".exr", np.float16),
        (".exr", np.float32),
        (".npy", np.uint8),
        (".npy", np.float64),
    ],
)
@pytest.mark.parametrize("channels", [1, 2, 3, 4])
def test_pixels_round_trip_at_native_type(tmp_path, suffix, dtype, channels):
    rng = np.random.default_rng(channels)
    if np.dtype(dtype).kind == "u":
        pixels = rng.integers(0, np.iinfo(dtype).max, (9, 13, channels), endpoint=True).astype(dtype)
    else:
        pixels = rng.uniform(-1, 1, (9, 13, channels)).astype(dtype)
    path = io.write_image(tmp_path / f"a{suffix}", pixels)
    back = io.read_image(path)
    assert back.dtype == pixels.dtype
    assert back.shape == (9, 13, channels)
    np.testing.assert_array_equal(back, pixels)


def test_two_dimensional_array_is_written_as_one_channel(tmp_path):
    pixels = np.arange(6 * 7, dtype=np.uint16).reshape(6, 7) * 1000
    back = io.read_image(io.write_image(tmp_path / "a.png", pixels))
    assert back.shape == (6, 7, 1)
    np.testing.assert_array_equal(back[..., 0], pixels)


def test_written_png_carries_no_colour_chunks_and_a_normal_file_mode(tmp_path):
    path = io.write_image(tmp_path / "a.png", np.zeros((4, 4, 3), np.uint8))
    assert io._png_colour_chunks(path) == ()
    assert os.stat(path).st_mode & 0o777 == 0o666 & ~io._umask()


def test_partial_alpha_keeps_colour_as_stored(tmp_path):
    pixels = np.zeros((4, 4, 4), np.uint8)
    pixels[...] = (200, 100, 255, 128)
    _oiio_write(tmp_path / "a.png", pixels, {"oiio:UnassociatedAlpha": 1})
    np.testing.assert_array_equal(io.read_image(tmp_path / "a.png"), pixels)


@pytest.mark.parametrize("suffix, dtype", [(".png", np.float32), (".exr", np.uint8), (".tif", np.float64)])
def test_unstorable_pixel_type_is_refused(tmp_path, suffix, dtype):
    with pytest.raises(ValueError, match=f"{suffix} files store"):
        io.write_image(tmp_path / f"a{suffix}", np.zeros((4, 4, 3), dtype))
    assert _files(tmp_path) == []


# ---------------------------------------------------------------------------------------------
# Heights


@pytest.mark.parametrize("bits", [8, 16])
def test_height_png_round_trip_is_exact_at_its_precision(tmp_path, bits):
    h = _heights()
    written = io.write_height(tmp_path / "h.png", h, bits=bits)
    back = io.read_height(tmp_path / "h.png")
    np.testing.assert_array_equal(back.height, written.height)  # bit for bit
    assert back.offset == written.offset == h.min()
    assert back.scale == written.scale == pytest.approx((h.max() - h.min()) / (2**bits - 1), rel=1e-15)
    assert np.abs(back.height - h).max() <= written.scale / 2 * (1 + 1e-9)
    assert io.read_image(tmp_path / "h.png").dtype == (np.uint8 if bits == 8 else np.uint16)
    assert "recorded in the file" in back.source


@pytest.mark.parametrize("suffix", [".exr", ".tif", ".tiff"])
def test_height_float_round_trip_is_exact_in_float32(tmp_path, suffix):
    h = _heights()
    written = io.write_height(tmp_path / f"h{suffix}", h)
    back = io.read_height(tmp_path / f"h{suffix}")
    np.testing.assert_array_equal(back.height, h.astype(np.float32).astype(np.float64))
    np.testing.assert_array_equal(back.height, written.height)
    assert io.read_image(tmp_path / f"h{suffix}").dtype == np.float32


def test_height_npy_round_trip_keeps_float64(tmp_path):
    h = _heights()
    io.write_height(tmp_path / "h.npy", h)
    back = io.read_height(tmp_path / "h.npy")
    np.testing.assert_array_equal(back.height, h)
    assert np.load(tmp_path / "h.npy").dtype == np.float64


def test_flat_height_png(tmp_path):
    written = io.write_height(tmp_path / "h.png", np.full((5, 6), 0.25))
    np.testing.assert_array_equal(io.read_height(tmp_path / "h.png").height, np.full((5, 6), 0.25))
    assert written.scale == 1.0


def test_height_png_without_metadata_reads_as_unit_range(tmp_path):
    codes = np.array([[0, 65535], [32768, 1]], np.uint16)
    _oiio_write(tmp_path / "h.png", codes[..., None])
    back = io.read_height(tmp_path / "h.png")
    np.testing.assert_array_equal(back.height, codes / 65535)
    assert "no offset and scale recorded" in back.source


def test_height_from_colour_texture_is_the_seeds_intensity():
    texture_path, _ = bricks_paths()
    back = io.read_height(texture_path)
    rgb = io.read_image(texture_path)
    np.testing.assert_allclose(back.height, np.asarray(hr.intensity(rgb)), atol=1e-6)
    assert "intensity" in back.source


@pytest.mark.parametrize("suffix", [".exr", ".tif", ".npy"])
def test_unknown_heights_survive_float_files(tmp_path, suffix):
    h = np.array([[0.0, np.nan], [1.0, 2.0]])
    io.write_height(tmp_path / f"h{suffix}", h)
    np.testing.assert_array_equal(io.read_height(tmp_path / f"h{suffix}").height, h)


def test_unknown_or_infinite_heights_are_refused(tmp_path):
    with pytest.raises(ValueError, match=r"h\.png: a PNG cannot store unknown \(NaN\) heights"):
        io.write_height(tmp_path / "h.png", np.array([[0.0, np.nan], [1.0, 2.0]]))
    with pytest.raises(ValueError, match="infinite values"):
        io.write_height(tmp_path / "h.exr", np.array([[0.0, np.inf], [1.0, 2.0]]))
    np.save(tmp_path / "h.npy", np.array([[0.0, np.inf], [1.0, 2.0]]))
    with pytest.raises(ValueError, match=r"h\.npy: 1 height value\(s\) are infinite"):
        io.read_height(tmp_path / "h.npy")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["h.npy"]


# ---------------------------------------------------------------------------------------------
# Normal maps


@pytest.mark.parametrize("bits", [8, 16])
@pytest.mark.parametrize("rounding", ["truncate", "round"])
@pytest.mark.parametrize("suffix", [".png", ".tif"])
def test_normal_map_codes_round_trip_exactly(tmp_path, bits, rounding, suffix):
    n = _normals()
    path = io.write_normal_map(tmp_path / f"n{suffix}", n, bits=bits, rounding=rounding)
    stored = io.read_image(path)
    np.testing.assert_array_equal(stored, np.asarray(hr.encode(n, bits=bits, rounding=rounding)))
    nm = io.read_normal_map(path)
    assert (nm.bits, nm.rounding, nm.value_range, nm.layout) == (bits, rounding, "codes", "rgb")
    assert "recorded in the file" in nm.notes[0]
    np.testing.assert_allclose(nm.normals, n, atol=1.01 / (2**bits - 1))
    np.testing.assert_allclose(nm.normals, hr.decode(stored, rounding=rounding), atol=1e-6)


@pytest.mark.parametrize("value_range", ["unit", "signed"])
def test_normal_map_exr_round_trip_is_exact_in_float32(tmp_path, value_range):
    n = _normals()
    io.write_normal_map(tmp_path / "n.exr", n, value_range=value_range)
    stored = io.read_image(tmp_path / "n.exr")
    assert stored.dtype == np.float32
    expected = ((n + 1) / 2 if value_range == "unit" else n).astype(np.float32)
    np.testing.assert_array_equal(stored, expected)
    nm = io.read_normal_map(tmp_path / "n.exr")
    assert nm.value_range == value_range and nm.bits is None
    np.testing.assert_allclose(nm.normals, n, atol=2e-7)


def test_normal_map_npy_round_trip_is_exact(tmp_path):
    n = _normals()
    io.write_normal_map(tmp_path / "n.npy", n)
    nm = io.read_normal_map(tmp_path / "n.npy")
    np.testing.assert_array_equal(nm.normals, n)
    assert nm.value_range == "signed"


def test_half_exr_normal_map(tmp_path):
    n = _normals()
    io.write_image(tmp_path / "n.exr", ((n + 1) / 2).astype(np.float16))
    nm = io.read_normal_map(tmp_path / "n.exr")
    assert nm.dtype == "float16" and nm.value_range == "unit"
    np.testing.assert_allclose(nm.normals, n, atol=2e-3)


def test_float_range_override(tmp_path):
    n = _normals()
    pixels = ((n + 1) / 2).astype(np.float32)
    nm = io.normal_map_from_pixels(pixels, value_range="signed")
    np.testing.assert_array_equal(nm.normals, pixels.astype(np.float64))
    # A flat raw map is all in [0, 1] too; unit length tells the readings apart.
    flat = np.zeros((4, 4, 3), np.float32)
    flat[..., 2] = 1
    assert io.normal_map_from_pixels(flat).value_range == "signed"
    assert io.normal_map_from_pixels(flat * 0.5 + 0.5).value_range == "unit"


def test_convention_and_discretization_are_recorded_and_undone(tmp_path):
    conv = as_convention("y-x+z+")
    disc = conv.discretization("one-sided", "free", 3.0)
    n = np.asarray(hr.normals_from_height(np.asarray(sinusoid((12, 10))), disc), np.float64)
    io.write_normal_map(tmp_path / "n.png", n, bits=16, convention=conv, disc=disc)
    nm = io.read_normal_map(tmp_path / "n.png")
    assert nm.metadata[io.CONVENTION_KEY] == "y-x+z+"
    assert nm.metadata[io.SCHEME_KEY] == "one-sided" and nm.metadata[io.BOUNDARY_KEY] == "free"
    assert nm.metadata[io.SIGMA_KEY] == "3.0 3.0"
    arranged, valid = nm.arranged(conv)
    assert valid.all()
    np.testing.assert_allclose(arranged, n, atol=2e-5)


def test_rgba_alpha_ignored_or_used_as_mask(tmp_path):
    n = _normals()
    codes = np.asarray(hr.encode(n))
    alpha = np.full((*codes.shape[:2], 1), 255, np.uint8)
    alpha[:3, :5] = 0
    io.write_image(tmp_path / "n.png", np.concatenate([codes, alpha], axis=-1))
    ignored = io.read_normal_map(tmp_path / "n.png")
    assert ignored.valid.all() and ignored.layout == "rgb"
    assert any("alpha ignored (it varies" in note for note in ignored.notes)
    masked = io.read_normal_map(tmp_path / "n.png", alpha="mask")
    np.testing.assert_array_equal(masked.valid, alpha[..., 0] > 0)
    np.testing.assert_array_equal(masked.normals, ignored.normals)
    with pytest.raises(ValueError, match="needs a fourth channel"):
        io.normal_map_from_pixels(codes, alpha="mask")


def test_invalid_pixels_are_filled_and_reported(tmp_path):
    codes = np.array(hr.encode(_normals()))
    codes[2:4, 3:6] = 0  # black background: z = -1
    nm = io.normal_map_from_pixels(codes)
    arranged, valid = nm.arranged("opengl")
    assert np.count_nonzero(~valid) == 6
    np.testing.assert_array_equal(arranged[~valid], np.tile([0.0, 0.0, 1.0], (6, 1)))


def _two_channel_cases(n):
    codes = np.asarray(hr.encode(n, bits=8))
    x, y = codes[..., 0], codes[..., 1]
    const = np.full_like(x, 255)
    zero = np.zeros_like(x)
    return {
        "rg-two-channels": (np.stack([x, y], -1), "rg"),
        "rg-blue-zero": (np.stack([x, y, zero], -1), "rg"),
        "ag-dxt5nm": (np.stack([const, y, zero, x], -1), "ag"),
    }


@pytest.mark.parametrize("case", ["rg-two-channels", "rg-blue-zero", "ag-dxt5nm"])
def test_two_channel_maps_rebuild_z(tmp_path, case):
    n = _normals()
    pixels, layout = _two_channel_cases(n)[case]
    io.write_image(tmp_path / "n.png", pixels)
    nm = io.read_normal_map(tmp_path / "n.png")
    assert nm.layout == layout
    assert any("z rebuilt" in note for note in nm.notes)
    np.testing.assert_allclose(np.linalg.norm(nm.normals, axis=-1), 1, atol=1e-12)
    np.testing.assert_allclose(nm.normals, n, atol=0.02)
    forced = io.read_normal_map(tmp_path / "n.png", layout=layout)
    np.testing.assert_array_equal(forced.normals, nm.normals)


def test_two_channel_z_is_guarded_where_xy_leave_the_unit_disc():
    xy = np.full((4, 4, 2), 128, np.uint8)
    xy[0, 0] = 255  # (1, 1) is outside the unit disc
    nm = io.normal_map_from_pixels(xy)
    assert nm.normals[0, 0, 2] == pytest.approx(io.Z_MIN)
    np.testing.assert_allclose(np.linalg.norm(nm.normals, axis=-1), 1)
    assert any("z clamped" in note for note in nm.notes)


def test_layout_errors():
    with pytest.raises(ValueError, match="one channel is a height image"):
        io.normal_map_from_pixels(np.zeros((4, 4, 1), np.uint8))
    with pytest.raises(ValueError, match="layout 'ag' needs four channels"):
        io.normal_map_from_pixels(np.zeros((4, 4, 3), np.uint8), layout="ag")
    with pytest.raises(ValueError, match="cannot be a mask"):
        io.normal_map_from_pixels(np.zeros((4, 4, 4), np.uint8), layout="ag", alpha="mask")
    with pytest.raises(ValueError, match="Unknown layout 'bgr'"):
        io.normal_map_from_pixels(np.zeros((4, 4, 3), np.uint8), layout="bgr")


def _srgb(linear):
    return np.where(linear <= 0.0031308, 12.92 * linear, 1.055 * linear ** (1 / 2.4) - 0.055)


def test_srgb_looking_map_warns(tmp_path):
    codes = np.asarray(hr.encode(_normals()))
    encoded = np.round(_srgb(codes / 255) * 255).astype(np.uint8)
    _oiio_write(tmp_path / "n.png", encoded)  # OpenImageIO's default: tagged sRGB
    with pytest.warns(io.NormalMapWarning, match=r"n\.png: the neutral value is 18\d, 18\d of 255"):
        nm = io.read_normal_map(tmp_path / "n.png")
    assert nm.srgb == "looks"


def test_srgb_tag_on_linear_values_is_a_note_not_a_warning():
    # The author's map carries sRGB and gAMA chunks, but its values are linear (neutral 127).
    nm = io.read_normal_map(bricks_paths()[1])
    assert nm.srgb == "tagged"
    assert any("tagged sRGB (sRGB, gAMA=1/2.2) but its values look linear" in n for n in nm.notes)


def test_bricks_map_reads_as_the_seeds_codes():
    nm = io.read_normal_map(bricks_paths()[1])
    stored = io.read_image(bricks_paths()[1])
    assert (nm.bits, nm.layout, nm.rounding, nm.dtype) == (8, "rgb", "truncate", "uint8")
    assert nm.channels == ("R", "G", "B", "A")
    np.testing.assert_allclose(nm.normals, hr.decode(stored[..., :3]), atol=1e-6)


# ---------------------------------------------------------------------------------------------
# Bad files


def test_missing_file():
    with pytest.raises(ValueError, match=r"nowhere\.png: no such file"):
        io.read_image("nowhere.png")


def test_empty_file(tmp_path):
    (tmp_path / "e.png").write_bytes(b"")
    with pytest.raises(ValueError, match=r"e\.png: the file is empty"):
        io.read_normal_map(tmp_path / "e.png")


@pytest.mark.parametrize("keep", [0.3, 0.9])
def test_truncated_png(tmp_path, capfd, keep):
    io.write_normal_map(tmp_path / "n.png", _normals((32, 32)))
    data = (tmp_path / "n.png").read_bytes()
    (tmp_path / "cut.png").write_bytes(data[: int(len(data) * keep)])
    with pytest.raises(
        ValueError,
        match=r"cut\.png: (cannot read as an image|the file is damaged "
        r"or truncated) \(.*end of file",
    ):
        io.read_normal_map(tmp_path / "cut.png")
    assert capfd.readouterr().err == ""  # libpng's own printing is silenced


def test_corrupt_exr(tmp_path):
    (tmp_path / "bad.exr").write_bytes(np.random.default_rng(0).bytes(600))
    with pytest.raises(ValueError, match=r"bad\.exr: cannot read as an image \(.*not an OpenEXR"):
        io.read_normal_map(tmp_path / "bad.exr")


def test_text_file_named_png(tmp_path):
    (tmp_path / "t.png").write_text("hello")
    with pytest.raises(ValueError, match=r"t\.png: cannot read as an image"):
        io.read_image(tmp_path / "t.png")


def test_corrupt_npy(tmp_path):
    (tmp_path / "a.npy").write_bytes(b"\x93NUMPY garbage")
    with pytest.raises(ValueError, match=r"a\.npy: not a readable \.npy array"):
        io.read_image(tmp_path / "a.npy")


def test_unsupported_suffix(tmp_path):
    (tmp_path / "a.jpg").write_bytes(b"x")
    with pytest.raises(ValueError, match=r"a\.jpg: unsupported file type '\.jpg'; use one of"):
        io.read_image(tmp_path / "a.jpg")
    with pytest.raises(ValueError, match="unsupported file type"):
        io.write_image(tmp_path / "b.bmp", np.zeros((2, 2, 3), np.uint8))


def test_folder_is_not_a_file(tmp_path):
    (tmp_path / "d.png").mkdir()
    with pytest.raises(ValueError, match=r"d\.png: not a file"):
        io.read_image(tmp_path / "d.png")


def test_damaged_metadata(tmp_path):
    io.write_image(
        tmp_path / "h.png", np.zeros((3, 3), np.uint16), attributes={io.OFFSET_KEY: "zero", io.SCALE_KEY: "1"}
    )
    with pytest.raises(ValueError, match="metadata value 'zero' is not a number"):
        io.read_height(tmp_path / "h.png")


# ---------------------------------------------------------------------------------------------
# Nothing lost


@pytest.mark.parametrize("suffix", [".png", ".exr", ".npy"])
def test_existing_file_is_not_overwritten(tmp_path, suffix):
    path = tmp_path / f"h{suffix}"
    io.write_height(path, np.zeros((4, 4)))
    before = path.read_bytes()
    with pytest.raises(ValueError, match=r"h\.[a-z]+: file exists; pass overwrite=True to replace it"):
        io.write_height(path, np.ones((4, 4)))
    assert path.read_bytes() == before
    io.write_height(path, np.ones((4, 4)) * 2, overwrite=True)
    np.testing.assert_array_equal(io.read_height(path).height, np.full((4, 4), 2.0))
    assert _files(tmp_path) == [path.name]


@pytest.mark.parametrize("suffix, writer", [(".png", "_write_oiio"), (".npy", "_write_npy")])
def test_interrupted_write_leaves_the_old_file_intact(tmp_path, monkeypatch, suffix, writer):
    path = tmp_path / f"h{suffix}"
    io.write_height(path, _heights())
    before = path.read_bytes()

    def interrupted(tmp, *args):
        with open(tmp, "wb") as f:
            f.write(before[: len(before) // 3])  # half a file, then the user presses Ctrl-C
        raise KeyboardInterrupt

    monkeypatch.setattr(io, writer, interrupted)
    with pytest.raises(KeyboardInterrupt):
        io.write_height(path, _heights() * 2, overwrite=True)
    assert path.read_bytes() == before
    assert _files(tmp_path) == [path.name]  # no temporary file left behind


def test_failed_write_leaves_no_file(tmp_path, monkeypatch):
    def failing(tmp, spec, pixels, path):
        raise ValueError(f"{path}: write failed (disk full).")

    monkeypatch.setattr(io, "_write_oiio", failing)
    with pytest.raises(ValueError, match="disk full"):
        io.write_height(tmp_path / "h.png", _heights())
    assert _files(tmp_path) == []


@pytest.mark.parametrize("hard_links", [True, False])
def test_a_file_created_during_the_write_is_kept(tmp_path, monkeypatch, hard_links):
    """Another program creates the file between the existence check and the move into place: its
    file stays, this write fails and says so (issue #14, item 3)."""
    import errno

    path = tmp_path / "h.png"
    theirs = b"another program's heights"
    write = io._write_oiio

    def write_then_lose_the_race(tmp, spec, pixels, target):
        write(tmp, spec, pixels, target)
        path.write_bytes(theirs)

    monkeypatch.setattr(io, "_write_oiio", write_then_lose_the_race)
    if not hard_links:

        def no_links(source, target):
            raise OSError(errno.EPERM, "Operation not permitted")

        monkeypatch.setattr(os, "link", no_links)
    with pytest.raises(ValueError, match=r"h\.png: file exists \(another program created it"):
        io.write_height(path, _heights())
    assert path.read_bytes() == theirs
    assert _files(tmp_path) == ["h.png"]


def test_write_without_hard_links_still_writes(tmp_path, monkeypatch):
    import errno

    def no_links(source, target):
        raise OSError(errno.EOPNOTSUPP, "Operation not supported")

    monkeypatch.setattr(os, "link", no_links)
    io.write_height(tmp_path / "h.png", _heights())
    np.testing.assert_allclose(io.read_height(tmp_path / "h.png").height, _heights(), atol=1e-4)
    assert _files(tmp_path) == ["h.png"]
    assert os.stat(tmp_path / "h.png").st_mode & 0o777 == 0o666 & ~io._umask()


@pytest.mark.parametrize("overwrite", [False, True])
def test_write_errors_name_the_path_not_the_temporary_file(tmp_path, monkeypatch, overwrite):
    import errno

    def read_only(source, target):
        raise OSError(errno.EROFS, "Read-only file system", source)

    monkeypatch.setattr(os, "replace" if overwrite else "link", read_only)
    with pytest.raises(ValueError, match="cannot write") as error:
        io.write_height(tmp_path / "h.npy", _heights(), overwrite=overwrite)
    assert str(error.value) == f"{tmp_path / 'h.npy'}: cannot write (Read-only file system)."
    assert _files(tmp_path) == []


def test_check_writable(tmp_path):
    (tmp_path / "taken.png").write_bytes(b"x")
    (tmp_path / "notes.txt").write_text("x")
    (tmp_path / "folder.png").mkdir()
    assert io.check_writable(tmp_path / "new" / "deeper" / "h.png") == tmp_path / "new" / "deeper" / "h.png"
    assert io.check_writable(tmp_path / "taken.png", overwrite=True) == tmp_path / "taken.png"
    for name, message in [
        ("taken.png", r"taken\.png: file exists; pass overwrite=True"),
        ("folder.png", r"folder\.png: is a folder"),
        ("notes.txt/h.png", r"notes\.txt is a file, not a folder"),
        ("h.bmp", r"unsupported file type '\.bmp'"),
    ]:
        with pytest.raises(ValueError, match=message):
            io.check_writable(tmp_path / name)
    assert _files(tmp_path) == ["folder.png", "notes.txt", "taken.png"]  # no probe left behind


@pytest.mark.parametrize("background", [0, 255])
def test_a_mask_keeps_the_background_out_of_every_decision(background):
    """A photometric-stereo map: a white or black background around the object (issue #14,
    item 2). Unmasked it reads as no normal map; with a mask, or alpha as the mask, it does."""
    n = _normals()
    inside = np.zeros(n.shape[:2], bool)
    inside[4:16, 6:18] = True
    codes = np.array(hr.encode(n))
    codes[~inside] = background
    assert not io.normal_map_from_pixels(codes).plausible
    masked = io.normal_map_from_pixels(codes, mask=inside)
    assert masked.plausible and masked.layout == "rgb"
    np.testing.assert_array_equal(masked.valid, inside)
    np.testing.assert_allclose(masked.normals[inside], n[inside], atol=0.01)
    rgba = np.concatenate([codes, np.where(inside, 255, 0).astype(np.uint8)[..., None]], -1)
    alpha = io.normal_map_from_pixels(rgba, alpha="mask")
    assert alpha.plausible
    np.testing.assert_array_equal(alpha.valid, inside)
    with pytest.raises(ValueError, match="the mask selects no pixel"):
        io.normal_map_from_pixels(codes, mask=np.zeros_like(inside))
    with pytest.raises(ValueError, match=r"boolean array of shape \(20, 24\)"):
        io.normal_map_from_pixels(codes, mask=inside[:4])


def test_float_range_is_judged_inside_the_mask():
    n = _normals()
    inside = np.ones(n.shape[:2], bool)
    inside[:, :10] = False
    colour = ((n + 1) / 2).astype(np.float32)
    colour[~inside] = -5.0  # a background below 0 would make the map read as raw -1..1
    assert io.normal_map_from_pixels(colour).value_range == "signed"
    masked = io.normal_map_from_pixels(colour, mask=inside)
    assert masked.value_range == "unit" and masked.plausible


def test_non_finite_pixels_are_invalid_without_warnings():
    """Inf and NaN pixels of a float map are invalid pixels, and no NumPy warning escapes
    (issue #14, item 7; the suite turns warnings into errors)."""
    colour = ((_normals() + 1) / 2).astype(np.float32)
    colour[0, 0, 0] = np.inf
    colour[1, 2, 1] = -np.inf
    colour[3, 4] = np.nan
    for layout, pixels in [("rgb", colour), ("rg", colour[..., :2])]:
        nm = io.normal_map_from_pixels(pixels, layout=layout)
        assert nm.plausible
        assert np.count_nonzero(~nm.valid) == 3
        assert np.isnan(nm.normals[~nm.valid]).all()
        assert np.isfinite(nm.normals[nm.valid]).all()
        _, valid = nm.arranged("opengl")
        np.testing.assert_array_equal(valid, nm.valid)
    with pytest.raises(ValueError, match="no pixel is finite"):
        io.normal_map_from_pixels(np.full((4, 4, 3), np.inf, np.float32))
    huge = np.full((4, 4, 3), 1e300)
    assert not io.normal_map_from_pixels(huge).plausible
    np.testing.assert_allclose(io.normal_map_from_pixels(huge[..., :2]).normals[..., 2], io.Z_MIN)


@pytest.mark.parametrize("value", [0, 128, 255])
def test_a_flat_colour_is_not_read_as_a_two_channel_map(value):
    nm = io.normal_map_from_pixels(np.full((8, 8, 3), value, np.uint8))
    assert nm.layout == "rgb" and not nm.plausible
    flat = io.normal_map_from_pixels(np.full((8, 8, 3), value, np.uint8), layout="rg")
    assert flat.layout == "rg"  # still readable when asked for


def test_library_messages_name_its_keywords():
    """The library names its own keywords; the command line translates them into flags."""
    nm = io.normal_map_from_pixels(np.asarray(hr.encode(_normals())))
    assert any(note.startswith("rounding 'truncate' (identified from the codes, confidence ") for note in nm.notes)
    flat = io.normal_map_from_pixels(np.full((4, 4, 3), [128, 128, 255], np.uint8), rounding="round")
    assert "rounding 'round'" not in " ".join(flat.notes)  # given: no note
    with pytest.raises(ValueError, match=r"pass alpha='ignore'"):
        io.normal_map_from_pixels(np.zeros((4, 4, 4), np.uint8), alpha="mask")


@pytest.mark.parametrize("bits", [8, 16])
def test_codes_are_kept_as_codes_and_decoded_on_first_use(bits):
    """An integer three-channel map keeps its codes (a view of the pixels, none decoded); its
    normals are decoded when first read; `arranged_for_solve` hands the codes, reordered, to the
    solve, with the same usable pixels as `arranged` (z <= 0 left out)."""
    codes = np.array(hr.encode(_normals(), bits=bits))
    codes[2:4, 3:6] = 0  # black background: z = -1
    nm = io.normal_map_from_pixels(codes)
    assert nm.decoded is None and nm.codes is not None and np.shares_memory(nm.codes, codes)
    np.testing.assert_array_equal(nm.normals, np.asarray(hr.decode(codes, rounding=nm.rounding), np.float64))
    conv = as_convention("y-x+z+")
    arranged, valid = nm.arranged_for_solve(conv)
    floats, float_valid = nm.arranged(conv)
    assert arranged.dtype == codes.dtype
    np.testing.assert_array_equal(valid, float_valid)
    np.testing.assert_array_equal(np.asarray(hr.decode(arranged, rounding=nm.rounding))[valid], floats[valid])
    flipped, flipped_valid = nm.arranged_for_solve(as_convention("x+y+z-"))  # z negated: decoded floats
    assert flipped.dtype == np.float64 and not flipped_valid[0, 0]


def _png_scanline_filters(path: Path, row_bytes: int) -> set[int]:
    """The filter byte of every scanline of a non-interlaced PNG, from its zlib stream (IDAT)."""
    import struct
    import zlib

    data, chunks, at = path.read_bytes(), [], 8
    while at < len(data):
        length, kind = struct.unpack(">I4s", data[at : at + 8])
        if kind == b"IDAT":
            chunks.append(data[at + 8 : at + 8 + length])
        at += 12 + length
    raw = zlib.decompress(b"".join(chunks))
    return set(raw[:: row_bytes + 1])


def test_png_heights_are_written_with_the_up_filter_and_read_back_exactly(tmp_path):
    """16-bit heights go out with the Up filter (`io.PNG_COMPRESSION`), every row, and come back
    bit for bit; attributes the caller passes win."""
    rng = np.random.default_rng(0)
    codes = (np.cumsum(rng.integers(0, 300, size=(40, 33)), axis=0) % 65536).astype(np.uint16)
    path = io.write_image(tmp_path / "h.png", codes)
    assert _png_scanline_filters(path, 33 * 2) == {2}
    np.testing.assert_array_equal(io.read_image(path)[..., 0], codes)
    other = io.write_image(tmp_path / "sub.png", codes, attributes={"png:filter": 16})
    assert _png_scanline_filters(other, 33 * 2) == {1}
