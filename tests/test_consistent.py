"""`Consistent`: heights whose normal map re-encodes to the given codes, against an exact QP on a
strip (the constrained least squares solved by bisection), the forward model's own re-encoding on
every boundary rule and storage, masks, the straight-through gradient and bad input (float64)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize
from conftest import eq1_normals

import heightrecon as hr
from heightrecon._cells import _SPARSE_PIXELS, at_pixels, code_cells, project
from heightrecon._gradient import valid_mask

pytestmark = pytest.mark.usefixtures("x64")

SHAPE = (20, 24)


def smooth_surface(shape=SHAPE):
    y, x = np.mgrid[0 : shape[0], 0 : shape[1]] / 6.0
    return 0.5 * np.sin(x + 0.3) * np.cos(0.8 * y) + 0.1 * x


def reencoded_share(height, codes, disc, bits, rounding) -> float:
    """The share of pixels whose codes the forward model (Eq 1–6, the seed's storage) gives back."""
    again = np.asarray(hr.encode(hr.normals_from_height(jnp.asarray(height), disc), bits=bits, rounding=rounding))
    return float(np.mean(np.all(again == codes, axis=-1)))


def test_the_solution_is_the_constrained_least_squares_of_a_dense_solver():
    """On an 8 × 8 map the method's problem, ``min ‖D h − g‖²`` with every normal of ``D h`` in
    its code's interval (narrowed by the margin), is small enough for SLSQP on the dense stencil
    matrix, with the constraints written in normal space from the seed's storage rule. ADMM run
    to a tight residual reaches the same objective and heights."""
    shape = (8, 8)
    y, x = np.mgrid[0 : shape[0], 0 : shape[1]] * (2 * np.pi / 8)
    truth = 0.03 * np.sin(x + 0.3) * np.cos(y)
    disc = hr.Discretization("one-sided", "wrap", 4.0)
    codes = np.asarray(hr.encode(hr.normals_from_height(truth, disc), bits=8))
    least_squares = np.asarray(hr.reconstruct(codes, disc, "fft").height)
    assert reencoded_share(least_squares, codes, disc, 8, "truncate") < 0.9  # the cells bind
    margin = 0.02
    result = hr.reconstruct(codes, disc, hr.Consistent(rtol=1e-12, max_steps=5000, margin=margin))
    assert bool(result.converged) and float(result.reencoded) == 1.0

    matrix = np.asarray(hr.gradient_matrix(disc, shape))
    decoded = np.asarray(hr.decode(codes))
    g = np.concatenate([np.ravel(slope) for slope in hr.slopes_from_normals(decoded, disc)])
    inset = margin * 2 / 255
    c = codes.reshape(-1, 3).astype(float)
    # Code c holds [c/127.5 - 1, (c+1)/127.5 - 1), open at its top; N2 = 1 itself is the top code.
    low = c / 127.5 - 1 + inset
    high = np.minimum((c + 1) / 127.5 - 1 - inset, 1 - 4 * np.finfo(float).eps)
    pixels = shape[0] * shape[1]

    def normals_of(h):
        d = matrix @ h
        p, q = d[:pixels], d[pixels:]
        return eq1_normals(p, q, disc.normal_sign)

    reference = scipy.optimize.minimize(
        lambda h: np.sum((matrix @ h - g) ** 2),
        least_squares.ravel(),
        jac=lambda h: 2 * matrix.T @ (matrix @ h - g),
        constraints=[
            {"type": "ineq", "fun": lambda h: (normals_of(h) - low).ravel()},
            {"type": "ineq", "fun": lambda h: (high - normals_of(h)).ravel()},
            {"type": "eq", "fun": lambda h: np.array([h.mean()])},
        ],
        method="SLSQP",
        options={"ftol": 1e-16, "maxiter": 2000},
    )
    height = np.asarray(result.height).ravel()
    objective = np.sum((matrix @ height - g) ** 2)
    assert objective == pytest.approx(reference.fun, rel=1e-6)  # 5e-8 measured
    np.testing.assert_allclose(height, reference.x, atol=1e-5 * np.ptp(height))  # 8e-7 measured


@pytest.mark.parametrize("size", [4000, 70_000])  # the second searches the circle run by run (`at_pixels`)
def test_projection_keeps_slopes_inside_and_moves_outside_ones_into_the_cell(size):
    rng = np.random.default_rng(3)
    disc = hr.Discretization("centred", "wrap", 4.0, left_handed=True)
    p, q = rng.normal(scale=0.15, size=(2, size))
    projected = jax.jit(project, static_argnums=(3, 4))
    for bits, rounding in ((8, "truncate"), (8, "round"), (16, "truncate")):
        codes = hr.encode(hr.normals_from_slopes(jnp.asarray(p), jnp.asarray(q), disc), bits=bits, rounding=rounding)
        cells = code_cells(codes, bits, rounding, jnp.float64, 0.0)
        kept_p, kept_q = projected(jnp.asarray(p), jnp.asarray(q), cells, disc.normal_sign, 2)
        np.testing.assert_allclose(np.asarray(kept_p), p, atol=1e-12)
        np.testing.assert_allclose(np.asarray(kept_q), q, atol=1e-12)
        step = 2 / (2**bits - 1)
        moved = (
            jnp.asarray(p + rng.normal(scale=step, size=p.shape)),
            jnp.asarray(q + rng.normal(scale=step, size=q.shape)),
        )
        narrowed = code_cells(codes, bits, rounding, jnp.float64, 0.02)
        shares = []
        for rounds in (2, 6):  # each round updates the bends of the slabs
            inside = projected(*moved, narrowed, disc.normal_sign, rounds)
            again = hr.encode(hr.normals_from_slopes(*inside, disc), bits=bits, rounding=rounding)
            shares.append(float(np.mean(np.all(np.asarray(again) == np.asarray(codes), axis=-1))))
        assert min(shares) >= 0.999, shares  # measured 0.9995-0.99975 (2 rounds), 0.99975-1 (6)


@pytest.mark.parametrize("share", [0.0, 0.002, 0.3, 1.0])
def test_a_function_evaluated_only_where_needed_is_the_where_of_it(share):
    rng = np.random.default_rng(5)
    shape = (2, 181, 197)  # above the sparse threshold, and not a whole number of runs
    assert np.prod(shape) >= _SPARSE_PIXELS
    x, y = rng.normal(size=(2, *shape)).astype(np.float32)
    needed = rng.random(shape) < share

    def function(a, b):
        return jnp.sqrt(a * a + b * b), a * b - 1

    fields = (jnp.asarray(x), jnp.asarray(y))
    got = jax.jit(lambda m, f: at_pixels(m, function, f, f))(jnp.asarray(needed), fields)
    np.testing.assert_allclose(np.asarray(got[0]), np.where(needed, np.hypot(x, y), x), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(got[1]), np.where(needed, x * y - 1, y), rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize(
    ("scheme", "boundary", "bits", "rounding"),
    [
        # every rule at the seed's storage, the other storages on one periodic and one other rule
        ("one-sided", "wrap", 8, "truncate"),
        ("one-sided", "free", 8, "truncate"),
        ("centred", "wrap", 8, "truncate"),
        ("centred", "extrapolate", 8, "truncate"),
        ("centred", "duplicate", 8, "truncate"),
        ("centred", "wrap", 8, "round"),
        ("one-sided", "free", 8, "round"),
        ("one-sided", "wrap", 16, "truncate"),
        ("centred", "extrapolate", 16, "truncate"),
        # an operator other tools use: the smoothing's own copies on a free boundary (the float32
        # suite adds the spectral derivative's global stencil)
        ("sobel", "free", 8, "round"),
    ],
)
def test_heights_re_encode_to_the_codes(scheme, boundary, bits, rounding):
    truth = smooth_surface()
    disc = hr.Discretization(scheme, boundary, 4.0, y_axis="up")
    codes = np.asarray(hr.encode(hr.normals_from_height(truth, disc), bits=bits, rounding=rounding))
    least_squares = hr.reconstruct(codes, disc, rounding=rounding)
    result = hr.reconstruct(codes, disc, "consistent", rounding=rounding)
    share = reencoded_share(result.height, codes, disc, bits, rounding)
    assert float(result.reencoded) == pytest.approx(share)
    assert share >= 0.995
    assert share >= reencoded_share(least_squares.height, codes, disc, bits, rounding)
    assert result.method == "consistent" and result.height.dtype == np.float64
    error = np.sqrt(np.mean((np.asarray(result.height) - truth - np.mean(result.height - truth)) ** 2))
    ls_error = np.sqrt(np.mean((np.asarray(least_squares.height) - truth - np.mean(least_squares.height - truth)) ** 2))
    # Moved into the cells, it stays at least squares' accuracy: 0.92-1.09 of its error measured
    # here (the benchmark has the full account).
    assert error <= 1.25 * ls_error


@pytest.mark.parametrize("rounding", ["truncate", "round"])
def test_a_level_plateau_comes_back_level(rounding):
    """Level normals sit on a cell's edge: truncated, the top z code means N2 = 1 exactly;
    rounded, N0 = 0 is the low end of code 128, whose neighbour 127 excludes it, and around a
    closed plateau only level slopes stay in the cells. Least squares leaves rounding errors of
    both signs there; the consistent heights are level exactly."""
    y, x = np.mgrid[0:24, 0:24]
    r = np.hypot(x - 11.5, y - 11.5)
    truth = np.where(r**2 < 30, np.cos(r / 6) - np.cos(np.sqrt(30) / 6), 0)
    disc = hr.Discretization("one-sided", "wrap", 4.0)
    codes = np.asarray(hr.encode(hr.normals_from_height(truth, disc), bits=8, rounding=rounding))
    level = np.all(codes == ((127, 127, 255) if rounding == "truncate" else (128, 128, 255)), axis=-1)
    assert level.mean() > 0.5
    least_squares = hr.reconstruct(codes, disc, rounding=rounding).height
    assert reencoded_share(least_squares, codes, disc, 8, rounding) < 0.9
    result = hr.reconstruct(codes, disc, "consistent", rounding=rounding)
    assert reencoded_share(result.height, codes, disc, 8, rounding) >= 0.995
    p, q = hr.height_gradient(result.height, disc)
    assert np.count_nonzero((np.asarray(p)[level] == 0) & (np.asarray(q)[level] == 0)) >= 0.95 * level.sum()


@pytest.mark.parametrize(("scheme", "boundary"), [("centred", "wrap"), ("sobel", "free")])
def test_a_masked_map_re_encodes_inside_and_is_nan_outside(scheme, boundary):
    truth = smooth_surface()
    y, x = np.mgrid[0 : SHAPE[0], 0 : SHAPE[1]]
    mask = (x - 12) ** 2 + (y - 10) ** 2 < 64
    disc = hr.Discretization(scheme, boundary, 4.0)
    codes = np.asarray(hr.encode(hr.normals_from_height(truth, disc), bits=8))
    result = hr.reconstruct(codes, disc, "consistent", mask=mask)
    height = np.asarray(result.height)
    assert np.all(np.isnan(height[~mask])) and np.all(np.isfinite(height[mask]))
    filled = np.where(mask, height, 0)
    again = np.asarray(hr.encode(hr.normals_from_height(jnp.asarray(filled), disc), bits=8))
    valid_x, valid_y = valid_mask(disc, SHAPE, mask)
    counted = valid_x & valid_y  # pixels whose both slopes read only pixels inside
    share = np.mean(np.all(again == codes, axis=-1)[counted])
    assert share >= 0.995
    assert float(result.reencoded) >= 0.99


def test_decoded_normals_with_bits_give_the_same_heights_as_the_codes():
    truth = smooth_surface()
    disc = hr.Discretization("one-sided", "free", 4.0)
    codes = np.asarray(hr.encode(hr.normals_from_height(truth, disc), bits=8, rounding="round"))
    decoded = np.asarray(hr.decode(codes, rounding="round"))
    from_codes = hr.reconstruct(codes, disc, "consistent", rounding="round")
    from_normals = hr.reconstruct(decoded, disc, "consistent", bits=8, rounding="round")
    np.testing.assert_allclose(np.asarray(from_normals.height), np.asarray(from_codes.height), atol=1e-12)


def test_gradients_are_those_of_least_squares():
    """The documented straight-through choice: ``jax.grad`` through `Consistent` is the gradient
    of the least-squares height of the same problem (itself checked against finite differences
    in test_differentiation), while the heights are the consistent ones."""
    truth = smooth_surface((12, 14))
    disc = hr.Discretization("centred", "wrap", 4.0)
    codes = np.asarray(hr.encode(hr.normals_from_height(truth, disc), bits=8))
    decoded = jnp.asarray(hr.decode(codes))
    weights = jnp.asarray(np.random.default_rng(0).normal(size=truth.shape))

    def loss(method):
        return lambda n: jnp.sum(weights * hr.reconstruct(n, disc, method, bits=8).height)

    consistent_gradient = jax.jit(jax.grad(loss("consistent")))(decoded)
    least_squares_gradient = jax.jit(jax.grad(loss("fft")))(decoded)
    np.testing.assert_allclose(np.asarray(consistent_gradient), np.asarray(least_squares_gradient), atol=1e-12)
    assert np.any(np.asarray(consistent_gradient) != 0)


def test_a_batch_is_solved_map_by_map():
    truth = np.stack([smooth_surface(), 0.5 * smooth_surface()[::-1]])
    disc = hr.Discretization("one-sided", "wrap", 4.0)
    codes = np.asarray(hr.encode(hr.normals_from_height(truth, disc), bits=8))
    result = hr.reconstruct(codes, disc, "consistent")
    assert result.height.shape == truth.shape and result.reencoded.shape == (2,)
    for k in range(2):
        assert reencoded_share(result.height[k], codes[k], disc, 8, "truncate") == pytest.approx(
            float(result.reencoded[k])
        )


def test_normals_decoded_by_another_rule_are_refused_with_the_rule_to_pass():
    """Decoded normals must be the codes of the rule `reconstruct` is told: the other rule's sit
    half a code off their cells (the accuracy suite measured 4–105× least squares' error that
    way), and renormalized or undecoded normals are no code's at all."""
    disc = hr.Discretization("one-sided", "free", 4.0)
    codes = np.asarray(hr.encode(hr.normals_from_height(smooth_surface(), disc), bits=8, rounding="round"))
    rounded = np.asarray(hr.decode(codes, rounding="round"))
    with pytest.raises(ValueError, match=r"not 8-bit codes decoded by the truncate rule.*pass rounding='round'"):
        hr.reconstruct(rounded, disc, "consistent", bits=8)
    renormalized = np.asarray(hr.decode(codes, rounding="round", renormalize=True))
    with pytest.raises(ValueError, match="pass the integer codes themselves"):
        hr.reconstruct(renormalized, disc, "consistent", bits=8, rounding="round")
    hr.reconstruct(rounded, disc, bits=8)  # least squares reads no cells: no check


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda n, d: hr.reconstruct(n, d, "consistent"), "needs the map's codes"),
        (
            lambda n, d: hr.reconstruct(
                n, hr.Discretization("spectral", "wrap"), "consistent", bits=8, mask=np.ones(n.shape[:2], bool)
            ),
            "spectral derivative reads every pixel",
        ),
        (
            lambda n, d: hr.reconstruct(
                n, hr.Discretization("one-sided", "free"), "consistent", bits=8, boundary_heights=0
            ),
            "boundary_heights",
        ),
        (lambda n, d: hr.Consistent(penalty=0), "penalty must be a positive number"),
        (lambda n, d: hr.Consistent(max_steps=0), "max_steps must be a positive integer"),
        (lambda n, d: hr.Consistent(margin=0.5), "margin must lie in"),
        (lambda n, d: hr.Consistent(relaxation=2.0), "relaxation must lie in"),
        (lambda n, d: hr.Consistent(rtol=0.0), "rtol must be a positive number"),
        (lambda n, d: hr.Consistent(feasibility_sweeps=-1), "feasibility_sweeps must be a non-negative integer"),
        (lambda n, d: hr.Consistent(polish_sweeps=-1), "polish_sweeps must be a non-negative integer"),
        (lambda n, d: hr.Consistent(least_squares=hr.Consistent()), "least-squares method"),
        (
            lambda n, d: hr.reconstruct(
                n, hr.Discretization("one-sided", "free"), hr.Consistent(least_squares=hr.FFT()), bits=8
            ),
            "needs a wrap-around",
        ),
        (  # once refused as "method 'cg' solves one map at a time", a method the caller never named
            lambda n, d: hr.reconstruct(np.stack([n, n]), d, "consistent", bits=8, mask=np.ones(n.shape[:2], bool)),
            r"method 'consistent' solves one map at a time here: with a mask its steps are CG solves; got a stack "
            r"of shape \(2, 8, 8\)\. Use jax.vmap",
        ),
    ],
)
def test_bad_settings_are_refused(call, message):
    disc = hr.Discretization("one-sided", "wrap", 4.0)
    normals = np.asarray(hr.normals_from_height(smooth_surface((8, 8)), disc))
    with pytest.raises(ValueError, match=message):
        call(normals, disc)


def test_a_noisy_map_gets_least_squares():
    """Noise makes the codes no height's: the loop stops short, re-encoding fewer pixels than least
    squares, whose heights are then returned (the last iterate was up to 22× least squares' error
    in the accuracy suite), with `converged` False and the share they re-encode, checked here by
    re-encoding them."""
    disc = hr.Discretization("centred", "extrapolate", 4.0)
    truth = np.asarray(hr.surfaces.bricks((64, 64), rows=4, columns=2))
    normals = np.asarray(hr.normals_from_height(truth, disc))
    normals = normals + np.random.default_rng(0).normal(scale=0.03, size=normals.shape)
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    codes = np.asarray(hr.encode(normals, rounding="round"))
    result = hr.reconstruct(codes, disc, hr.Consistent(max_steps=20), rounding="round")
    least_squares = hr.reconstruct(codes, disc, rounding="round")
    assert not bool(result.converged)
    error = float(hr.rmse_modulo_null_space(result.height, truth, disc))
    assert error <= 1.01 * float(hr.rmse_modulo_null_space(least_squares.height, truth, disc))
    again = np.asarray(hr.encode(hr.normals_from_height(result.height, disc), rounding="round"))
    np.testing.assert_allclose(float(result.reencoded), np.mean(np.all(again == codes, axis=-1)), atol=1e-12)
