import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from workbench import ConfigurationError, FlexibleBoom, PlatformParams
from workbench.model import CylinderGeometry

angles = st.floats(-np.pi, np.pi, allow_nan=False)
small = st.floats(-0.05, 0.05, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(th1=angles, th2=angles, d=st.tuples(small, small, small, small), load=st.floats(0.0, 400.0))
def test_mass_matrix_symmetric_positive_definite(boom, th1, th2, d, load):
    x = np.zeros(12)
    x[:6] = [th1, th2, *d]
    H = boom.mass(x, PlatformParams(load_mass=load))
    assert np.allclose(H, H.T, rtol=0, atol=1e-9 * np.abs(H).max())
    assert np.linalg.eigvalsh(H).min() > 0


def test_mass_matrix_blocks_as_erratum_1(boom):
    """Hbar = [[M, V], [V^T, H]] with H = diag(m1/2, m1/2, m2/2, m2/2) (eq. 2, 5)."""
    p = boom.params
    x = np.zeros(12)
    x[:2] = [1.0, 0.3]
    Hb = boom.mass(x)
    assert np.allclose(np.diag(Hb[2:, 2:]), [325, 325, 275, 275])
    assert Hb[0, 2] == pytest.approx(p.beam1_mass * p.beam1_length / np.pi)
    assert Hb[2, 0] == pytest.approx(p.beam1_mass * p.beam1_length / np.pi)
    assert Hb[1, 4] == pytest.approx(p.beam2_mass * p.beam2_length / np.pi)
    assert Hb[0, 0] == pytest.approx((650 / 3 + 550 + 200) * 7.5**2)


def test_erratum_2_modal_acceleration_enters_theta_rows(boom):
    """The theta rows hold V q'' (a force), not V q': Hbar dx2 = Q - bias, and neither the
    bias nor the accelerations depend on the modal rates (checked at non-zero rates)."""
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.normal(size=6) * [1, 1, 1e-3, 1e-3, 1e-3, 1e-3], rng.normal(size=6)])
    u = rng.normal(size=6) * 1e3
    acc = boom.rhs(x, u)[6:]
    bias = np.asarray(boom.bias(x, boom.param_vector())).ravel()
    assert np.allclose(boom.mass(x) @ acc, u - bias, rtol=1e-10, atol=1e-6)
    x_fast = x.copy()
    x_fast[8:] += [3.0, -2.0, 4.0, 1.0]  # modal rates only
    bias_fast = np.asarray(boom.bias(x_fast, boom.param_vector())).ravel()
    assert np.array_equal(bias_fast[:2], bias[:2])
    assert np.allclose(boom.rhs(x_fast, u)[6:], acc, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("th1,th2", [(2 * np.pi / 3, 0.0), (0.5, -0.4), (1.2, 1.0)])
@pytest.mark.parametrize("load", [0.0, 200.0, 300.0])
def test_equilibrium_residual(boom, th1, th2, load):
    p = PlatformParams(load_mass=load)
    eq = boom.equilibrium(th1, th2, p)
    assert np.max(np.abs(boom.rhs(eq.x, eq.u, p))) < 1e-9
    # holding torques are the gravity moments of eq. (4)
    g = 9.81
    assert eq.u[1] == pytest.approx((550 / 2 + load) * g * 8.5 * np.cos(th2))
    assert eq.u[0] == pytest.approx((650 / 2 + 550 + load) * g * 7.5 * np.cos(th1))
    assert np.allclose(eq.u[2:], 0.0)


def test_platform_position(boom):
    x = np.zeros(12)
    x[:2] = [np.pi / 2, 0.0]
    assert np.allclose(boom.platform_position(x), [8.5, 7.5])
    xs = np.tile(x, (3, 1))
    assert boom.platform_position(xs).shape == (3, 2)


def test_bad_inputs_are_reported(boom):
    with pytest.raises(ValueError, match=r"x must have shape \(12,\)"):
        boom.rhs(np.zeros(11), np.zeros(6))
    with pytest.raises(ValueError, match=r"u\[2\]"):
        boom.rhs(np.zeros(12), [0, 0, np.nan, 0, 0, 0])
    with pytest.raises(ValueError, match="theta1"):
        boom.equilibrium(np.inf, 0.0)
    with pytest.raises(ValueError, match="model"):
        FlexibleBoom(model="rigid")
    with pytest.raises(ConfigurationError, match="PlatformParams") as err:
        FlexibleBoom(params={"load_mass": 1})
    assert err.value.field == "params"


def test_one_function_serves_every_parameter_set(boom):
    x = np.zeros(12)
    x[:2] = [1.0, 0.2]
    u = np.zeros(6)
    heavy = PlatformParams(load_mass=300.0)
    a = boom.rhs(x, u, heavy)
    b = FlexibleBoom(heavy).rhs(x, u)
    assert np.allclose(a, b)
    assert not np.allclose(a, boom.rhs(x, u))


# ---------------------------------------------------------------------- plant variant
def test_plant_variant_is_frozen_validated_and_names_the_field():
    import dataclasses
    import pickle

    from workbench import PlantVariant

    v = PlantVariant()
    assert (v.model, v.modes, v.damping_ratio, v.actuation, v.cylinders) == (
        "paper",
        2,
        0.0,
        "full",
        None,
    )
    assert v.is_paper and (v.n_coordinates, v.n_states, v.n_inputs) == (6, 12, 6)
    with pytest.raises(dataclasses.FrozenInstanceError):
        v.modes = 3
    cyl = PlantVariant("lagrange", 3, 0.01, "cylinders")
    assert cyl.cylinders is not None and (cyl.n_states, cyl.n_inputs) == (16, 2)
    assert {cyl: 1}[PlantVariant("lagrange", 3, 0.01, "cylinders")] == 1  # hashable key
    bad = [
        (dict(model="rigid"), "model", "rigid"),
        (dict(model="lagrange", modes=5), "modes", 5),
        (dict(model="lagrange", modes=True), "modes", True),
        (dict(modes=1), "modes", 1),
        (dict(model="lagrange", damping_ratio=-0.1), "damping_ratio", -0.1),
        (dict(damping_ratio=0.02), "damping_ratio", 0.02),
        (dict(actuation="hydraulic"), "actuation", "hydraulic"),
        (dict(cylinders=CylinderGeometry()), "cylinders", CylinderGeometry()),
        (dict(actuation="cylinders", cylinders=(1, 2)), "cylinders", (1, 2)),
    ]
    for kwargs, field, value in bad:
        with pytest.raises(ConfigurationError, match=rf"PlantVariant\.{field}") as err:
            PlantVariant(**kwargs)
        assert (err.value.field, err.value.value) == (field, value)
        again = pickle.loads(pickle.dumps(err.value))  # across a worker pool
        assert (type(again), again.field, str(again)) == (ConfigurationError, field, str(err.value))


def test_variant_builds_its_boom_once():
    from workbench import PlantVariant

    v = PlantVariant("lagrange", 1, 0.02)
    assert (
        FlexibleBoom.from_variant(v)
        is FlexibleBoom.from_variant(v)
        is FlexibleBoom.from_variant(PlantVariant("lagrange", 1, 0.02))
    )
    assert FlexibleBoom.from_variant(v).variant == v
    boom = FlexibleBoom.from_variant(v, PlatformParams(load_mass=0.0))
    assert boom.params.load_mass == 0.0 and boom.variant == v
    x, u = np.full(boom.n_states, 0.1), np.full(boom.n_inputs, 10.0)
    np.testing.assert_array_equal(
        boom.rhs(x, u), FlexibleBoom.from_variant(v).rhs(x, u, boom.params)
    )
    with pytest.raises(ConfigurationError, match="variant"):
        FlexibleBoom.from_variant({"model": "lagrange"})


# ---------------------------------------------------------------------- linear algebra
def test_block_solve_and_solve2_against_numpy():
    import casadi as ca

    from workbench.model.linalg import block_solve, modal_solve, solve2

    rng = np.random.default_rng(5)
    for n_modes in (1, 2, 4):
        n = 2 + 2 * n_modes
        Hs = ca.SX.sym("H", n, n)
        mask = np.ones((n, n))
        mask[2:, 2:] = np.eye(n - 2)  # the modal block is diagonal (sine modes)
        Hm = Hs * ca.DM(mask)
        R = ca.SX.sym("R", n, 3)
        f = ca.Function("f", [Hs, R], [block_solve(Hm, R), modal_solve(Hm[2:, 2:], R[2:, :])])
        A = rng.normal(size=(n, n))
        H = (A @ A.T + n * np.eye(n)) * mask
        H = (H + H.T) / 2
        r = rng.normal(size=(n, 3))
        a, q = f(H, r)
        np.testing.assert_allclose(np.asarray(a), np.linalg.solve(H, r), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(np.asarray(q), r[2:] / np.diag(H)[2:, None], rtol=1e-14)
    A2 = rng.normal(size=(2, 2)) + 3 * np.eye(2)
    b2 = rng.normal(size=(2, 4))
    np.testing.assert_allclose(
        np.asarray(solve2(ca.DM(A2), ca.DM(b2))), np.linalg.solve(A2, b2), rtol=1e-12
    )


def test_saturate_casadi_and_numpy_agree_with_clip():
    import casadi as ca

    from workbench.model.saturation import saturate

    u = np.array([-3.0, -0.5, 0.0, 0.7, 9.0])
    lim = np.array([1.0, 1.0, 2.0, 0.5, 10.0])
    expected = np.clip(u, -lim, lim)
    np.testing.assert_array_equal(saturate(u, lim), expected)
    np.testing.assert_array_equal(np.asarray(saturate(ca.DM(u), lim)).ravel(), expected)
    assert saturate(u, None) is u
