"""θ(t) classes a user states (offline.models.uncertainty): the certificate searches the
class the MCP game defends against, and the class is part of the solver spec (config)."""

import numpy as np
import pytest

from offline.certify import BestResponse, best_response_for
from offline.models.uncertainty import ThetaClass
from offline.problem import SpecError
from offline.solvers import make_solver
from offline.systems import get_system


@pytest.fixture(scope="module")
def toy():
    # θ free on every piece of the fine grid unless a class says otherwise
    pr = get_system("toy2d").problem(nodes=12, theta_pieces=0)
    nom = make_solver("nominal", certify=False).build(pr).solve([1.0, 1.0])
    # a control that changes sign: the worst θ (which scales u) then switches in time
    u = 0.5 * np.sin(2 * np.pi * nom.t / 1.5)[:, None]
    return pr, (nom.x0, nom.t, u)


def _worst(pr, control, cls):
    br = BestResponse(pr, random_starts=1, theta_class=cls)
    return br, br.solve(*control)


def test_classes_are_checked():
    with pytest.raises(ValueError, match="theta_class.pieces"):
        ThetaClass(kind="piecewise")
    with pytest.raises(ValueError, match="theta_class.rate"):
        ThetaClass(kind="rate", pieces=5)
    with pytest.raises(ValueError, match="theta_class.rate"):
        ThetaClass(kind="piecewise", pieces=5, rate=[1.0])
    with pytest.raises(ValueError, match="theta_class.pieces"):
        ThetaClass(kind="constant", pieces=3)
    with pytest.raises(ValueError, match="kind"):
        ThetaClass(kind="smooth")


def test_free_adversary_varies_so_the_class_tests_can_fail(toy):
    pr, nom = toy
    _, free = _worst(pr, nom, None)
    assert np.ptp(free.scenario.theta[:, 0]) > 0.1  # the unrestricted worst θ(t) switches


def test_constant_certificate_returns_constant_theta(toy):
    pr, nom = toy
    cls = ThetaClass(kind="constant")
    br, res = _worst(pr, nom, cls)
    assert br.theta_pieces == 1
    th = res.scenario.theta[:, 0]
    assert np.ptp(th) == 0.0
    assert cls.admits(res.scenario.theta, pr)
    _, free = _worst(pr, nom, None)
    assert free.cost >= res.cost - 1e-9  # constant θ is a subset of the free class
    assert not cls.admits(free.scenario.theta, pr)


def test_piecewise_certificate_returns_its_pieces(toy):
    pr, nom = toy
    cls = ThetaClass(kind="piecewise", pieces=3)
    _, res = _worst(pr, nom, cls)
    for piece in res.scenario.theta[:, 0].reshape(3, 50):
        assert np.ptp(piece) == 0.0
    assert cls.admits(res.scenario.theta, pr)


def test_rate_certificate_bounds_the_steps(toy):
    pr, nom = toy
    piecewise = ThetaClass(kind="piecewise", pieces=5)
    _, fast = _worst(pr, nom, piecewise)
    steps_fast = np.abs(np.diff(fast.scenario.theta[::30, 0]))
    cls = ThetaClass(kind="rate", pieces=5, rate=[0.05])
    bound = cls.step_bound(pr)[0]
    assert bound == pytest.approx(0.05 * pr.horizon / 5)
    assert steps_fast.max() > 2 * bound  # without the rate the worst θ(t) jumps further
    _, res = _worst(pr, nom, cls)
    th = res.scenario.theta[:, 0]
    for piece in th.reshape(5, 30):
        assert np.ptp(piece) == 0.0
    assert np.all(np.abs(np.diff(th[::30])) <= bound + 1e-9)
    assert cls.admits(res.scenario.theta, pr)
    assert not cls.admits(fast.scenario.theta, pr)
    assert fast.cost >= res.cost - 1e-6


def test_project_is_admissible_and_keeps_admissible_signals(toy):
    pr, _ = toy
    cls = ThetaClass(kind="rate", pieces=4, rate=[0.1])
    lo, hi = pr.bounds("theta")
    rough = np.array([[hi[0]], [lo[0]], [hi[0]], [lo[0]]])
    p = cls.project(rough, pr)
    assert cls.admits(np.repeat(p, 2, axis=0), pr)
    assert np.array_equal(cls.project(p, pr), p)


def test_mcp_spec_carries_the_class_into_config_and_certificate():
    a = make_solver("mcp", theta_class={"kind": "constant"})
    b = make_solver("mcp", theta_class={"kind": "rate", "pieces": 5, "rate": [31.4]})
    assert a.canonical()["theta_class"] == {"kind": "constant", "pieces": 0, "rate": []}
    assert a.canonical() != b.canonical()  # the class is in the library's config hash
    assert a.certificate()["theta_class"] == a.theta_class
    pr = get_system("toy2d").problem(nodes=12)
    assert best_response_for(pr, **a.certificate()).theta_pieces == 1
    assert best_response_for(pr, **b.certificate()).theta_step == pytest.approx([31.4 * pr.horizon / 5])


def test_mcp_class_needs_vertices_and_mesh_aligned_pieces():
    b = get_system("biped3")
    with pytest.raises(SpecError, match="theta_mode='vertices'"):
        make_solver("mcp", theta_mode="nodes", theta_class={"kind": "constant"}).build(b.problem(nodes=5))
    with pytest.raises(SpecError, match="theta_rounds: .*theta_pieces \\(3\\) of theta_class"):
        make_solver("mcp", theta_rounds=2, theta_class={"kind": "piecewise", "pieces": 3}).build(
            b.problem(nodes=5, intervals=10))
