"""`Discretization`: names, scales and spacings, handedness, y axis, immutability and hashing."""

import dataclasses

import jax
import numpy as np
import pytest

import heightrecon as hr


def test_defaults():
    d = hr.Discretization()
    assert (d.scheme, d.boundary, d.scale, d.left_handed, d.y_axis) == ("one-sided", "wrap", (1.0, 1.0), False, "down")
    assert d.normal_sign == -1.0 and d.periodic


@pytest.mark.parametrize(
    "alias, scheme",
    [
        ("one-sided", "one-sided"),
        ("forward", "one-sided"),
        ("centred", "centred"),
        ("centered", "centred"),
        ("central", "centred"),
        ("Centred", "centred"),
    ],
)
def test_scheme_aliases(alias, scheme):
    assert hr.Discretization(alias).scheme == scheme


@pytest.mark.parametrize(
    "alias, boundary",
    [
        ("wrap", "wrap"),
        ("wrap-around", "wrap"),
        ("periodic", "wrap"),
        ("extrapolate", "extrapolate"),
        ("linear", "extrapolate"),
        ("free", "free"),
    ],
)
def test_boundary_aliases(alias, boundary):
    assert hr.Discretization("centred", alias).boundary == boundary


def test_one_sided_duplicate_is_extrapolate():
    """Eq 9's duplication is Eq 7 for one-sided differences: stored (and equal) as one rule."""
    dup = hr.Discretization("one-sided", "duplicate")
    assert dup.boundary == "extrapolate"
    assert dup == hr.Discretization("one-sided", "extrapolate")
    assert hr.Discretization("centred", "duplicate").boundary == "duplicate"


def test_scale_and_spacing():
    assert hr.Discretization(scale=4).scale == (4.0, 4.0)
    assert hr.Discretization(scale=(2, 3)).scale == (2.0, 3.0)
    # σ = 1/Δ for one-sided (Eq 4), 1/(2Δ) for centred (Eq 6).
    assert hr.Discretization("one-sided", spacing=0.25).scale == (4.0, 4.0)
    assert hr.Discretization("centred", spacing=0.125).scale == (4.0, 4.0)
    assert hr.Discretization("centred", spacing=(0.5, 0.25)).scale == (1.0, 2.0)
    assert hr.Discretization("centred", scale=(1.0, 2.0)).spacing == (0.5, 0.25)
    assert hr.Discretization("one-sided", scale=(4.0, 2.0)).spacing == (0.25, 0.5)
    # The seed's brick example: σ = 4 with centred differences is Δ = 1/8.
    assert hr.seed_example() == hr.Discretization("centred", "wrap", spacing=1 / 8, left_handed=True, y_axis="up")


def test_handedness_and_y_axis():
    assert hr.Discretization(left_handed=True).normal_sign == 1.0
    assert hr.Discretization(y_axis="up").y_axis == "up"
    seed = hr.seed_example()
    assert (seed.scheme, seed.boundary, seed.scale, seed.left_handed, seed.y_axis) == (
        "centred",
        "wrap",
        (4.0, 4.0),
        True,
        "up",
    )


def test_immutable():
    d = hr.Discretization("centred", "wrap", 4.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        d.scale = (1.0, 1.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        d.boundary = "free"
    e = d.replace(boundary="free")
    assert e.boundary == "free" and d.boundary == "wrap"


def test_equality_and_hash():
    a = hr.Discretization("centered", "periodic", 4.0, left_handed=True, y_axis="up")
    b = hr.Discretization("centred", "wrap", (4.0, 4.0), left_handed=True, y_axis="up")
    assert a == b and hash(a) == hash(b)
    assert a == hr.seed_example()
    assert len({a, b, hr.seed_example()}) == 1
    others = [
        a.replace(scheme="one-sided"),
        a.replace(boundary="duplicate"),
        a.replace(scale=2.0),
        a.replace(scale=(4.0, 2.0)),
        a.replace(left_handed=False),
        a.replace(y_axis="down"),
    ]
    assert len(set(others) | {a}) == len(others) + 1
    assert {a: 1}[b] == 1


def test_static_argument_of_jit():
    """A Discretization is a valid static argument, and equal ones share the compiled code."""
    traces = []

    def slope_sum(h, disc):
        traces.append(disc)
        p, q = hr.height_gradient(h, disc)
        return p.sum() + q.sum()

    f = jax.jit(slope_sum, static_argnums=1)
    h = np.arange(12.0).reshape(3, 4)
    f(h, hr.Discretization("centred", "free"))
    f(h, hr.Discretization("central", "free"))
    assert len(traces) == 1
    f(h, hr.Discretization("centred", "extrapolate"))
    assert len(traces) == 2
    normals = jax.jit(hr.normals_from_height, static_argnums=1)(h, hr.seed_example())
    assert normals.shape == (3, 4, 3)


def test_replace_validates():
    d = hr.Discretization()
    with pytest.raises(ValueError, match="scale must be finite and positive"):
        d.replace(scale=-1.0)
    with pytest.raises(ValueError, match="Unknown boundary 'mirror'"):
        d.replace(boundary="mirror")


def test_check_shape():
    assert hr.Discretization("centred", "duplicate").check_shape((3, 3)) == (3, 3)
    assert hr.Discretization("one-sided", "extrapolate").check_shape((2, 2)) == (2, 2)
