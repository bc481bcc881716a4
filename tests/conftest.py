"""Shared fixtures and the independent references the core tests compare against.

The references here are written straight from the seed's equations (D. Eberly, "Reconstructing a
Height Field from a Normal Map", Eq 3–11) with plain numpy: the height array is padded with the
ghost samples of Section 2.4 and the plain difference of Eq 3 or Eq 5 is taken. They share no code
with `heightrecon`.

x64: modules that check exactness ask for the `x64` fixture (``pytestmark =
pytest.mark.usefixtures("x64")``); it turns 64-bit floats on for that module only, so float32
behaviour elsewhere (the default) is left as users see it.
"""

from __future__ import annotations

import functools
import itertools
import os
import sys

import jax
import numpy as np
import pytest

# The suite compiles hundreds of small programs, and on its small grids their run time is negligible
# beside their compile time. Each xdist worker compiles its own: a persistent cache shared between
# them loaded 254 of the run's 3,262 programs and saved no measurable time (loading one took as long
# as compiling it), while writing every program to it cost about 2 % of the compile time, so the
# workers keep none. And this process's backend compiles without LLVM's expensive passes and with
# XLA's older elemental emitter instead of its fusion emitters, which together halve the compile
# time, and each program's code in one piece: split into parts compiled on threads of their own, as
# XLA does by default, the parts cost a fifth more compile time on the suite's two cores, which its
# two workers keep busy (whole suite: 552 CPU-seconds in the workers against 457). The flags are
# read once, when the backend starts, and the environment is restored after, so subprocesses compile
# as users' processes do unless a test passes these flags on (the notebook kernels, the device and
# cache checks). The arithmetic may differ in the last bits (contractions, the order of sums), and
# no test relies on those bits: each passes under these flags, without the split and with users'
# defaults. HEIGHTRECON_TEST_FAST_COMPILE=off compiles as users do here too.
FAST_COMPILE_FLAGS = " ".join(
    (
        "--xla_backend_optimization_level=0",
        "--xla_llvm_disable_expensive_passes=true",
        "--xla_cpu_use_fusion_emitters=false",
        "--xla_cpu_parallel_codegen_split_count=1",
    )
)


def _start_backend_with_fast_compilation() -> None:
    if os.environ.get("HEIGHTRECON_TEST_FAST_COMPILE") == "off":
        return
    user_flags = os.environ.get("XLA_FLAGS")
    os.environ["XLA_FLAGS"] = f"{user_flags or ''} {FAST_COMPILE_FLAGS}".strip()
    try:
        jax.devices()
    finally:
        if user_flags is None:
            del os.environ["XLA_FLAGS"]
        else:
            os.environ["XLA_FLAGS"] = user_flags


def pytest_configure(config):
    # Command lines the tests start keep no compiled programs in the user's cache folder; the test
    # of that cache names its own folder.
    os.environ.setdefault("HEIGHTRECON_CACHE_DIR", "off")
    _start_backend_with_fast_compilation()


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config):
    if hasattr(config, "workerinput"):
        # An xdist worker has sent its results (``workerfinished``) and every other hook has run:
        # what is left is the interpreter's teardown, in which JAX frees the run's thousand
        # compiled programs one by one (seconds, while the controller waits to print the
        # summary). The process's memory goes back to the system at exit either way.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)


SCHEMES = ("one-sided", "centred")
BOUNDARIES = ("wrap", "extrapolate", "duplicate", "free")
Y_AXES = ("down", "up")
#: Fewest samples per axis that each scheme's rules are defined on (Eq 7 reads h[n-2], Eq 9 h[n-3]).
MIN_SAMPLES = {"one-sided": 2, "centred": 3}

#: Every (scheme, boundary, y_axis, left_handed) combination.
COMBINATIONS = tuple(itertools.product(SCHEMES, BOUNDARIES, Y_AXES, (False, True)))


def combination_id(combo) -> str:
    scheme, boundary, y_axis, left = combo
    return f"{scheme}-{boundary}-y{y_axis}-{'left' if left else 'right'}"


_LOWERED = "/jax/core/compile/jaxpr_to_mlir_module_duration"
_lowered: list[str] = []
jax.monitoring.register_event_duration_secs_listener(
    lambda event, duration, **kwargs: _lowered.append(event) if event == _LOWERED else None
)


@pytest.fixture
def lowered_programs():
    """How many programs this process has lowered so far (a call: ``lowered_programs()``): one
    per compilation, whether or not a cache then holds its binary."""
    return lambda: len(_lowered)


@pytest.fixture(scope="module")
def x64():
    """64-bit floats for the whole module that uses it."""
    with jax.enable_x64(True):
        yield


@functools.partial(jax.jit, static_argnums=(0, 2))
def apply_each(fn, x, discs):
    """``tuple(fn(x, d) for d in discs)`` as one compiled program (one compilation instead of
    one per discretization keeps the suite fast)."""
    return tuple(fn(x, d) for d in discs)


# --------------------------------------------------------------------------------------------
# Ghost-cell reference of the seed's boundary rules (Section 2.4), numpy only.
# --------------------------------------------------------------------------------------------


def ghost_difference(h: np.ndarray, scheme: str, boundary: str, *, fill: bool) -> np.ndarray:
    """Raw differences along the last axis, from ghost samples per Eq 7–11.

    One-sided: ``d[e] = h[e+1] - h[e]`` (Eq 3) with the ghost ``h[n]``. Centred:
    ``d[e] = h[e+1] - h[e-1]`` (Eq 5) with the ghosts ``h[-1]`` and ``h[n]``.

    The free boundary defines no ghost: its boundary differences are missing. They are 0 when
    ``fill`` is False (no equation) and copy their neighbour's estimate when ``fill`` is True (the
    forward model).
    """
    h = np.asarray(h, dtype=np.float64)
    n = h.shape[-1]
    if n == 1:  # a strip: the wrap-around ghost is the sample itself (Eq 8, 11); free has none
        return np.zeros_like(h)
    first, second, third = h[..., 0], h[..., 1], h[..., 2] if n > 2 else None
    last, last2 = h[..., n - 1], h[..., n - 2]
    last3 = h[..., n - 3] if n > 2 else None
    if scheme == "one-sided":
        if boundary == "wrap":  # Eq 8: h[c] = h[0]
            ghost_hi = first
        elif boundary in ("extrapolate", "duplicate"):  # Eq 7 (both rules, one-sided)
            ghost_hi = 2 * last - last2
        else:
            ghost_hi = np.full_like(last, np.nan)
        padded = np.concatenate([h, ghost_hi[..., None]], axis=-1)
        d = padded[..., 1:] - padded[..., :-1]
        if boundary == "free":
            d[..., n - 1] = d[..., n - 2] if fill else 0.0
        return d
    if boundary == "wrap":  # Eq 11
        ghost_lo, ghost_hi = last, first
    elif boundary == "extrapolate":  # Eq 10
        ghost_lo, ghost_hi = 2 * first - second, 2 * last - last2
    elif boundary == "duplicate":  # Eq 9
        ghost_lo = first + second - third
        ghost_hi = last + last2 - last3
    else:
        ghost_lo = ghost_hi = np.full_like(last, np.nan)
    padded = np.concatenate([ghost_lo[..., None], h, ghost_hi[..., None]], axis=-1)
    d = padded[..., 2:] - padded[..., :-2]
    if boundary == "free":
        d[..., 0] = d[..., 1] if fill else 0.0
        d[..., n - 1] = d[..., n - 2] if fill else 0.0
    return d


def ghost_defined(n: int, scheme: str, boundary: str) -> np.ndarray:
    """Which of the ``n`` differences along an axis are equations (all but a free boundary's)."""
    defined = np.ones(n, dtype=bool)
    if n == 1:
        return defined if boundary == "wrap" else ~defined
    if boundary == "free":
        defined[-1] = False
        if scheme == "centred":
            defined[0] = False
    return defined


def ghost_gradient(h, scheme, boundary, scale, y_axis, *, fill: bool):
    """``(p, q)`` on the image grid ``[row, column]``: ``p`` along x (columns), ``q`` along y.

    For ``y_axis="up"`` the y samples are the rows read bottom-up, so the y difference runs up the
    image (centred: ``h[row-1] - h[row+1]``).
    """
    h = np.asarray(h, dtype=np.float64)
    sx, sy = scale
    p = sx * ghost_difference(h, scheme, boundary, fill=fill)
    columns = np.swapaxes(h, -1, -2)  # y samples along the last axis, y grows with the row index
    if y_axis == "up":
        columns = columns[..., ::-1]
    dy = ghost_difference(columns, scheme, boundary, fill=fill)
    if y_axis == "up":
        dy = dy[..., ::-1]
    q = sy * np.swapaxes(dy, -1, -2)
    return p, q


def eq1_normals(p, q, sign):
    """Eq 1 written out: ``(s p, s q, 1) / sqrt(1 + p² + q²)``. For the scaled differences
    ``p = σ dx``, ``q = σ dy``, ``s`` is -1 for right-handed maps and +1 for left-handed ones
    (Eq 4 / Eq 6, Section 2.3); for the library's slopes it is `Discretization.normal_sign`."""
    length = np.sqrt(1.0 + p**2 + q**2)
    return np.stack([sign * p / length, sign * q / length, 1.0 / length], axis=-1)


def reference_normals(h, scheme, boundary, scale, y_axis, left_handed):
    """Eq 4 / Eq 6 on the ghost-cell slopes: ``(∓σ dx, ∓σ dy, 1) / sqrt(1 + (σ dx)² + (σ dy)²)``,
    minus signs for right-handed maps, plus for left-handed ones (Section 2.3)."""
    p, q = ghost_gradient(h, scheme, boundary, scale, y_axis, fill=True)
    return eq1_normals(p, q, 1.0 if left_handed else -1.0)


def ghost_matrix(scheme, boundary, scale, y_axis, shape) -> np.ndarray:
    """The dense ``(2HW) × (HW)`` matrix of the reference gradient (fill=False), rows ``[p, q]``."""
    height, width = shape
    size = height * width
    basis = np.eye(size).reshape(size, height, width)
    p, q = ghost_gradient(basis, scheme, boundary, scale, y_axis, fill=False)
    return np.concatenate([p.reshape(size, size), q.reshape(size, size)], axis=1).T


def null_basis(matrix: np.ndarray, rtol: float = 1e-10) -> np.ndarray:
    """Orthonormal basis (columns) of the null space of `matrix`, by dense SVD."""
    _, s, vt = np.linalg.svd(matrix, full_matrices=False)  # matrices here are tall or square
    rank = int(np.sum(s > rtol * s[0])) if s.size else 0
    return vt[rank:].T


def seed_frame(x: np.ndarray, y_axis: str) -> np.ndarray:
    """Image rows → the seed's ``j`` index (y grows with ``j``): reversed rows for y up."""
    x = np.asarray(x)
    return x[..., ::-1, :] if y_axis == "up" else x


def disk_mask(shape, radius):
    """A disc of `radius` pixels about the grid's centre."""
    rows, cols = np.indices(shape)
    return (rows - shape[0] / 2 + 0.5) ** 2 + (cols - shape[1] / 2 + 0.5) ** 2 < radius**2


def second_difference_rows(n, periodic):
    """The rows of the second difference on `n` samples that the rule defines (all when `periodic`)."""
    r = np.zeros((n, n))
    for e in range(n) if periodic else range(1, n - 1):
        r[e, [(e - 1) % n, e, (e + 1) % n]] += [1.0, -2.0, 1.0]
    return r


def masked_lstsq(disc, shape, mask, p, q, weight):
    """The minimum-norm least squares of the counted rows, by `numpy.linalg.lstsq` on the dense
    matrix: a slope row counts where every pixel it reads with a nonzero coefficient is inside the
    mask, a second difference where its three samples are (and lie on the grid unless the rule
    wraps); the unknowns are the pixels inside."""
    from heightrecon import gradient_matrix

    height, width = shape
    d = gradient_matrix(disc, shape)
    inside = mask.ravel()
    rows = np.any(d != 0, axis=1) & ~np.any(d[:, ~inside] != 0, axis=1)  # defined, reading only inside
    curvature = np.concatenate(
        [
            np.kron(np.eye(height), second_difference_rows(width, disc.periodic)),
            np.kron(second_difference_rows(height, disc.periodic), np.eye(width)),
        ]
    )
    curvature = curvature[(curvature[:, ~inside] == 0).all(axis=1) & (curvature != 0).any(axis=1)]
    matrix = np.concatenate([d[rows][:, inside], np.sqrt(weight) * curvature[:, inside]])
    g = np.concatenate([np.concatenate([p.ravel(), q.ravel()])[rows], np.zeros(len(curvature))])
    out = np.full(shape, np.nan)
    out[mask] = np.linalg.lstsq(matrix, g, rcond=None)[0]
    return out
