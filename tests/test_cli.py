"""The command line: every subcommand, the error policy, and the no-overwrite rule."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from io import StringIO

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import FAST_COMPILE_FLAGS

import heightrecon as hr
from heightrecon import io, surfaces
from heightrecon.cli import main
from heightrecon.conventions import as_convention
from heightrecon.data import bricks_paths
from heightrecon.surfaces import gaussian_bumps

SHAPE = (32, 28)


def _truth():
    return np.asarray(gaussian_bumps(SHAPE, seed=1), np.float64)


def _raw_map(path, convention="opengl", bits=8):
    """An 8-bit map as an outside tool writes it: no heightrecon metadata."""
    conv = as_convention(convention)
    n = np.asarray(hr.normals_from_height(_truth(), conv.discretization("centred", "wrap", 4.0)))
    io.write_image(path, np.asarray(hr.encode(conv.axes_to_channels(n), bits=bits)))
    return path


SEED_RULE = hr.Discretization("centred", "wrap", 4.0)


def _rmse(h, truth, disc=SEED_RULE):
    """RMSE after removing the free constants (the checkerboards of centred wrap-around)."""
    return float(hr.rmse_modulo_null_space(h, truth, disc))


def _one_error_line(err):
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("heightrecon: error: ")
    assert "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize("command", [[], ["normals"], ["height"], ["info"], ["batch"], ["demo"]])
def test_help_on_every_subcommand(capsys, command):
    with pytest.raises(SystemExit) as exit_:
        main([*command, "--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: heightrecon")
    if command:
        assert "--debug" in out


def test_normals_reproduces_the_authors_map_byte_for_byte(tmp_path, capsys):
    texture, normal_map = bricks_paths()
    out = tmp_path / "mine.png"
    assert main(["normals", str(texture), "-o", str(out), "--convention", "seed", "--scale", "4"]) == 0
    np.testing.assert_array_equal(io.read_image(out), io.read_image(normal_map)[..., :3])
    text = capsys.readouterr().out
    assert "intensity (0.2125 R + 0.7154 G + 0.0721 B) / 255" in text
    assert "convention seed (x-y-z+)" in text and "left-handed, y up" in text


def test_normals_then_height_round_trip_uses_the_recorded_settings(tmp_path, capsys):
    io.write_height(tmp_path / "h.png", _truth())
    assert (
        main(
            [
                "normals",
                str(tmp_path / "h.png"),
                "-o",
                str(tmp_path / "n.png"),
                "--bits",
                "16",
                "--rounding",
                "round",
                "--scheme",
                "one-sided",
                "--boundary",
                "free",
                "--scale",
                "2",
                "--convention",
                "directx",
            ]
        )
        == 0
    )
    capsys.readouterr()
    assert main(["height", str(tmp_path / "n.png"), "-o", str(tmp_path / "back.exr")]) == 0
    out = capsys.readouterr().out
    assert "rounding 'round' (recorded in the file)" in out
    assert "convention directx (x+y-z+) (recorded in the file)" in out
    assert "one-sided differences, free boundary, scale 2" in out
    assert "scheme recorded in the file, boundary recorded in the file, scale recorded in the file" in out
    assert "residuals: gradient RMS" in out and "method " in out
    back = io.read_height(tmp_path / "back.exr").height
    error = np.asarray(hr.error_modulo_null_space(back, _truth(), hr.Discretization("one-sided", "free", 2.0)))
    assert np.sqrt(np.mean(error**2)) < 1e-3


@pytest.mark.parametrize("suffix", ["png", "exr"])
def test_a_map_that_stores_z_negated_reads_back_by_its_recorded_convention(tmp_path, capsys, suffix):
    # `normals --convention x+y+z-` wrote maps that `height` refused as "not unit normals with
    # z > 0" (the 8-bit one, its z codes all 0 on a smooth surface, read as a two-channel map).
    io.write_height(tmp_path / "h.png", _truth())
    made = tmp_path / f"n.{suffix}"
    assert main(["normals", str(tmp_path / "h.png"), "-o", str(made), "--scale", "4", "--convention", "x+y+z-"]) == 0
    capsys.readouterr()
    assert main(["height", str(made), "-o", str(tmp_path / "back.npy")]) == 0
    out = capsys.readouterr().out
    assert "convention x+y+z- (recorded in the file)" in out and "layout rgb" in out
    assert _rmse(np.load(tmp_path / "back.npy"), _truth(), hr.Discretization("centred", "wrap", 4.0)) < 0.01


@pytest.mark.parametrize(
    "convention, sign", [("opengl", 1), ("directx", 1), ("seed", -1), ("y-x+z+", 1), ("z+y-x+", 1)]
)  # the last DirectX stored BGR, z first: once identified with confidence 0 and read as the default
def test_height_detects_the_convention(tmp_path, capsys, convention, sign):
    _raw_map(tmp_path / "n.png", convention)
    assert main(["height", str(tmp_path / "n.png"), "-o", str(tmp_path / "h.png"), "--scale", "4"]) == 0
    out = capsys.readouterr().out
    expected = as_convention(convention) if sign > 0 else as_convention(convention).flipped()
    assert re.search(rf"identified: convention {re.escape(str(expected))} \((0\.9\d|1\.00); equally the ", out)
    assert "map of the negated height" in out
    h = io.read_height(tmp_path / "h.png").height
    assert _rmse(h, sign * _truth()) < 0.01  # the seed's map reads as -h under the x+ prior


def test_height_prior_picks_the_other_sign_pair(tmp_path, capsys):
    _raw_map(tmp_path / "n.png", "seed")
    assert (
        main(["height", str(tmp_path / "n.png"), "-o", str(tmp_path / "h.npy"), "--scale", "4", "--prior", "x-"]) == 0
    )
    assert "identified: convention seed (x-y-z+)" in capsys.readouterr().out
    assert _rmse(io.read_height(tmp_path / "h.npy").height, _truth()) < 0.01


def test_height_of_a_two_channel_map(tmp_path, capsys):
    n = np.asarray(hr.normals_from_height(_truth(), hr.Discretization("centred", "wrap", 4.0, y_axis="up")))
    io.write_image(tmp_path / "rg.png", np.asarray(hr.encode(n, bits=16))[..., :2])
    assert (
        main(
            [
                "height",
                str(tmp_path / "rg.png"),
                "-o",
                str(tmp_path / "h.png"),
                "--scale",
                "4",
                "--convention",
                "opengl",
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "layout rg" in out and "z rebuilt" in out
    assert _rmse(io.read_height(tmp_path / "h.png").height, _truth()) < 1e-4


def test_height_with_a_mask_file(tmp_path, capsys):
    _raw_map(tmp_path / "n.png")
    mask = np.full(SHAPE, 255, np.uint8)
    mask[10:14, 5:9] = 0
    io.write_image(tmp_path / "mask.png", mask)
    code = main(
        [
            "height",
            str(tmp_path / "n.png"),
            "-o",
            str(tmp_path / "h.png"),
            "--scale",
            "4",
            "--mask",
            str(tmp_path / "mask.png"),
            "--normalize",
        ]
    )
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "16 of 896 pixels unusable" in captured.out
    assert "free constants: one per connected region of the mask; mean height 0 on each" in captured.out
    h = io.read_height(tmp_path / "h.png").height
    assert h.min() == 0 and h.max() == pytest.approx(1)


def test_mask_of_the_wrong_size(tmp_path, capsys):
    _raw_map(tmp_path / "n.png")
    io.write_image(tmp_path / "mask.png", np.zeros((4, 4), np.uint8))
    assert (
        main(["height", str(tmp_path / "n.png"), "-o", str(tmp_path / "h.png"), "--mask", str(tmp_path / "mask.png")])
        == 2
    )
    assert "the mask is 4 x 4 but the map is 28 x 32" in _one_error_line(capsys.readouterr().err)


def test_srgb_map_warns_on_one_line(tmp_path, capsys):
    codes = np.asarray(hr.encode(np.asarray(hr.normals_from_height(_truth(), hr.Discretization()))))
    c = codes / 255
    srgb = np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055)
    io.write_image(tmp_path / "s.png", np.round(srgb * 255).astype(np.uint8))
    assert main(["info", str(tmp_path / "s.png")]) == 0
    captured = capsys.readouterr()
    assert captured.err.startswith("heightrecon: warning: ")
    assert "looks saved as sRGB by mistake" in captured.err
    assert len(captured.err.strip().splitlines()) == 1
    assert "looks sRGB-encoded" in captured.out


def test_info_on_a_normal_map(tmp_path, capsys):
    _raw_map(tmp_path / "n.png", "directx")
    assert main(["info", str(tmp_path / "n.png")]) == 0
    out = capsys.readouterr().out
    assert "size: 28 x 32, 3 channels (R, G, B), uint8" in out
    assert "kind: normal map, 8-bit codes, layout rgb" in out
    assert "detected convention (centred, wrap): directx (x+y-z+), confidence" in out
    assert "invalid pixels: 0 of 896 (0.00 %)" in out


def test_info_counts_invalid_pixels(tmp_path, capsys):
    codes = np.array(io.read_image(_raw_map(tmp_path / "n.png")))
    alpha = np.full((*SHAPE, 1), 255, np.uint8)
    alpha[:2] = 0
    io.write_image(tmp_path / "a.png", np.concatenate([codes, alpha], -1), overwrite=True)
    assert main(["info", str(tmp_path / "a.png")]) == 0
    out = capsys.readouterr().out
    assert "alpha ignored (it varies" in out
    codes[0, :7] = 0
    io.write_image(tmp_path / "b.png", codes)
    assert main(["info", str(tmp_path / "b.png")]) == 0
    assert "invalid pixels: 7 of 896 (0.78 %)" in capsys.readouterr().out


def test_info_on_height_and_colour_images(tmp_path, capsys):
    io.write_height(tmp_path / "h.png", _truth())
    assert main(["info", str(tmp_path / "h.png")]) == 0
    out = capsys.readouterr().out
    assert "kind: height image" in out and "recorded in the file" in out
    assert main(["info", str(bricks_paths()[0])]) == 0
    out = capsys.readouterr().out
    assert "kind: not a normal map" in out and "colour tags: sRGB, gAMA=1/2.2" in out


def test_missing_file(tmp_path, capsys):
    assert main(["height", str(tmp_path / "nope.png"), "-o", str(tmp_path / "h.png")]) == 2
    assert "nope.png: no such file" in _one_error_line(capsys.readouterr().err)


def test_truncated_png(tmp_path, capsys):
    _raw_map(tmp_path / "n.png")
    data = (tmp_path / "n.png").read_bytes()
    (tmp_path / "cut.png").write_bytes(data[: len(data) // 2])
    assert main(["info", str(tmp_path / "cut.png")]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "cut.png: " in line and "end of file" in line


def test_corrupt_exr(tmp_path, capsys):
    (tmp_path / "bad.exr").write_bytes(b"\x00" * 100 + bytes(range(256)))
    assert main(["height", str(tmp_path / "bad.exr"), "-o", str(tmp_path / "h.png")]) == 2
    assert "bad.exr: cannot read as an image" in _one_error_line(capsys.readouterr().err)
    assert not (tmp_path / "h.png").exists()


def test_bad_convention(tmp_path, capsys):
    io.write_height(tmp_path / "h.png", _truth())
    assert main(["normals", str(tmp_path / "h.png"), "-o", str(tmp_path / "n.png"), "--convention", "x+y+"]) == 2
    assert "Unknown convention 'x+y+'" in _one_error_line(capsys.readouterr().err)


def test_not_a_normal_map(tmp_path, capsys):
    assert main(["height", str(bricks_paths()[0]), "-o", str(tmp_path / "h.png")]) == 2
    assert "do not decode to unit normals" in _one_error_line(capsys.readouterr().err)


@pytest.mark.parametrize("command", ["normals", "height"])
def test_existing_output_is_not_overwritten(tmp_path, capsys, command):
    io.write_height(tmp_path / "h.png", _truth())
    _raw_map(tmp_path / "n.png")
    source, target = ("h.png", "n.png") if command == "normals" else ("n.png", "h.png")
    before = (tmp_path / target).read_bytes()
    args = [command, str(tmp_path / source), "-o", str(tmp_path / target), "--scale", "4"]
    assert main(args) == 2
    assert f"{target}: file exists; pass --overwrite to replace it." in _one_error_line(capsys.readouterr().err)
    assert (tmp_path / target).read_bytes() == before
    assert main([*args, "--overwrite"]) == 0
    assert (tmp_path / target).read_bytes() != before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["h.png", "n.png"]


def test_batch_skips_a_bad_file_and_reports_it(tmp_path, capsys):
    maps = tmp_path / "maps"
    maps.mkdir()
    _raw_map(maps / "a.png", "opengl")
    _raw_map(maps / "c.png", "directx")
    data = (maps / "a.png").read_bytes()
    (maps / "b.png").write_bytes(data[: len(data) // 2])
    (maps / "notes.txt").write_text("not an image")
    out = tmp_path / "out"
    assert main(["batch", str(maps), "-o", str(out), "--scale", "4"]) == 1
    captured = capsys.readouterr()
    assert sorted(p.name for p in out.iterdir()) == ["a_height.png", "c_height.png"]
    assert "a.png -> " in captured.out and "convention directx" in captured.out
    assert "batch: 2 of 3 map(s) written to" in captured.out and "1 failed: b.png" in captured.out
    errors = [line for line in captured.err.splitlines() if line.startswith("heightrecon: error:")]
    assert len(errors) == 1 and "b.png" in errors[0]
    assert captured.err.strip().splitlines() == errors  # piped: no progress bar, only the error
    assert "Traceback" not in captured.err
    # Run again: the outputs exist, so every map fails without --overwrite; with it, all but b.png.
    assert main(["batch", str(maps), "-o", str(out), "--scale", "4"]) == 1
    assert "batch: 0 of 3" in capsys.readouterr().out
    assert main(["batch", str(maps), "-o", str(out), "--scale", "4", "--overwrite", "--format", "npy"]) == 1
    assert "batch: 2 of 3" in capsys.readouterr().out


def test_batch_writes_maps_that_share_a_name_to_files_of_their_own(tmp_path, capsys):
    # a.png and a.tif once both wrote a_height.png: the second was refused as existing, and with
    # --overwrite it would have replaced the first.
    maps = tmp_path / "maps"
    maps.mkdir()
    _raw_map(maps / "a.png", "opengl")
    _raw_map(maps / "a.tif", "directx", bits=16)
    _raw_map(maps / "b.png", "directx")
    out = tmp_path / "out"
    assert main(["batch", str(maps), "-o", str(out), "--scale", "4", "--format", "npy"]) == 0
    captured = capsys.readouterr()
    assert sorted(p.name for p in out.iterdir()) == ["a_png_height.npy", "a_tif_height.npy", "b_height.npy"]
    assert "a.png -> a_png_height.npy, a.tif -> a_tif_height.npy" in captured.out
    assert "batch: 3 of 3 map(s) written" in captured.out
    for name, output in (("a.png", "a_png_height.npy"), ("a.tif", "a_tif_height.npy")):  # each its own map's
        alone = tmp_path / f"alone_{output}"
        assert main(["height", str(maps / name), "-o", str(alone), "--scale", "4"]) == 0
        np.testing.assert_array_equal(np.load(out / output), np.load(alone))
    # Names that still meet (one file type in two cases) stop the batch before it writes.
    (maps / "b.PNG").write_bytes((maps / "b.png").read_bytes())
    assert main(["batch", str(maps), "-o", str(tmp_path / "again")]) == 2
    assert _one_error_line(capsys.readouterr().err).endswith(
        "b.PNG, b.png: these maps would write one height file; rename one of them."
    )
    assert not (tmp_path / "again").exists()


def test_batch_on_a_folder_without_maps(tmp_path, capsys):
    assert main(["batch", str(tmp_path), "-o", str(tmp_path / "out")]) == 2
    assert "no normal maps" in _one_error_line(capsys.readouterr().err)


class _Terminal(StringIO):
    """A stderr that says it is a terminal."""

    def isatty(self):
        return True


@pytest.mark.parametrize("quiet", [False, True])
def test_batch_progress_bar_on_a_terminal_only(tmp_path, capsys, monkeypatch, quiet):
    """A progress bar on a terminal, drawn over by tqdm; none with --quiet (nor when piped, see
    test_batch_skips_a_bad_file_and_reports_it)."""
    maps = tmp_path / "maps"
    maps.mkdir()
    _raw_map(maps / "a.png")
    _raw_map(maps / "b.png", "directx")
    terminal = _Terminal()
    monkeypatch.setattr(sys, "stderr", terminal)
    argv = ["batch", str(maps), "-o", str(tmp_path / "out"), "--scale", "4"]
    assert main(argv + (["--quiet"] if quiet else [])) == 0
    out, drawn = capsys.readouterr().out, terminal.getvalue()
    assert "a.png -> " in out and "b.png -> " in out and "batch: 2 of 2 map(s)" in out
    assert "/2" not in out and "\r" not in out  # the bar stays on stderr
    if quiet:
        assert drawn == ""
    else:
        assert "\r" in drawn and "0/2" in drawn and "2/2" in drawn and "a.png" in drawn


def _run(*args):
    return subprocess.run([sys.executable, "-m", "heightrecon.cli", *args], capture_output=True, text=True, timeout=300)


def test_exit_code_and_no_traceback_in_a_real_process(tmp_path):
    done = _run("info", str(tmp_path / "missing.exr"))
    assert done.returncode == 2
    assert done.stdout == ""
    assert _one_error_line(done.stderr).endswith("missing.exr: no such file.")
    debug = _run("info", str(tmp_path / "missing.exr"), "--debug")
    assert debug.returncode == 2
    assert "Traceback (most recent call last)" in debug.stderr
    assert debug.stderr.strip().splitlines()[-1].startswith("heightrecon: error: ")


def test_readme_session_runs(tmp_path, monkeypatch, capsys):
    """The pasteable session of README's `## Command line` section, command by command."""
    import shlex
    import shutil
    from pathlib import Path

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    section = readme.split("## Command line", 1)[1]
    block = re.search(r"```bash\n(.*?)```", section, re.S).group(1)
    commands = [line for line in block.splitlines() if line and not line.startswith("#")]
    assert commands[0].startswith("cp ") and len(commands) == 5
    monkeypatch.chdir(tmp_path)
    shutil.copy(bricks_paths()[0], "bricks.png")
    for line in commands[1:]:
        argv = shlex.split(line)
        assert argv[0] == ".venv/bin/heightrecon"
        assert main(argv[1:]) == 0, capsys.readouterr().err
    out = capsys.readouterr().out
    assert "recorded convention: seed (x-y-z+)" in out
    # Every line the README shows as printed is printed (numbers to four significant digits).
    shown = re.findall(r"```text\n(.*?)```", section, re.S)
    assert len(shown) == 2

    def digits(text):
        return re.sub(r"-?\d+\.\d+(e-?\d+)?", lambda m: f"{float(m.group(0)):.4g}", text.strip())

    printed = {digits(line) for line in out.splitlines()}
    for line in "".join(shown).splitlines():
        assert digits(line) in printed, line
    np.testing.assert_array_equal(io.read_image("bricks_normal.png"), io.read_image(bricks_paths()[1])[..., :3])
    height = io.read_height("bricks_height.png").height
    assert float(hr.rmse_modulo_null_space(height, io.read_height("bricks.png").height, hr.seed_example())) < 1e-3


# ---------------------------------------------------------------------------------------------
# Issue #14: words, checks before work, pipes, races and start-up time


@pytest.mark.parametrize(
    "library, flags",
    [
        (
            "a.png: file exists; pass overwrite=True to replace it.",
            "a.png: file exists; pass --overwrite to replace it.",
        ),
        (
            "rounding 'truncate' (assumed: pass rounding='round' if the maker rounded)",
            "rounding 'truncate' (assumed: pass --rounding round if the maker rounded)",
        ),
        (
            "alpha ignored (it varies: pass alpha='mask' to use it as a mask)",
            "alpha ignored (it varies: pass --mask alpha to use it as a mask)",
        ),
        ("pass alpha='ignore' if alpha is not a mask", "pass --mask none if alpha is not a mask"),
        ("(try layout='rg', layout='ag' or another value_range=)", "(try --layout rg, --layout ag or another --range)"),
        ("use method='cg' (or 'auto').", "use --method cg (or 'auto')."),
        ("Use a larger image or scheme='one-sided'.", "Use a larger image or --scheme one-sided."),
        ("Pass a positive number such as scale=1.0.", "Pass a positive number such as --scale 1.0."),
        ("/maps/layout=rg.png: no such file.", "/maps/layout=rg.png: no such file."),
    ],
)
def test_library_keywords_become_flags(library, flags):
    from heightrecon.cli import _in_flags

    assert _in_flags(library) == flags


def test_usage_errors_are_one_line(capsys):
    assert main(["height", "n.png", "-o", "h.png", "--rounding", "rund"]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "argument --rounding: invalid choice: 'rund'" in line
    assert line.endswith("see 'heightrecon height --help'.")


def test_output_is_checked_before_the_map_is_read(tmp_path, capsys, monkeypatch):
    """A folder that takes no files (read-only, say) is found before the solve, and the message
    names the user's file, not the temporary one (issue #14, item 8)."""
    import errno
    import tempfile

    _raw_map(tmp_path / "n.png")

    def read_only(prefix="", suffix="", dir=None):
        raise OSError(errno.EROFS, "Read-only file system", f"{dir}/{prefix}k3j_x9ab{suffix}")

    monkeypatch.setattr(tempfile, "mkstemp", read_only)
    assert main(["height", str(tmp_path / "n.png"), "-o", str(tmp_path / "h.png")]) == 2
    captured = capsys.readouterr()
    line = _one_error_line(captured.err)
    assert f"{tmp_path / 'h.png'}: cannot write into the folder {tmp_path} (Read-only file system)" in line
    assert ".h-" not in line and "Errno" not in line
    assert captured.out == ""  # nothing was read, let alone solved


@pytest.mark.parametrize("output", ["same", "dotted", "linked"])
def test_output_equal_to_the_input_is_refused(tmp_path, capsys, output):
    path = _raw_map(tmp_path / "n.png")
    before = path.read_bytes()
    target = {"same": path, "dotted": tmp_path / "." / "n.png", "linked": tmp_path / "l.png"}[output]
    if output == "linked":
        import os

        os.link(path, target)
    assert main(["height", str(path), "-o", str(target), "--overwrite"]) == 2
    assert "the output would replace the input" in _one_error_line(capsys.readouterr().err)
    assert path.read_bytes() == before


def test_info_takes_a_mask(tmp_path, capsys):
    codes = np.array(io.read_image(_raw_map(tmp_path / "n.png")))
    codes[:, :20] = 255  # a white background around the object, most of the map
    io.write_image(tmp_path / "w.png", codes)
    mask = np.full(SHAPE, 255, np.uint8)
    mask[:, :20] = 0
    io.write_image(tmp_path / "m.png", mask)
    assert main(["info", str(tmp_path / "w.png")]) == 0
    assert "kind: not a normal map" in capsys.readouterr().out
    assert main(["info", str(tmp_path / "w.png"), "--mask", str(tmp_path / "m.png")]) == 0
    out = capsys.readouterr().out
    assert "kind: normal map, 8-bit codes, layout rgb" in out
    assert "detected convention (centred, wrap): opengl (x+y+z+)" in out
    assert "invalid pixels: 640 of 896" in out


def test_public_names_load_on_first_use():
    import heightrecon

    names = {
        "AbstractMethod",
        "CG",
        "Camera",
        "Bilateral",
        "Consistent",
        "Reweighted",
        "Robust",
        "DCT",
        "DST",
        "DepthReconstruction",
        "FFT",
        "METHODS",
        "NotConvergedError",
        "Discretization",
        "NullSpace",
        "Problem",
        "Reconstruction",
        "Telescoping",
        "choose_method",
        "conventions",
        "compress",
        "decode",
        "decompress",
        "default_weight",
        "divergence",
        "encode",
        "error_modulo_null_space",
        "gradient_matrix",
        "gradient_operator",
        "height_gradient",
        "identify",
        "intensity",
        "io",
        "normals_from_depth",
        "normals_from_height",
        "normals_from_slopes",
        "null_space",
        "quantization_step",
        "reconstruct",
        "reconstruct_depth",
        "reconstruct_slopes",
        "rmse",
        "rmse_modulo_null_space",
        "seed_example",
        "shard_batch",
        "shard_rows",
        "slopes_from_normals",
        "surfaces",
        "CheckerboardWarning",
        "HalfPrecisionWarning",
        "Identification",
        "NumericalPrecisionWarning",
        "SlopesWarning",
        "SteepNormalsWarning",
    }
    assert set(heightrecon.__all__) == names
    assert {name for name in dir(heightrecon) if not name.startswith("__")} == names  # no imported helpers
    from heightrecon import CG, io as io_module, reconstruct
    from heightrecon._reconstruct import reconstruct as defined
    from heightrecon._solvers import CG as cg_class

    assert reconstruct is defined and CG is cg_class and io_module is io
    with pytest.raises(AttributeError, match="has no attribute 'nonsense'"):
        heightrecon.nonsense  # noqa: B018
    with pytest.raises(ImportError):
        exec("from heightrecon import nonsense")


_NO_JAX = """
import sys
from heightrecon.cli import main
for argv in (["--help"], ["height", "--help"]):
    try:
        main(argv)
    except SystemExit as exit_:
        assert exit_.code == 0
assert main(["height", sys.argv[1], "-o", sys.argv[2]]) == 2
import heightrecon
import heightrecon.io
heightrecon.io.read_pixels(sys.argv[3])
jax = sorted(name for name in sys.modules if name.split(".")[0] in ("jax", "jaxlib"))
assert not jax, jax
"""


def test_help_and_file_errors_do_not_import_jax(tmp_path):
    """`heightrecon --help` and a missing file answer at once (issue #14, item 13)."""
    io.write_image(tmp_path / "n.png", np.zeros((2, 2, 3), np.uint8))
    done = subprocess.run(
        [
            sys.executable,
            "-c",
            _NO_JAX,
            str(tmp_path / "missing.png"),
            str(tmp_path / "h.png"),
            str(tmp_path / "n.png"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    assert "usage: heightrecon height" in done.stdout
    assert _one_error_line(done.stderr).endswith("missing.png: no such file.")


def test_a_closed_stdout_ends_quietly(tmp_path):
    """`heightrecon info map.png | head -1`: no 'Broken pipe' message (issue #14, item 10)."""
    _raw_map(tmp_path / "n.png")
    argv = [sys.executable, "-m", "heightrecon.cli", "info", str(tmp_path / "n.png")]
    with subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE) as process:
        assert process.stdout.readline().startswith(b"file: ")
        process.stdout.close()  # the reader goes away while info is still detecting the convention
        err = process.stderr.read()
        assert process.wait(timeout=300) == 141
    assert err == b""


def test_two_processes_writing_one_output(tmp_path):
    """Both start before either has written: one writes, the other fails and says so; nothing is
    silently replaced (issue #14, item 3)."""
    _raw_map(tmp_path / "n.png")
    argv = [
        sys.executable,
        "-m",
        "heightrecon.cli",
        "height",
        str(tmp_path / "n.png"),
        "-o",
        str(tmp_path / "same.png"),
        "--scale",
        "4",
    ]
    env = {**os.environ, "XLA_FLAGS": FAST_COMPILE_FLAGS}  # the test is of the race, not the compile
    processes = [
        subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env) for _ in range(2)
    ]
    outputs = [p.communicate(timeout=300) for p in processes]
    results = sorted((p.returncode, *output) for p, output in zip(processes, outputs, strict=True))
    (won, out, _), (lost, _, err) = results
    assert (won, lost) == (0, 2), results
    assert f"wrote {tmp_path / 'same.png'}" in out
    line = _one_error_line(err)
    assert f"{tmp_path / 'same.png'}: file exists" in line and "--overwrite" in line
    assert _rmse(io.read_height(tmp_path / "same.png").height, _truth()) < 0.01
    assert sorted(p.name for p in tmp_path.iterdir()) == ["n.png", "same.png"]


def _opengl_map(path, height, scheme: str, boundary: str) -> list[str]:
    """Write the 8-bit OpenGL normal map of `height` (σ = 4) to `path`; return the settings that
    read it back."""
    conv = as_convention("opengl")
    disc = conv.discretization(scheme, boundary, 4.0)
    io.write_image(path, np.asarray(hr.encode(conv.axes_to_channels(hr.normals_from_height(height, disc)))))
    return ["--convention", "opengl", "--scheme", scheme, "--boundary", boundary, "--scale", "4"]


def test_height_with_a_boundary_height(tmp_path, capsys):
    """``--boundary-height`` holds the first and last rows and columns at the value given (the
    DST solve for one-sided free maps); with wrap-around it is one line and exit 2."""
    y, x = np.mgrid[0 : SHAPE[0], 0 : SHAPE[1]]
    bump = np.sin(np.pi * x / (SHAPE[1] - 1)) * np.sin(np.pi * y / (SHAPE[0] - 1))
    settings = _opengl_map(tmp_path / "n.png", bump, "one-sided", "free")
    out = tmp_path / "h.npy"
    assert main(["height", str(tmp_path / "n.png"), "-o", str(out), *settings, "--boundary-height", "0"]) == 0
    assert "dst" in capsys.readouterr().out
    height = io.read_height(out).height
    ring = np.ones(SHAPE, bool)
    ring[1:-1, 1:-1] = False
    assert np.all(height[ring] == 0)
    assert np.sqrt(np.mean((height - bump) ** 2)) < 2e-3  # 4.4e-4 measured: the height itself, no constant removed
    wrap = ["--convention", "opengl", "--boundary", "wrap", "--scale", "4", "--boundary-height", "0"]
    assert main(["height", str(tmp_path / "n.png"), "-o", str(tmp_path / "w.npy"), *wrap]) == 2
    assert "boundary_heights needs a boundary" in _one_error_line(capsys.readouterr().err)
    assert not (tmp_path / "w.npy").exists()


def test_height_by_the_consistent_method(tmp_path, capsys):
    """``--method consistent`` reports the share of pixels that re-encode to the map's codes."""
    y, x = np.mgrid[0 : SHAPE[0], 0 : SHAPE[1]]
    bump = 0.3 * np.sin(2 * np.pi * x / SHAPE[1]) * np.cos(2 * np.pi * y / SHAPE[0])
    settings = _opengl_map(tmp_path / "n.png", bump, "centred", "wrap")
    out = tmp_path / "h.npy"
    assert main(["height", str(tmp_path / "n.png"), "-o", str(out), *settings, "--method", "consistent"]) == 0
    printed = capsys.readouterr().out
    assert "method consistent" in printed
    share = float(printed.split("re-encodes to the map's codes at ")[1].split("%")[0])
    assert share >= 99.5
    height = io.read_height(out).height
    assert np.corrcoef(height.ravel(), bump.ravel())[0, 1] > 0.999


def test_height_with_a_depth_prior(tmp_path, capsys):
    """``--depth-prior FILE[,WEIGHT]`` fixes the absolute height: a depth known at a few pixels (NaN
    elsewhere) gives the true heights, offset included; a prior of another size is one line and
    exit 2."""
    y, x = np.mgrid[0 : SHAPE[0], 0 : SHAPE[1]]
    truth = 5.0 + 0.3 * np.sin(2 * np.pi * x / SHAPE[1]) * np.cos(2 * np.pi * y / SHAPE[0])
    known = np.full(SHAPE, np.nan)
    known[::7, ::5] = truth[::7, ::5]
    np.save(tmp_path / "depth.npy", known)
    settings = _opengl_map(tmp_path / "n.png", truth, "centred", "wrap")
    out = tmp_path / "h.npy"
    assert (
        main(
            [
                "height",
                str(tmp_path / "n.png"),
                "-o",
                str(out),
                *settings,
                "--depth-prior",
                f"{tmp_path / 'depth.npy'},2",
            ]
        )
        == 0
    )
    assert "depth prior" in capsys.readouterr().out
    height = io.read_height(out).height
    assert np.sqrt(np.mean((height - truth) ** 2)) < 5e-3  # the offset 5 comes from the prior
    np.save(tmp_path / "small.npy", np.zeros((3, 3)))
    small = ["--depth-prior", str(tmp_path / "small.npy")]
    assert main(["height", str(tmp_path / "n.png"), "-o", str(tmp_path / "s.npy"), *settings, *small]) == 2
    assert "give a depth of the map's size" in _one_error_line(capsys.readouterr().err)


def test_height_of_a_camera_normal_map(tmp_path, capsys):
    """``--camera fx,fy,cx,cy`` reads camera-space normals (OpenCV frame) and writes the depth,
    known up to scale; bad intrinsics are one line and exit 2."""
    y, x = np.mgrid[0 : SHAPE[0], 0 : SHAPE[1]]
    depth = 4.0 + 0.3 * np.sin(x / 5.0) * np.cos(y / 4.0)
    camera = hr.Camera(50.0, 50.0, SHAPE[1] / 2, SHAPE[0] / 2)
    normals = np.asarray(hr.normals_from_depth(depth, camera))
    io.write_image(tmp_path / "camera.png", np.asarray(hr.encode(normals, bits=16)))
    out = tmp_path / "depth.npy"
    intrinsics = f"50,50,{SHAPE[1] / 2},{SHAPE[0] / 2}"
    assert main(["height", str(tmp_path / "camera.png"), "-o", str(out), "--camera", intrinsics]) == 0
    assert "known up to scale" in capsys.readouterr().out
    found = io.read_height(out).height
    scale = np.exp(np.mean(np.log(depth) - np.log(found)))
    assert np.max(np.abs(found * scale - depth) / depth) < 1e-3  # 16-bit codes
    assert main(["height", str(tmp_path / "camera.png"), "-o", str(tmp_path / "d2.npy"), "--camera", "0,50,1,1"]) == 2
    assert "positive focal length" in capsys.readouterr().err


def test_a_later_run_loads_the_compiled_programs(tmp_path):
    """The command line keeps what it compiled in ``$HEIGHTRECON_CACHE_DIR``: a second run reads
    the programs back, compiles nothing new and writes the same bytes."""
    _raw_map(tmp_path / "n.png")
    cache = tmp_path / "cache"
    outputs = []
    for k, folder in enumerate([str(cache), str(cache)]):
        out = tmp_path / f"h{k}.png"
        argv = [sys.executable, "-m", "heightrecon.cli", "height", str(tmp_path / "n.png"), "-o", str(out)]
        env = {**os.environ, "HEIGHTRECON_CACHE_DIR": folder, "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0"}
        env["XLA_FLAGS"] = FAST_COMPILE_FLAGS  # the two runs compile alike; the test is of the cache
        env.pop("JAX_COMPILATION_CACHE_DIR", None)
        subprocess.run([*argv, "--scale", "4"], check=True, capture_output=True, env=env)
        outputs.append(out.read_bytes())
        if k == 0:
            stored = sorted(p.name for p in cache.iterdir())
            assert stored, "nothing was cached"
    assert sorted(p.name for p in cache.iterdir()) == stored  # the second run compiled nothing new
    assert outputs[0] == outputs[1]


def test_verbose_height_prints_the_time_of_each_stage(tmp_path, capsys):
    _raw_map(tmp_path / "n.png")
    assert main(["height", str(tmp_path / "n.png"), "-o", str(tmp_path / "h.npy"), "--scale", "4", "--verbose"]) == 0
    line = next(line for line in capsys.readouterr().out.splitlines() if "seconds:" in line)
    assert re.fullmatch(
        r"  seconds: read [\d.]+, settings [\d.]+, solve [\d.]+, write [\d.]+ \(total [\d.]+\)", line
    ), line


def test_height_by_the_robust_and_bilateral_methods(tmp_path, capsys):
    """``--method robust`` keeps a ledge's cliff that least squares smears (float normals read as
    samples at the pixels); ``--k`` goes with bilateral only, as one line and exit 2 otherwise."""
    scene = surfaces.ledge((48, 48))
    conv = as_convention("opengl")
    disc = conv.discretization("one-sided", "free", 1.0)
    gy = -scene.gy if disc.y_up else scene.gy  # the slope along the discretization's y
    normals = conv.axes_to_channels(hr.normals_from_slopes(jnp.asarray(scene.gx), jnp.asarray(gy), disc))
    io.write_image(tmp_path / "n.exr", np.asarray(normals, np.float32))
    settings = ["--convention", "opengl", "--scheme", "one-sided", "--boundary", "free", "--scale", "1"]
    errors = {}
    for method in ("auto", "robust"):
        out = tmp_path / f"{method}.npy"
        assert main(["height", str(tmp_path / "n.exr"), "-o", str(out), *settings, "--method", method]) == 0
        height = io.read_height(out).height - scene.height
        errors[method] = float(np.mean(np.abs(height - np.median(height))))
    assert "cauchy loss" in capsys.readouterr().out
    assert errors["robust"] < 0.2 * errors["auto"]
    out = tmp_path / "b.npy"
    assert (
        main(["height", str(tmp_path / "n.exr"), "-o", str(out), *settings, "--method", "bilateral", "--k", "3"]) == 0
    )
    assert "bilateral weights (k = 3)" in capsys.readouterr().out
    assert main(["height", str(tmp_path / "n.exr"), "-o", str(tmp_path / "c.npy"), *settings, "--k", "3"]) == 2
    assert "--k, --loss and --jump-scale need" in _one_error_line(capsys.readouterr().err)
