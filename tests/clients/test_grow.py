"""``rtlib grow`` on toy2d: seed round, a library-RHC round, resume, refusals."""

import json

import numpy as np
import pytest

from clients.grow import FamilySettings, PushSine, draw, grow
from clients.sim.library import check_library_problem, problem_differences
from library_db import init_db, job_counts, load_library, make_engine
from offline.precompute.grow import GrowSettings, novel_points
from offline.problem import SpecError
from offline.solvers import make_solver
from offline.systems import get_system


def test_novel_points_against_a_brute_force_oracle():
    rng = np.random.default_rng(3)
    stored, cand, scale = rng.uniform(-1, 1, (5, 2)), rng.uniform(-1, 1, (60, 2)), np.array([1.0, 2.0])
    kept = novel_points(cand, stored, scale, 0.3)
    for i, x in enumerate(kept):
        assert np.min(np.linalg.norm((stored - x) / scale, axis=1)) > 0.3
        others = np.delete(kept, i, axis=0)
        assert not len(others) or np.min(np.linalg.norm((others - x) / scale, axis=1)) > 0.3
    # every dropped candidate is within 0.3 of a stored or kept point
    ref = np.vstack([stored, kept])
    for x in cand:
        if not any(np.array_equal(x, k) for k in kept):
            assert np.min(np.linalg.norm((ref - x) / scale, axis=1)) <= 0.3
    assert len(novel_points(cand, stored, scale, 0.3, limit=2)) == 2
    assert len(novel_points(stored, stored, scale, 1e-9)) == 0  # a stored state is never queued again


def test_draws_repeat_across_rounds_and_pushes_grow():
    pr = get_system("toy2d").problem("single")
    fam = FamilySettings(scenario="toy2d-nodist", push=0.2, push_growth=2.0, mass_offset=0.5)
    lo, hi = pr.domain_low, pr.domain_high
    a, b, c = (draw(fam, pr, lo, hi, [1.0, 1.0], 2.0, r, 4, 0) for r in (1, 1, 3))
    np.testing.assert_array_equal(a.x0, c.x0)
    assert a.w.push == b.w.push and abs(c.w.push) == pytest.approx(4 * abs(a.w.push))
    assert np.all(a.x0 >= lo) and np.all(a.x0 <= hi) and abs(a.theta[0]) <= 0.5
    w = PushSine([0.0], 1.0, [0.0], 0, 2.0, 0.5, 0.1)
    assert w.value(0.55, None)[0] == 2.0 and w.value(0.7, None)[0] == 0.0 and w.breakpoints(0, 1) == [0.5, pytest.approx(0.6)]


def test_problem_differences_name_the_fields():
    spec = get_system("toy2d").spec("single")
    config = {"problem": spec.model_dump(mode="json"), "solver": {}}
    assert problem_differences(config, spec) == []
    other = get_system("toy2d").spec("single", horizon=2.0, nodes=9)
    diff = problem_differences(config, other)
    assert any(d.startswith("horizon:") for d in diff) and any(d.startswith("nodes:") for d in diff)
    with pytest.raises(ValueError, match="horizon: library"):
        check_library_problem(config, other, strict=True)


def test_grow_toy2d_end_to_end_and_resume(tmp_path):
    db = tmp_path / "g.sqlite"
    fam = FamilySettings(scenario="toy2d-nodist", rollouts=2, duration=1.0)
    settings = GrowSettings(name="g", db=str(db), rounds=2, quality_sample=1, state_scale=[1.0, 2.0], min_distance=0.2)
    solver = make_solver("nominal", certify_cold_starts="nominal")
    lines = []
    out = grow(fam, settings, {}, solver, progress=False, echo=lines.append)
    assert [s["controller"] for s in out] == ["lqr", "library-rhc"][: len(out)]
    first = out[0]
    assert first["added"] > 0 and first["done"] + first["failed"] == first["added"]
    eng = init_db(make_engine(db))
    lib = load_library(eng, "g")
    assert lib.state_scale.tolist() == [1.0, 2.0]  # the library records its distance scale
    assert len(out) == 2
    second = out[1]
    assert second["queries"] == 2 * 10 and 0.0 <= second["in_domain"] <= 1.0
    q = second["quality"]
    assert q["checked"] == 1 and all(c["served_worst_case"] > 0 for c in q["checks"])
    assert lib.ids.size == sum(s["done"] for s in out)
    # stored points are pairwise farther apart than min_distance in the recorded scale
    z = lib.x0 / lib.state_scale
    d = np.linalg.norm(z[:, None] - z[None], axis=2) + np.eye(len(z)) * 9
    assert d.min() > 0.2 - 1e-12
    before = job_counts(eng, "g")
    again = grow(fam, settings, {}, solver, progress=False, echo=lines.append)  # resume: nothing solved again
    assert json.loads(json.dumps(again, default=float)) == json.loads(json.dumps(out, default=float))
    assert job_counts(eng, "g") == before and "(done before)" in lines[-1]
    eng.dispose()
    with pytest.raises(SpecError, match="family.rollouts: stored 2, requested 3"):
        grow(fam.model_copy(update={"rollouts": 3}), settings, {}, solver, progress=False, echo=lines.append)


def test_farthest_pick_spreads_a_capped_round():
    rng = np.random.default_rng(5)
    stored, cand, scale = rng.uniform(-1, 1, (4, 2)), rng.uniform(-1, 1, (80, 2)), np.array([1.0, 0.5])
    kept = novel_points(cand, stored, scale, 0.2, order="farthest")
    z = lambda a: np.asarray(a) / scale  # noqa: E731
    ref = np.vstack([stored, kept])
    for i, x in enumerate(kept):  # the same guarantees as in order
        others = np.delete(ref, len(stored) + i, axis=0)
        assert np.min(np.linalg.norm(z(others) - z(x), axis=1)) > 0.2
    for x in cand:
        assert np.min(np.linalg.norm(z(ref) - z(x), axis=1)) <= 0.2 + 1e-12 or any(np.array_equal(x, k) for k in kept)
    (first,) = novel_points(cand, stored, scale, 0.2, limit=1, order="farthest")
    gaps = [np.min(np.linalg.norm(z(stored) - z(c), axis=1)) for c in cand]
    np.testing.assert_array_equal(first, cand[int(np.argmax(gaps))])  # the candidate farthest from the library
    with pytest.raises(SpecError, match="pick: must be one of first, farthest"):
        novel_points(cand, stored, scale, 0.2, order="random")


def test_sum_signal_and_draws_around_a_scenario():
    from clients.grow import SumSignal

    a = PushSine([1.0], 0.0, [np.pi / 2], 0, 2.0, 0.5, 0.1)  # the constant 1 plus a pulse
    b = PushSine([0.0], 1.0, [0.0], 0, -3.0, 0.2, 0.1)
    s = SumSignal(a, b)
    assert s.value(0.25, None)[0] == pytest.approx(-2.0) and s.value(0.55, None)[0] == pytest.approx(3.0)
    assert s.breakpoints(0, 1) == pytest.approx([0.2, 0.3, 0.5, 0.6])
    pr = get_system("toy2d").problem("single")
    fam = FamilySettings(scenario="toy2d-nodist", x0_spread=0.1, around_scenario=True)
    half = (pr.domain_high - pr.domain_low) / 2
    d = draw(fam, pr, pr.domain_low, pr.domain_high, [3.0, -2.0], 2.0, 1, 4, 0)
    assert np.all(np.abs(d.x0 - [3.0, -2.0]) <= 0.1 * half)  # centred on the scenario's x0


def test_rollouts_over_several_scenarios_start_with_the_scenarios_themselves():
    from clients.grow import library_problem, run_rollouts
    from clients.sim.catalog import get_scenario
    from clients.sim.context import Context

    fam = FamilySettings(scenario="toy2d-nodist, toy2d-sine-w", rollouts=4, duration=0.3, x0_spread=0.2,
                         sine_amplitude=0.5, around_scenario=True)
    scs = [get_scenario(n) for n in fam.scenario_names()]
    ctx = Context()
    pr = library_problem(fam, scs, ctx, None)
    res = run_rollouts(fam, scs, ctx, pr, pr.domain_low, pr.domain_high, 0, 0, progress=False)
    starts = np.asarray(res.visited)[:: len(res.visited) // 4]
    np.testing.assert_allclose(starts[0], scs[0].x0)
    np.testing.assert_allclose(starts[1], scs[1].x0)
    assert not np.allclose(starts[2], scs[0].x0)  # then perturbed
    other = scs[1].with_(problem={"nodes": 9})
    with pytest.raises(SpecError, match="(?s)differs from toy2d-nodist's.*nodes: library 30, scenario 9"):
        library_problem(fam, [scs[0], other], ctx, None)


@pytest.mark.parametrize("sens", [True, False])
def test_the_sensitivity_setting_reaches_the_precompute(tmp_path, monkeypatch, sens):
    from offline.precompute import grow as og

    seen = {}
    monkeypatch.setattr(og, "run_precompute", lambda spec, solver, pre, progress: seen.setdefault("pre", pre))
    settings = GrowSettings(name="g", db=str(tmp_path / "g.sqlite"), sensitivity=sens)
    pts = np.zeros((1, 2))
    og.write_round(settings, 0, pts)
    og.solve_points(get_system("toy2d").problem("single").spec, make_solver("nominal"), settings, pts, 0)
    assert seen["pre"].sensitivity is sens
