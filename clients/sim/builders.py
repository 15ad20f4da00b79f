"""The controllers every system shares, by name (thesis §4.4, §5.5, §6.2 baselines and ours).

Each factory takes ``(scenario, ctx)`` and builds its controller from the scenario's
controller settings and the context's problems:

* ``lqr`` — LQR on the linearisation of the controllers' problem;
* ``nominal-rhc`` — online nominal RHC (the shared solver settings that the nominal
  solver knows carry over; exchange/mcp-only ones do not);
* ``robust-rhc`` / ``robust-rhc-cold`` / ``warm-rhc`` — online robust RHC warm-started
  from the previous plan, cold, or from the library's plan for the current state;
* ``mm-theta-rhc`` / ``mm-filter-rhc`` — online robust RHC on a multi-model variant;
* ``mm-filter-nominal-rhc`` — the two-model design solved by the nominal solver;
* ``library-rhc`` / ``library-rhc-step`` — the library server, replanning or per step;
  out of domain they play the served plan and count it; for a feedback min–max library
  (config ``problem.feedback``) ``library-rhc`` plays the served feedforward plus the
  library's K(x − x̄) at every control step (:class:`FeedbackLibraryRHC`);
  ``library-rhc-lqr`` is ``library-rhc`` that, after a query out of domain, plays the
  ``lqr`` controller's law until the next replan (``out_of_domain="lqr"``);
  ``library-rhc-solve`` solves online instead, warm started from the nearest stored trajectory
  (for a feedback library, the feedback problem with the library's gain, played as
  v + K(x − x̄); :func:`clients.sim.library.library_rhc_solve`);
  ``library-rhc-track`` plays an open-loop library's plan with a fixed gain around the plan's
  own states, u + K(x − x̄) (:class:`~clients.sim.controllers.TrackingLibraryRHC`);
* ``value-function`` — the HJI value-function feedback (thesis Ch. 3, Fig. 6.2) for the
  systems in :data:`VALUE_FUNCTION_SETTINGS`;
* ``feedback-rhc`` / ``feedback-nominal-rhc`` — RHC on the feedback min–max problem
  (:func:`offline.models.feedback.with_feedback`, K the LQR gain of the controllers'
  problem): the robust solver on the robust problem, or the nominal solver on the
  nominal one; both play the plan's feedforward plus K(x − x̄);
* ``feedback-mm-filter-rhc`` — the two-model design (variant ``mm_filter``) in feedback
  min–max form, solved by the robust solver: each model predicts its plant under
  v + K(Cᵢxᵢ − x̄); the controller plays v + K(x − x̄).
"""

from __future__ import annotations

from clients.sim.controllers import LQR, FeedbackRHC, LibraryRHC, OnlineRHC, ValueFunctionFeedback, library_controller

#: the Galerkin settings of the value-function controller by system: a degree-4 polynomial
#: Ṽ for toy2d (2 states) and a quadratic one for biped3 (6 states, Smolyak quadrature)
VALUE_FUNCTION_SETTINGS = {
    "toy2d": {"basis": "polynomial", "order": 4},
    "biped3": {"basis": "polynomial", "order": 2},
}


def lqr(scenario, ctx) -> LQR:
    return LQR(ctx.problem(scenario))


def value_function(scenario, ctx) -> ValueFunctionFeedback:
    if scenario.system not in VALUE_FUNCTION_SETTINGS:
        raise ValueError(f"controller: 'value-function' supports the systems {', '.join(VALUE_FUNCTION_SETTINGS)}, "
                         f"not {scenario.system!r}")
    return ValueFunctionFeedback(ctx.problem(scenario), **VALUE_FUNCTION_SETTINGS[scenario.system])


def _needs_server(name: str, ctx) -> None:
    if ctx.client is None or ctx.library is None:
        raise ValueError(f"controller: {name!r} needs a library server (--server URL --library NAME)")


def _warn_if_other_problem(scenario, ctx) -> None:
    """Warn, naming the fields, when the served library was solved for another problem
    than the scenario's controllers solve, neither their problem nor their online robust
    RHC's (see :func:`clients.sim.library.problem_differences`)."""
    import warnings

    from clients.sim.library import problem_differences

    info = ctx.client.library(ctx.library)
    fb = (info.config.get("problem") or {}).get("feedback")
    specs = [ctx.problem(scenario, scenario.library_variant, robust=r).spec for r in (False, True)]
    if fb:  # a feedback library: compared with the scenarios' problems under the same feedback
        specs = [_with_feedback_spec(s, fb) for s in specs]
    diffs = [problem_differences(info.config, spec) for spec in specs]
    if all(diffs):
        warnings.warn(f"library {ctx.library!r} was solved for another problem than the controllers of "
                      f"{scenario.key}; differing fields: " + "; ".join(diffs[0]), UserWarning, stacklevel=3)


def _with_feedback_spec(spec, feedback: dict):
    from offline.problem import FeedbackSpec

    return spec.model_copy(update={"feedback": FeedbackSpec(**feedback)})


def _library_rhc(name: str, per_step: bool, out_of_domain: str = "nearest"):
    def build(scenario, ctx) -> LibraryRHC:
        _needs_server(name, ctx)
        _warn_if_other_problem(scenario, ctx)
        cs = scenario.controllers
        fallback = lqr(scenario, ctx) if out_of_domain == "lqr" else None
        return library_controller(ctx.client, ctx.library, ctx.client.library(ctx.library).config,
                                  ctx.problem(scenario).nu, scenario.replan_period, per_step=per_step,
                                  k=cs.library_k, method=cs.library_method, name=name,
                                  control_period=scenario.control_period, out_of_domain=out_of_domain, lqr=fallback)

    return build


def _library_rhc_track(scenario, ctx):
    """``library-rhc-track``: :class:`TrackingLibraryRHC` on an open-loop library, K the LQR
    gain of the scenarios' robust problem linearised at x0 under
    :func:`offline.models.feedback.holding_control` (R × the scenario's
    ``controllers.library_track_r_scale``; a clock state gets no gain),
    :func:`offline.models.feedback.lqr_gain`."""
    import numpy as np

    from clients.sim.controllers import TrackingLibraryRHC, feedback_of_config, periodic_states_of_config
    from offline.models.feedback import lqr_gain

    _needs_server("library-rhc-track", ctx)
    _warn_if_other_problem(scenario, ctx)
    config = ctx.client.library(ctx.library).config
    if feedback_of_config(config) is not None:
        raise ValueError(f"controller: 'library-rhc-track' plays an open-loop library; {ctx.library!r} is a "
                         "feedback library (use library-rhc)")
    problem = ctx.problem(scenario, robust=True)
    K = lqr_gain(problem, r_scale=scenario.controllers.library_track_r_scale, x=np.asarray(scenario.x0, float))
    cs = scenario.controllers
    return TrackingLibraryRHC(ctx.client, ctx.library, K, problem.bounds("u"), scenario.replan_period,
                              k=cs.library_k, method=cs.library_method, name="library-rhc-track",
                              control_period=scenario.control_period, periodic=periodic_states_of_config(config))


def _library_rhc_solve(scenario, ctx):
    from clients.sim.library import library_rhc_solve

    _needs_server("library-rhc-solve", ctx)
    _warn_if_other_problem(scenario, ctx)
    return library_rhc_solve(scenario, ctx)


def _nominal_options(scenario) -> dict:
    """The shared solver options the nominal solver knows (iteration cap, tolerance, …)."""
    from offline.solvers import SOLVERS

    return {k: v for k, v in scenario.controllers.solver_options.items() if k in SOLVERS["nominal"].model_fields}


def nominal_rhc(scenario, ctx) -> OnlineRHC:
    from offline.solvers import make_solver

    return OnlineRHC("nominal-rhc", ctx.problem(scenario), make_solver("nominal", **_nominal_options(scenario)),
                     scenario.replan_period, control_period=scenario.control_period)


def _robust_solver(scenario):
    from offline.solvers import make_solver

    cs = scenario.controllers
    return make_solver(cs.robust_solver, **{**cs.solver_options, **cs.robust_options})


def _robust_rhc(name: str, warm: str):
    def build(scenario, ctx) -> OnlineRHC:
        if warm == "library":
            _needs_server(name, ctx)
        return OnlineRHC(name, ctx.problem(scenario, robust=True), _robust_solver(scenario), scenario.replan_period,
                         warm=warm, client=ctx.client, library=ctx.library, control_period=scenario.control_period)

    return build


def _multi_model_rhc(name: str, variant: str):
    def build(scenario, ctx) -> OnlineRHC:
        return OnlineRHC(name, ctx.problem(scenario, variant, robust=True), _robust_solver(scenario),
                         scenario.replan_period, control_period=scenario.control_period)

    return build


def feedback_rhc(scenario, ctx) -> FeedbackRHC:
    from offline.models.feedback import with_feedback

    return FeedbackRHC("feedback-rhc", with_feedback(ctx.problem(scenario, robust=True)), _robust_solver(scenario),
                       scenario.replan_period, control_period=scenario.control_period)


def feedback_nominal_rhc(scenario, ctx) -> FeedbackRHC:
    from offline.models.feedback import with_feedback
    from offline.solvers import make_solver

    return FeedbackRHC("feedback-nominal-rhc", with_feedback(ctx.problem(scenario)),
                       make_solver("nominal", **_nominal_options(scenario)), scenario.replan_period,
                       control_period=scenario.control_period)


def feedback_mm_filter_rhc(scenario, ctx) -> FeedbackRHC:
    from offline.models.feedback import with_feedback

    return FeedbackRHC("feedback-mm-filter-rhc", with_feedback(ctx.problem(scenario, "mm_filter", robust=True)),
                       _robust_solver(scenario), scenario.replan_period, control_period=scenario.control_period)


def mm_filter_nominal_rhc(scenario, ctx) -> OnlineRHC:
    """The two-model design (nominal + input-filtered model, variant ``mm_filter``) solved
    online by the nominal solver: w = 0, θ nominal, no adversary.

    Solver options: the shared ones of ``solver_options`` (those the nominal solver
    knows), then ``mm_nominal_options``; the problem takes ``mm_problem`` on top of the
    scenario's overrides (:func:`clients.sim.context.controller_problem`).
    """
    from offline.solvers import make_solver

    opts = {**_nominal_options(scenario), **scenario.controllers.mm_nominal_options}
    return OnlineRHC("mm-filter-nominal-rhc", ctx.problem(scenario, "mm_filter"), make_solver("nominal", **opts),
                     scenario.replan_period, control_period=scenario.control_period)


def register_shared_controllers(registry) -> None:
    """Register the controllers above into ``registry`` (a :class:`~clients.sim.registry.Registry`)."""
    for name, factory in (
        ("lqr", lqr),
        ("nominal-rhc", nominal_rhc),
        ("robust-rhc", _robust_rhc("robust-rhc", "previous")),
        ("robust-rhc-cold", _robust_rhc("robust-rhc-cold", "none")),
        ("mm-theta-rhc", _multi_model_rhc("mm-theta-rhc", "mm_theta")),
        ("mm-filter-rhc", _multi_model_rhc("mm-filter-rhc", "mm_filter")),
        ("mm-filter-nominal-rhc", mm_filter_nominal_rhc),
        ("library-rhc", _library_rhc("library-rhc", per_step=False)),
        ("library-rhc-step", _library_rhc("library-rhc-step", per_step=True)),
        ("library-rhc-lqr", _library_rhc("library-rhc-lqr", per_step=False, out_of_domain="lqr")),
        ("library-rhc-solve", _library_rhc_solve),
        ("library-rhc-track", _library_rhc_track),
        ("warm-rhc", _robust_rhc("warm-rhc", "library")),
        ("feedback-rhc", feedback_rhc),
        ("feedback-nominal-rhc", feedback_nominal_rhc),
        ("feedback-mm-filter-rhc", feedback_mm_filter_rhc),
        ("value-function", value_function),
    ):
        registry.add_controller(name, factory)

