"""Problem spec: canonical JSON round trip, stable hash, input errors naming the field."""

import json
import math

import pytest

from offline.problem import ProblemSpec, SpecError
from offline.systems import build_problem, get_system, known_systems


def test_round_trip_and_stable_hash():
    spec = get_system("toy2d").spec("mm_filter", nodes=20)
    text = spec.canonical_json()
    again = ProblemSpec.from_json(text)
    assert again == spec
    assert again.config_hash() == spec.config_hash()
    # Key order in the input does not matter; any number does.
    shuffled = json.dumps(dict(reversed(list(json.loads(text).items()))))
    assert ProblemSpec.from_json(shuffled).config_hash() == spec.config_hash()
    assert get_system("toy2d").spec("mm_filter", nodes=21).config_hash() != spec.config_hash()
    assert len(build_problem(again).models) == 2


def test_infinite_bounds_survive_json():
    spec = get_system("toy2d").spec()
    again = ProblemSpec.from_json(spec.canonical_json())
    assert math.isinf(again.w_ub[0]) and again == spec


@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        ({"u_lb": [1.0], "u_ub": [0.0]}, "u_lb"),
        ({"theta_lb": [0.6]}, "theta"),
        ({"R": [1.0, 2.0]}, "R"),
        ({"Q": [float("nan")]}, "Q"),
        ({"nodes": 2}, "nodes"),
    ],
)
def test_bad_settings_name_the_field(overrides, field):
    with pytest.raises(ValueError, match=field):
        get_system("toy2d").spec(**overrides)


def test_unknown_names_list_the_known_ones():
    with pytest.raises(SpecError, match="known: .*toy2d"):
        get_system("toy3d")
    with pytest.raises(SpecError, match="variant.*single"):
        get_system("toy2d").spec("nope")
    with pytest.raises(SpecError, match="horizont.*known"):
        get_system("toy2d").spec(horizont=2.0)
    assert "toy2d" in known_systems()


def test_multi_model_variants_have_thesis_state_counts():
    sys = get_system("toy2d")
    assert sum(m.nx for m in sys.problem("mm_theta").models) == 6
    assert sum(m.nx for m in sys.problem("mm_filter").models) == 6
    assert [m.uses_theta for m in sys.problem("mm_theta").models] == [True, False, False]


def test_canonical_form_is_the_problem_part_of_a_library_config():
    from library_db import canonical_json, config_hash, library_config

    spec = get_system("toy2d").spec("mm_filter", nodes=20)
    problem = library_config(spec.model_dump(mode="json"), {"kind": "nominal"})["problem"]
    assert spec.canonical_json() == canonical_json(problem)
    assert spec.config_hash() == config_hash(problem)


def test_theta_pieces_is_kept_at_its_default():
    toy = get_system("toy2d")
    base = toy.spec()
    assert '"theta_pieces":0' in base.canonical_json()  # every field is written; the schema versions the layout
    assert toy.spec(theta_pieces=0).config_hash() == base.config_hash()
    five = toy.spec(theta_pieces=5)
    assert '"theta_pieces":5' in five.canonical_json()
    assert five.config_hash() != base.config_hash()


def test_a_terminal_reference_shifts_the_terminal_cost_and_the_build_key():
    import dataclasses

    import casadi as ca
    import numpy as np

    from offline.buildcache import problem_fingerprint

    pr = build_problem(get_system("toy2d").default_spec("single"))
    m = pr.nominal
    rng = np.random.default_rng(0)
    A = rng.normal(size=(m.nx, m.nx))
    P, ref, x = A @ A.T, rng.normal(size=m.nx), rng.normal(size=m.nx)
    shifted = dataclasses.replace(pr, models=(dataclasses.replace(m, P=P, x_ref=ref),) + pr.models[1:], extras={})
    plain = dataclasses.replace(pr, models=(dataclasses.replace(m, P=P),) + pr.models[1:], extras={})
    d = x - ref
    assert float(shifted.terminal_cost(shifted.nominal, ca.DM(x))) == pytest.approx(0.5 * d @ P @ d, rel=1e-12)
    assert float(plain.terminal_cost(plain.nominal, ca.DM(x))) == pytest.approx(0.5 * x @ P @ x, rel=1e-12)
    # a build with the reference is another build; without one the key is what it was
    assert problem_fingerprint(shifted) != problem_fingerprint(plain)
    again = dataclasses.replace(pr, models=(dataclasses.replace(m, P=P, x_ref=None),) + pr.models[1:], extras={})
    assert problem_fingerprint(again) == problem_fingerprint(plain)
