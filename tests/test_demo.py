"""`heightrecon demo`: runs on a small size, writes its files, refuses to overwrite them."""

import numpy as np
import pytest

import heightrecon as hr
from heightrecon.cli import main
from heightrecon.io import read_image
from heightrecon.surfaces import bricks

SIZE = 24


@pytest.fixture(scope="module")
def demo_folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "out"
    assert main(["demo", "--size", str(SIZE), "--out", str(out)]) == 0
    return out


def test_demo_writes_its_files(demo_folder):
    normal_map = read_image(demo_folder / "normal_map.png")
    assert normal_map.dtype == np.uint8 and normal_map.shape == (SIZE, SIZE, 3)
    expected = hr.encode(hr.normals_from_height(bricks((SIZE, SIZE)), hr.seed_example()), bits=8, rounding="truncate")
    np.testing.assert_array_equal(normal_map, expected)
    heights = sorted(demo_folder.glob("height_*.png"))
    assert heights, list(demo_folder.iterdir())
    for path in heights:
        image = read_image(path)
        assert image.dtype == np.uint16 and image.shape == (SIZE, SIZE, 1)
        assert image.min() == 0 and image.max() == 65535  # the full 16-bit range is used
    assert not [p for p in demo_folder.iterdir() if p.name.startswith(".")]  # no temporary files


def test_demo_refuses_to_overwrite(demo_folder, capsys):
    before = {p.name: (p.stat().st_mtime_ns, p.read_bytes()) for p in demo_folder.iterdir()}
    capsys.readouterr()
    assert main(["demo", "--size", str(SIZE), "--out", str(demo_folder)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("heightrecon: error: ")
    assert "file exists; pass --overwrite" in err
    after = {p.name: (p.stat().st_mtime_ns, p.read_bytes()) for p in demo_folder.iterdir()}
    assert after == before


def test_demo_overwrites_when_asked(demo_folder, capsys):
    assert main(["demo", "--size", str(SIZE), "--out", str(demo_folder), "--overwrite"]) == 0
    out = capsys.readouterr().out
    assert "RMSE" in out and "normal_map.png" in out


def test_demo_map_reconstructs_with_no_options(demo_folder, tmp_path, capsys):
    """The map records the seed's convention, discretization and rounding, so the plain command
    reads it as it was made (it used to read it as opengl, scale 1: correlation -1)."""
    out = tmp_path / "h.npy"
    assert main(["height", str(demo_folder / "normal_map.png"), "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "convention seed (x-y-z+) (recorded in the file)" in text
    assert "rounding 'truncate' (recorded in the file)" in text
    assert "scheme recorded in the file, boundary recorded in the file, scale recorded in the file" in text
    height = np.asarray(read_image(out))[..., 0]
    correlation = np.corrcoef(height.ravel(), np.asarray(bricks((SIZE, SIZE))).ravel())[0, 1]
    assert correlation > 0.99


def test_demo_heights_match_the_bricks_as_seen(demo_folder):
    """The least-squares height the demo writes is the bricks' height, with only the mean and the
    truth's own checkerboard component removed from the truth (the three Nyquist modes, which no
    centred map can see and the solve sets to 0; 3.5e-3 at this size): no other offset hides in
    the free constants."""
    from heightrecon.io import read_height

    height = np.asarray(read_height(demo_folder / "height_fft.png").height, np.float64)
    truth = np.asarray(bricks((SIZE, SIZE)), np.float64)
    sign = (-1.0) ** np.arange(SIZE)
    for mode in (sign[None, :] * np.ones((SIZE, 1)), sign[:, None] * np.ones((1, SIZE)), np.outer(sign, sign)):
        truth = truth - np.mean(truth * mode) * mode
    error = height - truth
    assert np.sqrt(np.mean((error - error.mean()) ** 2)) < 1e-3
