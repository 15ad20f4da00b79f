"""The open-loop L2 gain (offline/gain.py) and MCP's use of it to refuse γ below the gain."""

import numpy as np
import pytest

from offline.gain import linear_gain, lti_gain, open_loop_gain
from offline.solvers import make_solver
from offline.systems import get_system


@pytest.mark.parametrize("T", [0.5, 2.0])
def test_integrator_gain_is_2T_over_pi(T):
    # (Vw)(t) = ∫₀ᵗ w has operator norm 2T/π on L2[0, T]
    assert lti_gain([[0.0]], [[1.0]], [[1.0]], T, steps=400) == pytest.approx(2 * T / np.pi, rel=3e-3)


def test_terminal_output_adds_to_the_gain():
    # ẋ = w with only a terminal output x(T): the gain is √T (w constant is the worst)
    T, n = 1.0, 200
    A, B, C = np.zeros((n, 1, 1)), np.ones((n, 1, 1)), np.zeros((n, 1, 1))
    assert linear_gain(A, B, C, T / n, P_half=np.eye(1)) == pytest.approx(np.sqrt(T), rel=1e-9)


def test_time_varying_input_gain_scales_with_it():
    # B(t) = 2 on the whole horizon doubles the integrator's gain; B = 0 on the second half lowers it
    T, n = 1.0, 300
    A, C = np.zeros((n, 1, 1)), np.ones((n, 1, 1))
    full = linear_gain(A, np.ones((n, 1, 1)), C, T / n)
    assert linear_gain(A, 2 * np.ones((n, 1, 1)), C, T / n) == pytest.approx(2 * full, rel=1e-12)
    half = np.ones((n, 1, 1))
    half[n // 2:] = 0.0
    assert linear_gain(A, half, C, T / n) < full


def test_shape_errors_name_the_arguments():
    with pytest.raises(ValueError, match="A, B, C"):
        linear_gain(np.zeros((1, 1)), np.ones((1, 1)), np.ones((1, 1)), 0.1)


@pytest.mark.parametrize("T, expected", [(0.3, 0.35), (0.5, 2.0)])
def test_biped3_upright_gain_matches_its_docstring(T, expected):
    """offline/systems/biped3.py quotes these for γ = 5; upright with u = 0 is an equilibrium."""
    prob = get_system("biped3").problem("single", horizon=T)
    t = np.linspace(0.0, T, 5)
    gain = open_loop_gain(prob, t, [np.zeros((5, 6))], np.zeros((5, 3)), steps=300)
    assert gain == pytest.approx(expected, rel=0.03)
    assert gain < prob.gamma


def test_mcp_refuses_gamma_below_the_gain_without_iterating():
    prob = get_system("toy2d").problem(nodes=12, gamma=0.3)
    sol = make_solver("mcp", certify=False).build(prob).solve([1.0, 1.0])
    assert sol.status == "failed" and sol.iterations == 0
    assert sol.message.startswith("gamma: 0.3 is not above")
    assert 0.3 < sol.extras["open_loop_gain"] < 1.0  # toy2d's default γ = 1 clears it
    assert "gamma: 0.3" in sol.summary()


def test_mcp_default_gamma_passes_the_gain_check():
    prob = get_system("toy2d").problem(nodes=12)
    sol = make_solver("mcp", certify=False).build(prob).solve([1.0, 1.0])
    assert sol.success, sol.message
    assert sol.iterations > 0


def test_mcp_config_names_every_option_at_its_default():
    """The solver part of a library's identity writes every option, defaults included
    (the identity's schema version, not missing keys, tells layouts apart)."""
    spec = make_solver("mcp")
    base = spec.canonical()
    assert base == spec.model_dump(mode="json") and set(base) == set(type(spec).model_fields)
    assert (base["theta_rounds"], base["gap_tol"], base["gain_check"], base["kind"]) == (0, 1e-2, True, "mcp")
    d = make_solver("mcp", theta_rounds=2, gain_check=False).canonical()
    assert d["theta_rounds"] == 2 and d["gap_tol"] == 1e-2 and d["gain_check"] is False


def test_one_shared_adversary_stacks_the_models_maps():
    """aggregate = "sum": one w drives every model, so two copies of a model double ‖Gw‖² (gain × √2);
    "max" gives each its own adversary (the single model's gain)."""
    import dataclasses

    prob = get_system("toy2d").problem(nodes=12)
    sol = make_solver("nominal", certify=False).build(prob).solve([1.0, 1.0])
    single = open_loop_gain(prob, sol.t, sol.x, sol.u)
    for aggregate, factor in (("sum", np.sqrt(2.0)), ("max", 1.0)):
        twin = dataclasses.replace(prob, models=(prob.nominal, prob.nominal),
                                   spec=prob.spec.model_copy(update={"aggregate": aggregate}), extras={})
        gain = open_loop_gain(twin, sol.t, [sol.x[0], sol.x[0]], sol.u)
        assert gain == pytest.approx(factor * single, rel=1e-9), aggregate
