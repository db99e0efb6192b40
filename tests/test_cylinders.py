"""Two-cylinder actuation (``actuation="cylinders"``) against independent references.

References: the cylinder geometry written out in NumPy, the statics of the cylinder
forces (torques about the pivots, work on the modal coordinates), finite differences of
the lengths, and the work-energy balance of the simulated motion under constant forces.
"""

import dataclasses

import numpy as np
import pytest

from workbench import (
    FlexibleBoom,
    PlatformParams,
    SolverOptions,
    linearize,
    modal_analysis,
    simulate,
)
from workbench.model import CylinderGeometry, PlantVariant
from workbench.params import ConfigurationError

P = PlatformParams()
GEOMETRIES = {
    "default": CylinderGeometry(),
    "no brackets": CylinderGeometry(rod1_offset=0.0, base2_offset=0.0, rod2_offset=0.0),
    "other": CylinderGeometry(
        base_x=0.8, base_y=-1.2, rod1_position=1.5, rod1_offset=-0.2, base2_position=6.0,
        base2_offset=0.3, rod2_position=1.8, rod2_offset=0.5, force_limits=(3e5, 2e5),
    ),
}  # fmt: skip


@pytest.fixture(scope="module")
def plants():
    out = {}
    for name, geom in GEOMETRIES.items():
        for n in (1, 2, 3):
            out[name, n] = FlexibleBoom(
                model="lagrange", modes=n, actuation="cylinders", cylinders=geom
            )
    return out


def shape(k, s, d):
    return np.sin(k * np.pi * (d - s) / d)


def slope(k, s, d):
    return -(k * np.pi / d) * np.cos(k * np.pi * (d - s) / d)


def pins(q, n, g, p=P):
    """Pins and their derivatives ``d pin / d q`` (2 x nc), from the geometry and statics."""
    d1, d2 = p.beam1_length, p.beam2_length
    nc = 2 + 2 * n
    th1, th2 = q[0], q[1]
    frames = [
        (np.array([np.cos(t), np.sin(t)]), np.array([-np.sin(t), np.cos(t)])) for t in (th1, th2)
    ]
    knuckle = d1 * frames[0][0]
    zcross = np.array([[0.0, -1.0], [1.0, 0.0]])  # z x v

    def pin(beam, a, c):
        e, nv = frames[beam]
        dl = q[2 + beam * n : 2 + (beam + 1) * n]
        d = (d1, d2)[beam]
        origin = np.zeros(2) if beam == 0 else knuckle
        w = sum(dl[k] * shape(k + 1, a, d) for k in range(n))
        psi = sum(dl[k] * slope(k + 1, a, d) for k in range(n))
        r = origin + a * e + w * nv + c * (np.cos(psi) * nv - np.sin(psi) * e)
        D = np.zeros((2, nc))
        D[:, beam] = zcross @ (r - origin)  # rotation of the beam about its root
        if beam == 1:
            D[:, 0] = zcross @ knuckle  # beam 2 translates with the knuckle
        for k in range(n):
            D[:, 2 + beam * n + k] = shape(k + 1, a, d) * nv + c * (
                -np.sin(psi) * nv - np.cos(psi) * e
            ) * slope(k + 1, a, d)
        return r, D

    base1 = np.array([g.base_x, g.base_y])
    rod1, D_rod1 = pin(0, g.rod1_position, g.rod1_offset)
    base2, D_base2 = pin(0, g.base2_position, g.base2_offset)
    rod2, D_rod2 = pin(1, g.rod2_position, g.rod2_offset)
    return base1, (rod1, D_rod1), (base2, D_base2), (rod2, D_rod2)


def statics(q, F, n, g):
    """Generalized forces of the cylinder forces as the work of the pin forces."""
    base1, (rod1, D_rod1), (base2, D_base2), (rod2, D_rod2) = pins(q, n, g)
    u1 = (rod1 - base1) / np.linalg.norm(rod1 - base1)
    u2 = (rod2 - base2) / np.linalg.norm(rod2 - base2)
    lengths = np.array([np.linalg.norm(rod1 - base1), np.linalg.norm(rod2 - base2)])
    # cylinder 1 pushes beam 1 at its rod pin (its base is on the fixed turntable);
    # cylinder 2 pushes beam 2 at its rod pin and beam 1 back at its base pin
    Q = F[0] * u1 @ D_rod1 + F[1] * u2 @ D_rod2 - F[1] * u2 @ D_base2
    return lengths, Q


def random_q(rng, n, deflection=1e-3):
    q = np.zeros(2 + 2 * n)
    q[0] = rng.uniform(np.radians(60), np.radians(170))
    q[1] = q[0] - rng.uniform(np.radians(70), np.radians(175))
    q[2:] = deflection * rng.normal(size=2 * n)
    return q


@pytest.mark.parametrize("name", list(GEOMETRIES))
@pytest.mark.parametrize("n", [1, 2, 3])
def test_generalized_forces_are_the_work_of_the_cylinder_forces(plants, name, n):
    boom = plants[name, n]
    rng = np.random.default_rng(n)
    for _ in range(5):
        q = random_q(rng, n, deflection=0.02)
        x = np.concatenate([q, rng.normal(size=q.size)])  # rates do not enter Q
        F = rng.normal(size=2) * 1e5
        lengths, Q = statics(q, F, n, GEOMETRIES[name])
        B = np.asarray(boom.input_matrix(x, boom.param_vector()))
        assert np.asarray(boom.cylinder_lengths(x, boom.param_vector())).ravel() == pytest.approx(
            lengths, rel=1e-13
        )
        assert np.abs(B @ F - Q).max() <= 1e-11 * np.abs(Q).max()


def test_jacobian_matches_finite_differences_of_the_lengths(plants):
    boom = plants["default", 2]
    p = boom.param_vector()
    rng = np.random.default_rng(7)
    q = random_q(rng, 2)
    x = np.concatenate([q, np.zeros(6)])
    J = np.asarray(boom.input_matrix(x, p)).T
    L = boom.cylinder_lengths
    for i, step in enumerate([1e-5, 1e-5, 1e-7, 1e-7, 1e-7, 1e-7]):
        dx = np.zeros(12)
        dx[i] = step
        fd = (np.asarray(L(x + dx, p)) - np.asarray(L(x - dx, p))).ravel() / (2 * step)
        assert fd == pytest.approx(J[:, i], rel=1e-6, abs=1e-9)


def test_the_cylinders_drive_the_modes():
    """A cylinder pin between the nodes of a mode loads it; the paper's modal inputs go."""
    boom = FlexibleBoom(model="lagrange", modes=2, actuation="cylinders")
    B = np.asarray(boom.input_matrix(boom.equilibrium(2 * np.pi / 3, 0.0).x, boom.param_vector()))
    assert B.shape == (6, 2)
    # both cylinders load beam 1's modes; only the knuckle cylinder loads beam 2's
    assert np.all(np.abs(B[2:4]) > 0.1) and np.all(np.abs(B[4:, 1]) > 0.1)
    assert np.all(B[4:, 0] == 0.0)
    assert np.linalg.matrix_rank(B) == 2  # but only two directions are actuated


@pytest.mark.parametrize("model", ["paper", "lagrange"])
@pytest.mark.parametrize("th1,th2", [(2 * np.pi / 3, 0.0), (2 * np.pi / 3, -1.0), (1.2, 0.3)])
def test_equilibrium_holds_the_boom(model, th1, th2):
    boom = FlexibleBoom(model=model, actuation="cylinders")
    eq = boom.equilibrium(th1, th2)
    assert eq.u.shape == (2,) and eq.x.shape == (12,)
    assert np.max(np.abs(boom.rhs(eq.x, eq.u))) < 1e-8
    assert np.all(np.abs(eq.u) < boom.input_limits)
    # the cylinder forces bend the beams: the modal coordinates are loaded in either model
    assert np.max(np.abs(eq.x[2:6])) > 1e-6
    # rigid-body check: the torque balance about the knuckle (beam 2 and load)
    base1, (rod1, _), (base2, _), (rod2, _) = pins(eq.x[:6], 2, boom.cylinders)
    u2 = (rod2 - base2) / np.linalg.norm(rod2 - base2)
    knuckle = 7.5 * np.array([np.cos(th1), np.sin(th1)])
    arm = rod2 - knuckle
    torque = eq.u[1] * (arm[0] * u2[1] - arm[1] * u2[0])
    # beam 2's own gravity moment (with its small deflection, see test_lagrange)
    assert torque == pytest.approx((550 / 2 + 200) * 9.81 * 8.5 * np.cos(th2), rel=1e-3)


def test_holding_forces_over_the_paper_reference_are_inside_the_limits():
    boom = FlexibleBoom(model="lagrange", actuation="cylinders")
    forces = np.array([boom.equilibrium(2 * np.pi / 3, t).u for t in np.linspace(-1, 1, 9)])
    assert np.all(np.abs(forces) < 0.2 * boom.input_limits)
    assert np.all(forces[:, 1] > 0)  # the knuckle cylinder pushes throughout


def test_work_energy_balance_under_constant_forces():
    """With constant F the cylinders' work is F . (L - L0): T + V - F . L is conserved."""
    boom = FlexibleBoom(model="lagrange", modes=2, actuation="cylinders")
    eq = boom.equilibrium(2 * np.pi / 3, 0.0)
    F = eq.u + np.array([2e4, -1e4])
    x0 = eq.x.copy()
    x0[6:] = [0.2, -0.5, 0.01, 0.0, -0.02, 0.0]
    res = simulate(
        boom,
        x0=x0,
        u=F,
        t_final=2.0,
        dt=0.05,
        solver=SolverOptions(integrator="dopri5", rtol=1e-12, atol=1e-14),
    )
    assert res.ok, res.message
    p = boom.param_vector()
    L = np.asarray(boom.cylinder_lengths.map(len(res.t))(res.x.T, p)).T
    balance = boom.total_energy(res.x) - L @ F
    T = np.asarray(boom.energy.map(len(res.t))(res.x.T, p)[0]).ravel()
    assert np.max(np.abs(balance - balance[0])) <= 1e-9 * T.max()
    assert np.ptp(res.state("theta2")) > 0.1  # the unbalanced forces move the boom


def test_linearization_and_modal_analysis_with_two_inputs():
    boom = FlexibleBoom(model="lagrange", modes=2, actuation="cylinders")
    eq = boom.equilibrium(2 * np.pi / 3, 0.0)
    sys = linearize(boom, eq.x, eq.u)
    assert sys.B.shape == (12, 2) and list(sys.input_labels) == ["F1", "F2"]
    res = modal_analysis(boom)
    full = modal_analysis(FlexibleBoom(model="lagrange", modes=2))
    assert [m.dominant_coordinate for m in res.modes] == [m.dominant_coordinate for m in full.modes]
    # the cylinders' forces add a geometric stiffness, a small change of the frequencies
    assert [m.frequency_hz for m in res.modes] == pytest.approx(
        [m.frequency_hz for m in full.modes], rel=0.05
    )


def test_geometry_is_validated():
    g = CylinderGeometry()
    with pytest.raises(dataclasses.FrozenInstanceError):
        g.base_x = 0.0
    with pytest.raises(ValueError, match="rod2_position"):
        CylinderGeometry(rod2_position=-0.5)
    with pytest.raises(ValueError, match="base_y"):
        CylinderGeometry(base_y=np.inf)
    with pytest.raises(ValueError, match="force_limits"):
        CylinderGeometry(force_limits=(5e5, 0.0))
    with pytest.raises(ValueError, match="force_limits"):
        CylinderGeometry(force_limits=(5e5,))
    with pytest.raises(ValueError, match="pivot"):
        CylinderGeometry(base_x=0.0, base_y=0.0)
    with pytest.raises(ValueError, match="base2_position"):
        FlexibleBoom(actuation="cylinders", cylinders=CylinderGeometry(base2_position=8.0))
    with pytest.raises(ConfigurationError, match="cylinders") as err:
        FlexibleBoom(cylinders=g)
    assert err.value.field == "cylinders"
    with pytest.raises(ConfigurationError, match="CylinderGeometry") as err:
        FlexibleBoom(actuation="cylinders", cylinders={"base_x": 1.0})
    assert err.value.field == "cylinders" and err.value.value == {"base_x": 1.0}


def test_plant_attributes():
    boom = FlexibleBoom(actuation="cylinders", cylinders=GEOMETRIES["other"])
    assert (boom.n_states, boom.n_inputs, boom.input_names) == (12, 2, ("F1", "F2"))
    assert boom.input_limits == pytest.approx([3e5, 2e5])
    assert FlexibleBoom().input_limits is None
    assert boom.variant != FlexibleBoom().variant
    assert boom.variant == PlantVariant(actuation="cylinders", cylinders=GEOMETRIES["other"])
    assert FlexibleBoom().variant == PlantVariant()
    assert "cylinders" in repr(boom)
    with pytest.raises(ValueError, match=r"u must have shape \(2,\)"):
        boom.rhs(np.zeros(12), np.zeros(6))
