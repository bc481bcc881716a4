"""Maps split over devices: a stack by `shard_batch`, one map by rows (`shard_rows` with
``FFT(split_rows=True)``). On 4 host devices (a fresh process with
``--xla_force_host_platform_device_count=4``) the heights equal the single-device ones, and the
row-split solve never gathers the map onto one device."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from conftest import FAST_COMPILE_FLAGS

import heightrecon as hr

_ON_FOUR_DEVICES = r"""
import os, sys
os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=4 " + sys.argv[1]
import jax
import numpy as np
import heightrecon as hr

assert len(jax.devices()) == 4
rng = np.random.default_rng(0)
y, x = np.mgrid[0:48, 0:40] / 9.0
heights = np.stack([np.sin(x + k) * np.cos(y - 0.3 * k) for k in range(8)]).astype(np.float32)
cases = [
    (hr.Discretization("centred", "wrap", 4.0), "codes", {}),
    (hr.Discretization("one-sided", "free", 2.0), "normals", {"boundary_heights": heights}),
]
worst = 0.0
for disc, kind, extra in cases:
    normals = hr.normals_from_height(heights, disc)
    maps = np.asarray(hr.encode(normals)) if kind == "codes" else np.asarray(normals)
    single = np.asarray(hr.reconstruct(maps, disc, **extra).height)
    result = hr.reconstruct(hr.shard_batch(maps), disc, **extra)
    assert len(result.height.sharding.device_set) == 4, result.height.sharding
    assert result.height.dtype == np.float32
    worst = max(worst, float(np.max(np.abs(np.asarray(result.height) - single))))
for disc, kind in ((hr.seed_example(), "codes"), (hr.Discretization("one-sided", "wrap", 2.0), "normals")):
    normals = np.asarray(hr.normals_from_height(heights[0], disc))
    maps = np.asarray(hr.encode(normals)) if kind == "codes" else normals
    single = np.asarray(hr.reconstruct(maps, disc).height)
    method = hr.FFT(split_rows=True)
    compiled = jax.jit(lambda m: hr.reconstruct(m, disc, method)).lower(hr.shard_rows(maps)).compile()
    assert "all-gather" not in compiled.as_text() and "all-to-all" in compiled.as_text()
    result = hr.reconstruct(hr.shard_rows(maps), disc, method)
    assert result.height.sharding.spec[0] == "rows", result.height.sharding
    worst = max(worst, float(np.max(np.abs(np.asarray(result.height) - single))))
print(worst)
"""


def test_sharded_stack_equals_single_device_result():
    done = subprocess.run(
        [sys.executable, "-c", _ON_FOUR_DEVICES, FAST_COMPILE_FLAGS], capture_output=True, text=True, check=True
    )
    assert float(done.stdout.strip()) <= 1e-6, done.stdout


def test_uneven_and_bad_stacks_say_what_to_do():
    import jax

    one = jax.local_devices()[:1]
    stack = np.zeros((3, 4, 5, 3), np.float32)
    assert hr.shard_batch(stack, one).shape == stack.shape
    with pytest.raises(ValueError, match="does not split evenly over 2 devices"):
        hr.shard_batch(stack, one * 2)
    with pytest.raises(ValueError, match="takes a stack"):
        hr.shard_batch(np.zeros((4, 5)))
    with pytest.raises(ValueError, match="devices is empty"):
        hr.shard_batch(stack, [])
    with pytest.raises(ValueError, match="do not split evenly over 2 devices"):
        hr.shard_rows(np.zeros((5, 4, 3)), one * 2)


def test_split_rows_refuses_what_it_cannot_split():
    import jax

    count = len(jax.local_devices())
    disc = hr.Discretization("one-sided", "wrap")
    stack = np.asarray(hr.normals_from_height(np.zeros((2, 4 * count, 6)), disc))
    with pytest.raises(ValueError, match="splits one map"):
        hr.reconstruct(stack, disc, hr.FFT(split_rows=True))
    sobel = hr.Discretization("sobel", "wrap")
    with pytest.raises(ValueError, match="not 'sobel'"):
        hr.reconstruct(hr.normals_from_height(np.zeros((4 * count, 6)), sobel), sobel, hr.FFT(split_rows=True))


_BATCH_ON_FOUR_DEVICES = r"""
import os, sys
os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=4 " + sys.argv[1]
import contextlib, io as text_io
from pathlib import Path
import numpy as np
import heightrecon as hr
from heightrecon import io
from heightrecon.cli import main

folder = Path(sys.argv[2])
(folder / "maps").mkdir()
y, x = np.mgrid[0:24, 0:20] / 4.0
disc = hr.Discretization("centred", "wrap", 4.0)
for k in range(6):
    normals = np.asarray(hr.normals_from_height(np.sin(x + k) * np.cos(y - 0.3 * k), disc))
    io.write_image(folder / "maps" / f"m{k}.png", np.asarray(hr.encode(normals)))
flags = ["--scheme", "centred", "--boundary", "wrap", "--scale", "4", "--convention", "opengl", "--format", "npy"]
printed = {}
for count in ("4", "1"):
    out = text_io.StringIO()
    with contextlib.redirect_stdout(out):
        status = main(["batch", str(folder / "maps"), "-o", str(folder / count), "--devices", count, *flags])
    assert status == 0, out.getvalue()
    printed[count] = out.getvalue()
lines = [line for line in printed["4"].splitlines() if " -> " in line]
assert [line.split(" ")[0] for line in lines] == [f"m{k}.png" for k in range(6)], lines  # the folder's order
devices = {line.rsplit("device ", 1)[1] for line in lines}
assert "by 4 devices" in printed["4"] and "device" not in printed["1"].split("batch:")[0]
worst = max(
    float(np.max(np.abs(np.load(folder / "4" / f"m{k}_height.npy") - np.load(folder / "1" / f"m{k}_height.npy"))))
    for k in range(6)
)
err = text_io.StringIO()
with contextlib.redirect_stderr(err):
    status = main(["batch", str(folder / "maps"), "-o", str(folder / "5"), "--devices", "5", *flags])
print(worst, len(devices), status, err.getvalue().strip().splitlines()[-1])
"""


def test_batch_solves_maps_side_by_side_on_four_devices(tmp_path):
    """`heightrecon batch` on 4 host devices: the maps are reported in the folder's order, on more
    than one device, with the heights of one device; more devices than there are is exit 2."""
    done = subprocess.run(
        [sys.executable, "-c", _BATCH_ON_FOUR_DEVICES, FAST_COMPILE_FLAGS, str(tmp_path)],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr
    worst, devices, status, message = done.stdout.strip().split(" ", 3)
    assert float(worst) <= 1e-6 and int(devices) > 1
    assert status == "2" and "--devices 5: this machine has 4 cpu device(s); pass --devices 4 or fewer" in message
