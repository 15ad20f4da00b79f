"""Controllers behind one interface (thesis §4.4, §5.5, §6.2 baselines and ours).

Every controller is called once per control step with the time and the observed
plant state and returns the command; the harness times each call. RHC controllers
replan every ``replan_period`` seconds (thesis: 0.1 s) and in between play their
current plan's control at the elapsed time (open-loop within a period, as in the
thesis's "apply the obtained control inputs for a fixed duration").

* :class:`LQR` — infinite-horizon LQR on the linearisation at the equilibrium.
* :class:`OnlineRHC` — replans with an offline solver built once
  (``nominal`` / ``mcp`` / ``exchange``, single or multi-model problem). Its
  ``warm`` mode chooses the initial guess of each solve: ``none`` (cold),
  ``previous`` (the last plan) or ``library`` (the library's plan for the current
  state — the "memory of motion" warm start).
* :class:`FeedbackRHC` — :class:`OnlineRHC` on a feedback min–max problem: plays the
  plan's feedforward plus a fixed gain on the deviation from the plan's nominal states.
* :class:`LibraryRHC` — asks the library server over HTTP; either replans like
  the others (plan from the query) or takes the server's ``u`` at every step; out of
  domain it plays the served plan or, by choice, the LQR.
* :class:`FeedbackLibraryRHC` — :class:`LibraryRHC` for a library of feedback min–max
  plans: plays the served feedforward plus the library's K(x − x̄) at every step
  (:func:`library_controller` picks it from the served config).
* :class:`TrackingLibraryRHC` — :class:`LibraryRHC` for an open-loop library with a fixed
  gain around the served plan's own states: u(s) + K(x − x̄(s)).
* :class:`ValueFunctionFeedback` — the HJI value function's feedback u*(x) of thesis
  eq. 3.19 (Galerkin, :mod:`offline.value_function`), clipped to the control bounds.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from clients.threads import default_blas_threads
from library_db.trajectory import interpolate


def plan_values(t_nodes: np.ndarray, values: np.ndarray, t) -> np.ndarray:
    """Evaluate a plan at times ``t`` (clipped to its span).

    Plans on single-interval LGL node times (solvers, and the server's default) use
    their polynomial interpolant; any other time grid (a server configured with
    uniform ``plan_samples``) is interpolated linearly.
    """
    from offline.collocation import LGL

    t_nodes = np.asarray(t_nodes, float)
    values = np.asarray(values, float)
    n = len(t_nodes)
    T = float(t_nodes[-1] - t_nodes[0])
    if n >= 3 and np.allclose(t_nodes - t_nodes[0], LGL(nodes=n).times(T), atol=1e-9 * max(T, 1.0)):
        return interpolate(t_nodes, values, t)
    tt = np.clip(np.atleast_1d(np.asarray(t, float)), t_nodes[0], t_nodes[-1])
    return np.stack([np.interp(tt, t_nodes, values[:, j]) for j in range(values.shape[1])], axis=1)


def wrap_periodic(x, periodic: dict | None) -> np.ndarray:
    """A copy of ``x`` (one state or rows of states) with each state ``i`` of ``periodic``
    (index → period p) replaced by x[i] mod p, in [0, p)."""
    x = np.array(x, float)
    for i, p in (periodic or {}).items():
        x[..., int(i)] = np.mod(x[..., int(i)], float(p))
    return x


@dataclass
class ControllerStats:
    """Bookkeeping a controller exposes for the metrics."""

    replans: int = 0
    failures: int = 0
    solve_times: list[float] = field(default_factory=list)
    iterations: list[int] = field(default_factory=list)
    statuses: dict[str, int] = field(default_factory=dict)
    out_of_domain: int = 0

    def to_dict(self) -> dict:
        it = np.asarray(self.iterations, float)
        st = np.asarray(self.solve_times, float)
        return {
            "replans": self.replans,
            "failures": self.failures,
            "statuses": dict(self.statuses),
            "out_of_domain": self.out_of_domain,
            "iterations_mean": float(it.mean()) if it.size else None,
            "iterations_total": int(it.sum()) if it.size else 0,
            "solve_time_mean_s": float(st.mean()) if st.size else None,
            "solve_time_total_s": float(st.sum()) if st.size else 0.0,
        }


class Controller:
    """Interface: ``reset(t0, x0)`` before a run, ``control(t, x) -> u`` every step."""

    name: str = "controller"

    def __init__(self) -> None:
        self.stats = ControllerStats()

    def reset(self, t0: float, x0: np.ndarray) -> None:
        self.stats = ControllerStats()

    def control(self, t: float, x: np.ndarray) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError

    def close(self) -> None:
        """Release resources (HTTP connections)."""


class LQR(Controller):
    """u = −K x from the continuous ARE on the nominal model linearised at (x=0, u=0, w=0, θ_nominal).

    The weights are the problem's: Q_x = Cᵀ Q C with C = ∂h/∂x, R from the spec.
    """

    name = "lqr"

    def __init__(self, problem, q_reg: float = 0.0):
        super().__init__()
        from scipy.linalg import solve_continuous_are

        from offline.models.feedback import linearise

        A, B, C = linearise(problem)
        Qx = C.T @ problem.Q @ C + q_reg * np.eye(A.shape[0])
        R = problem.R
        self.A, self.B = A, B
        self.P = solve_continuous_are(A, B, Qx, R)
        self.K = np.linalg.solve(R, B.T @ self.P)
        eig = np.linalg.eigvals(A - B @ self.K)
        if not np.all(eig.real < 0):
            raise ValueError(f"problem: LQR on the linearisation is not stabilising (closed-loop eigenvalues {eig})")

    def control(self, t, x):
        return -self.K @ x


class ValueFunctionFeedback(Controller):
    """u = clip(u*(x)) from an approximate HJI value function Ṽ (thesis eq. 3.19, Fig. 6.2):
    u* = −½ R⁻¹ g₂(x)ᵀ ∇Ṽ(x), evaluated at every control step, no replanning.

    ``problem``: the controllers' RobustProblem (its Q, R, γ, θ bounds and domain define
    the game, :func:`offline.value_function.from_model.value_function_for_problem`);
    ``settings``: that function's keywords (basis, order, …). The solved Ṽ is cached on
    the problem, so runs of one experiment share it.
    """

    name = "value-function"

    def __init__(self, problem, **settings):
        super().__init__()
        from offline.value_function import ValueFunctionController
        from offline.value_function.from_model import value_function_for_problem

        cache = problem.extras.setdefault("_value_function", {})
        key = tuple(sorted(settings.items()))
        if key not in cache:
            t0 = time.perf_counter()
            vf = value_function_for_problem(problem, **settings)
            if not vf.success:
                raise RuntimeError(f"value function: the Galerkin solve did not converge ({vf.status}: {vf.message})")
            cache[key] = (vf, time.perf_counter() - t0)
        self.vf, self.build_time_s = cache[key]
        self.feedback = ValueFunctionController(self.vf, u_lb=problem.spec.u_lb, u_ub=problem.spec.u_ub)

    def control(self, t, x):
        return self.feedback(np.asarray(x, float))


class _Planner(Controller):
    """Shared RHC logic: replan on a period, play the plan in between."""

    def __init__(self, replan_period: float, control_period: float = 0.01):
        super().__init__()
        if not replan_period > 0:
            raise ValueError(f"replan_period: must be > 0, got {replan_period}")
        if not control_period > 0:
            raise ValueError(f"control_period: must be > 0, got {control_period}")
        self.replan_period = replan_period
        self.control_period = control_period
        self._plan: tuple[np.ndarray, np.ndarray] | None = None
        self._table: np.ndarray | None = None
        self._t_plan = -np.inf  # when the plan being played started
        self._t_next = -np.inf  # when the next replan is due

    def reset(self, t0, x0):
        super().reset(t0, x0)
        self._plan = None
        self._t_plan = -np.inf
        self._t_next = -np.inf

    def _due(self, t: float) -> bool:
        return t >= self._t_next - 1e-9

    def _attempted(self, t: float) -> None:
        """A replan was tried at t (it may have failed): the next one is a period later."""
        self._t_next = t + self.replan_period

    def _set_plan(self, t: float, tn: np.ndarray, un: np.ndarray) -> None:
        """Adopt a plan at time t; its control is tabulated once on the control grid of
        the coming replan period (barycentric evaluation is cheap per call but not free)."""
        self._plan = (np.asarray(tn, float), np.asarray(un, float))
        self._t_plan = t
        self._attempted(t)
        n = int(np.ceil(self.replan_period / self.control_period - 1e-9)) + 2
        self._table = plan_values(self._plan[0], self._plan[1], np.arange(n) * self.control_period)

    def _play(self, t: float, nu: int) -> np.ndarray:
        if self._plan is None:
            return np.zeros(nu)
        s = t - self._t_plan
        j = int(round(s / self.control_period))
        if abs(j * self.control_period - s) < 1e-9 and 0 <= j < len(self._table):
            return self._table[j]
        tn, un = self._plan
        return plan_values(tn, un, [s])[0]

    def _count(self, status: str) -> None:
        self.stats.statuses[status] = self.stats.statuses.get(status, 0) + 1


class OnlineRHC(_Planner):
    """RHC that solves its trajectory optimisation online at every replan.

    Parameters
    ----------
    problem:
        The RobustProblem the controller believes in (single or multi-model).
    solver:
        A solver spec from ``offline.solvers.make_solver``; built once here.
    warm:
        ``"none"``, ``"previous"`` or ``"library"`` (needs ``client`` and ``library``).
    fallback:
        ``"hold"``: a failed replan keeps the old plan playing; ``"nominal"``: a replan
        that failed or whose certificate did not close (status ``not_certified``) is
        replaced by the nominal solver's plan from the same state, so only certified robust
        plans (or nominal ones) reach the plant.
    """

    def __init__(self, name: str, problem, solver, replan_period: float = 0.1, warm: str = "previous",
                 client=None, library: str | None = None, control_period: float = 0.01, fallback: str = "hold"):
        super().__init__(replan_period, control_period)
        if warm not in ("none", "previous", "library"):
            raise ValueError(f"warm: must be one of none, previous, library; got {warm!r}")
        if fallback not in ("hold", "nominal"):
            raise ValueError(f"fallback: must be one of hold, nominal; got {fallback!r}")
        self.fallback = fallback
        self._nominal = None
        if warm == "library" and (client is None or library is None):
            raise ValueError("warm: 'library' needs a LibraryClient and a library name")
        self.name = name
        self.problem = problem
        default_blas_threads()  # before the first IPOPT of the process loads OpenBLAS
        self.built = solver.build(problem)
        self.warm = warm
        self.client = client
        self.library = library
        self._last = None

    def reset(self, t0, x0):
        super().reset(t0, x0)
        self._last = None

    def _nominal_solver(self):
        if self._nominal is None:
            from offline.solvers import make_solver

            self._nominal = make_solver("nominal", certify=False).build(self.problem)
        return self._nominal

    def _library_guess(self, x: np.ndarray):
        from offline.solution import Solution

        q = self.client.query(self.library, x)
        if not q.in_domain:
            self.stats.out_of_domain += 1
        t, u, xs = q.plan.arrays()
        pr = self.problem
        traj = self.client.trajectory(self.library, q.neighbors[0].id) if q.neighbors else None
        if traj is not None and len(traj.t) == len(t):
            w, th = np.asarray(traj.w, float), np.asarray(traj.theta, float)
        else:
            w, th = np.zeros((len(t), pr.nw)), np.tile(pr.theta_nominal, (len(t), 1))
        cost = traj.cost if traj is not None and traj.cost is not None else 0.0
        return Solution(solver="library", x0=np.asarray(x, float), t=t, x=[xs], u=u, w=w, theta=th, cost=cost)

    def _adopt(self, t: float, sol) -> None:
        """Play ``sol`` from t on."""
        self._set_plan(t, sol.t, sol.u)

    def control(self, t, x):
        if self._due(t):
            if self.warm == "library":
                guess = self._library_guess(x)
            elif self.warm == "previous":
                guess = self._last
            else:
                guess = None
            sol = self.built.solve(x, warm_start=guess)
            self.stats.replans += 1
            self.stats.solve_times.append(sol.solve_time_s)
            self.stats.iterations.append(sol.iterations)
            self._count(sol.status)
            if self.fallback == "nominal" and sol.status in ("failed", "not_certified"):
                nominal = self._nominal_solver().solve(x)
                self._count("fallback_nominal")
                self.stats.solve_times[-1] += nominal.solve_time_s
                if nominal.success:
                    # the robust solution stays the warm start of the next replan (its θ(t) signals)
                    self._adopt(t, nominal)
                    if sol.success:
                        self._last = sol
                    return self._play(t, self.problem.nu)
            if sol.success:
                self._adopt(t, sol)
                self._last = sol
            else:
                # Keep playing the old plan (if any) rather than stopping, and try again
                # at the next replan time; a failure is counted and reported, never hidden.
                self.stats.failures += 1
                self._attempted(t)
        return self._play(t, self.problem.nu)


class FeedbackRHC(OnlineRHC):
    """RHC on a feedback min–max problem (:func:`offline.models.feedback.with_feedback`):
    each replan solves from the lifted state (x, x) and yields a feedforward v(t) and the
    plan's nominal states x̄(t); between replans the controller plays
    u = v(s) + K(x − x̄(s)) at the measured x (s: time since the replan), clipped to the
    control bounds as the actuator would. Takes :class:`OnlineRHC`'s parameters, with
    ``problem`` a :class:`~offline.models.feedback.FeedbackProblem`.
    """

    def __init__(self, name: str, problem, solver, replan_period: float = 0.1, **kwargs):
        from offline.models.feedback import FeedbackProblem

        if not isinstance(problem, FeedbackProblem):
            raise ValueError("problem: FeedbackRHC needs a FeedbackProblem (offline.models.feedback.with_feedback)")
        super().__init__(name, problem, solver, replan_period, **kwargs)
        self._xbar: tuple[np.ndarray, np.ndarray] | None = None
        self._xbar_table: np.ndarray | None = None
        self._u_lo, self._u_hi = problem.bounds("u")

    def reset(self, t0, x0):
        super().reset(t0, x0)
        self._xbar = self._xbar_table = None

    def _adopt(self, t: float, sol) -> None:
        super()._adopt(t, sol)
        self._xbar = (np.asarray(sol.t, float), self.problem.nominal_states(sol.x[0]))
        self._xbar_table = plan_values(*self._xbar, np.arange(len(self._table)) * self.control_period)

    def _xbar_at(self, t: float) -> np.ndarray:
        s = t - self._t_plan
        j = int(round(s / self.control_period))
        if abs(j * self.control_period - s) < 1e-9 and 0 <= j < len(self._xbar_table):
            return self._xbar_table[j]
        return plan_values(*self._xbar, [s])[0]

    def control(self, t, x):
        x = np.asarray(x, float)
        v = super().control(t, self.problem.lift_state(x))
        if self._xbar is None:
            return v
        return np.clip(v + self.problem.K @ (x - self._xbar_at(t)), self._u_lo, self._u_hi)


#: What :class:`LibraryRHC` plays after a query the server answers out of domain:
#: ``nearest``, the served plan (of the nearest stored states); ``lqr``, the LQR's law
#: (an online solve instead: ``library-rhc-solve``, :func:`clients.sim.library.library_rhc_solve`).
LIBRARY_OUT_OF_DOMAIN = ("nearest", "lqr")


class LibraryRHC(_Planner):
    """RHC from the trajectory library over HTTP.

    ``per_step=True`` queries at every control step and applies the server's ``u``
    (the blended control at the current state); otherwise the query's plan is played
    for a replan period like the online controllers.

    ``out_of_domain`` chooses what a query answered out of domain leads to (every such
    query is counted in ``stats.out_of_domain``): ``"nearest"`` plays the served plan
    as an in-domain one; ``"lqr"`` plays ``lqr.control(t, x)`` (an :class:`LQR`: the
    command u = −K x of the linearisation at the equilibrium, saturated by the actuator
    as the ``lqr`` controller's is) at every control step until the next query, and
    counts the query in ``stats.statuses["lqr"]``.

    ``periodic`` (state index → period, the system's ``periodic_states``) maps every query
    state into one period (:func:`wrap_periodic`), for a library keyed that way.
    """

    def __init__(self, client, library: str, nu: int, replan_period: float = 0.1, per_step: bool = False,
                 k: int | None = None, method: str | None = None, name: str = "library-rhc",
                 control_period: float = 0.01, out_of_domain: str = "nearest", lqr: "LQR | None" = None,
                 periodic: dict | None = None):
        super().__init__(replan_period, control_period)
        self.periodic = dict(periodic or {})
        if out_of_domain not in LIBRARY_OUT_OF_DOMAIN:
            raise ValueError(f"out_of_domain: must be one of {', '.join(LIBRARY_OUT_OF_DOMAIN)}; got {out_of_domain!r}")
        if out_of_domain == "lqr" and lqr is None:
            raise ValueError("lqr: out_of_domain 'lqr' needs the LQR controller it plays")
        self.name = name
        self.client = client
        self.library = library
        self.nu = nu
        self.per_step = per_step
        self.k = k
        self.method = method
        self.out_of_domain_mode = out_of_domain
        self.lqr = lqr
        self._on_lqr = False  # the last query was out of domain and the LQR plays until the next

    def reset(self, t0, x0):
        super().reset(t0, x0)
        self._on_lqr = False

    def _lqr_takes_over(self, t: float, q) -> bool:
        """After the query ``q`` at t: whether the LQR plays until the next query (and if so, counted)."""
        self._on_lqr = self.out_of_domain_mode == "lqr" and not q.in_domain
        if self._on_lqr:
            self._count("lqr")
            self._attempted(t)
        return self._on_lqr

    def _query(self, x):
        """The server's answer at x (mapped by ``periodic``), timed and counted (replans, out of domain)."""
        t0 = time.perf_counter()
        q = self.client.query(self.library, wrap_periodic(x, self.periodic) if self.periodic else x,
                              k=self.k, method=self.method)
        self.stats.solve_times.append(time.perf_counter() - t0)
        self.stats.replans += 1
        if not q.in_domain:
            self.stats.out_of_domain += 1
        return q

    def control(self, t, x):
        if self.per_step or self._due(t):
            q = self._query(x)
            if self._lqr_takes_over(t, q):
                return self.lqr.control(t, x)
            if self.per_step:
                return q.u_array
            tn, un, _ = q.plan.arrays()
            self._set_plan(t, tn, un)
        elif self._on_lqr:
            return self.lqr.control(t, x)
        return self._play(t, self.nu)

    def close(self):
        self.client.close()


class FeedbackLibraryRHC(LibraryRHC):
    """Library RHC from a feedback min–max library (plans of
    :func:`offline.models.feedback.with_feedback` on z = (x, x̄), served keyed by the plant
    state x): every replan takes the served feedforward v(s) and nominal states x̄(s) (the
    second half of the served ``plan.x``), and every control step plays

        u = clip(v(s) + K (x − x̄(s)), u_lb, u_ub)

    at the measured x (s: time since the replan), K the library's gain (its config's
    ``problem.feedback.K``, :func:`feedback_of_config`). Out of domain it plays as
    :class:`LibraryRHC`'s ``out_of_domain`` says (``"nearest"``: the served plan as above;
    ``"lqr"``: the LQR's command instead, until the next replan).
    """

    def __init__(self, client, library: str, K, u_bounds, replan_period: float = 0.1, k: int | None = None,
                 method: str | None = None, name: str = "library-rhc", control_period: float = 0.01,
                 out_of_domain: str = "nearest", lqr: "LQR | None" = None, periodic: dict | None = None):
        self.K = np.atleast_2d(np.asarray(K, float))
        super().__init__(client, library, self.K.shape[0], replan_period, per_step=False, k=k, method=method,
                         name=name, control_period=control_period, out_of_domain=out_of_domain, lqr=lqr,
                         periodic=periodic)
        self._shift = 0.0  # wrap_periodic(x) − x at the last replan: x̄ is in the query's coordinates
        lo, hi = (np.asarray(b, float).ravel() for b in u_bounds)
        if lo.shape != (self.nu,) or hi.shape != (self.nu,):
            raise ValueError(f"u_bounds: expected {self.nu} lower and upper bounds (one per control), got {lo.size} and {hi.size}")
        self._u_lo, self._u_hi = lo, hi
        self._xbar_table: np.ndarray | None = None
        self._xbar: tuple[np.ndarray, np.ndarray] | None = None

    def reset(self, t0, x0):
        super().reset(t0, x0)
        self._xbar = self._xbar_table = None

    def _adopt(self, t: float, tn, vn, xbar) -> None:
        """Play the feedforward ``vn`` and nominal states ``xbar`` on the times ``tn`` from t on."""
        self._set_plan(t, tn, vn)
        self._xbar = (np.asarray(tn, float), np.asarray(xbar, float))
        self._xbar_table = plan_values(*self._xbar, np.arange(len(self._table)) * self.control_period)

    def _replan(self, t: float, x: np.ndarray, q) -> None:
        """Adopt the plan the query ``q`` at the plant state x served."""
        n = self.K.shape[1]
        tn, vn, zn = q.plan.arrays()
        zn = np.asarray(zn, float)
        if zn.ndim != 2 or zn.shape[1] != 2 * n:
            raise ValueError(f"plan.x: a feedback library serves (x, x̄) plans of {2 * n} states, got shape {zn.shape}")
        self._adopt(t, tn, vn, zn[:, n:])

    def control(self, t, x):
        x = np.asarray(x, float).ravel()
        n = self.K.shape[1]
        if x.size != n:
            raise ValueError(f"x: expected {n} plant states (the gain's columns), got {x.size}")
        if self._due(t):
            self._shift = wrap_periodic(x, self.periodic) - x if self.periodic else 0.0
            q = self._query(x)
            if self._lqr_takes_over(t, q):
                return self.lqr.control(t, x)
            self._replan(t, x, q)
        elif self._on_lqr:
            return self.lqr.control(t, x)
        v = self._play(t, self.nu)
        if self._xbar is None:
            return v
        s = t - self._t_plan
        j = int(round(s / self.control_period))
        if abs(j * self.control_period - s) < 1e-9 and 0 <= j < len(self._xbar_table):
            xbar = self._xbar_table[j]
        else:
            xbar = plan_values(*self._xbar, [s])[0]
        return np.clip(v + self.K @ (x + self._shift - xbar), self._u_lo, self._u_hi)


class TrackingLibraryRHC(FeedbackLibraryRHC):
    """Library RHC from an open-loop library with a fixed tracking gain around the served
    plan: every replan takes the served controls u(s) and the plan's own states x̄(s)
    (``plan.x``, the trajectory the solver reported with the plan), and every control step
    plays

        u = clip(u(s) + K (x − x̄(s)), u_lb, u_ub).

    The plan is the library's; K is not part of the problem it was solved for, so the
    played law is not the one the plan's certificate covers. Otherwise as
    :class:`FeedbackLibraryRHC` (``periodic``, out of domain).
    """

    def _replan(self, t: float, x: np.ndarray, q) -> None:
        n = self.K.shape[1]
        tn, un, xn = q.plan.arrays()
        xn = np.asarray(xn, float)
        if xn.ndim != 2 or xn.shape[1] != n:
            raise ValueError(f"plan.x: an open-loop library serves plans of {n} states (the gain's columns), "
                             f"got shape {xn.shape}")
        self._adopt(t, tn, un, xn)


def periodic_states_of_config(config: dict) -> dict:
    """The ``periodic_states`` of the system a library's ``config`` was solved for
    (``problem.system``; empty for a system not registered or without periodic states)."""
    from offline.problem import SpecError
    from offline.systems import get_system

    system = ((config or {}).get("problem", config or {}) or {}).get("system")
    try:
        return dict(get_system(system).periodic_states) if system else {}
    except SpecError:  # a system this client does not know: no wrapping
        return {}


def feedback_of_config(config: dict) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]] | None:
    """(K, (u_lb, u_ub)) of a feedback library's config (``problem.feedback.K`` and the
    problem's control bounds, null as ∓inf), or None for an open-loop library."""
    problem = (config or {}).get("problem", config or {})
    fb = problem.get("feedback")
    if not fb:
        return None
    if fb.get("K") is None:
        raise ValueError("config.problem.feedback.K: a feedback library must record its gain K")
    K = np.atleast_2d(np.asarray(fb["K"], float))
    lo = np.array([-np.inf if v is None else v for v in problem.get("u_lb", [None] * K.shape[0])], float)
    hi = np.array([np.inf if v is None else v for v in problem.get("u_ub", [None] * K.shape[0])], float)
    return K, (lo, hi)


def library_controller(client, library: str, config: dict, nu: int, replan_period: float = 0.1, **kwargs) -> LibraryRHC:
    """The library RHC for a library of ``config``: :class:`FeedbackLibraryRHC` for a
    feedback library (:func:`feedback_of_config`), else :class:`LibraryRHC`; its queries
    wrapped by the system's ``periodic_states`` (:func:`periodic_states_of_config`) unless
    ``periodic`` is given."""
    kwargs.setdefault("periodic", periodic_states_of_config(config))
    fb = feedback_of_config(config)
    if fb is None:
        return LibraryRHC(client, library, nu, replan_period, **kwargs)
    if kwargs.pop("per_step", False):
        raise ValueError(f"controller: library {library!r} is a feedback library; per-step queries are not played "
                         "for it (its plan's feedback is played between replans)")
    K, bounds = fb
    if K.shape[0] != nu:
        raise ValueError(f"config.problem.feedback.K: {K.shape[0]} rows, the controllers have {nu} controls")
    return FeedbackLibraryRHC(client, library, K, bounds, replan_period, **kwargs)
