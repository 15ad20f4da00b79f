"""θ(t) rounds of the MCP solver (``theta_rounds``): solve, certify, add the certificate's
worst θ(t) as a signal scenario, solve again.

The first-order conditions handle w (concave in w for γ above the gain); θ(t), for which
they are not sufficient, is handled by scenario exchange, as in the exchange solver.
The signals are piecewise constant on the problem's ``theta_pieces``, which divide the
mesh, so the collocation sees every step at an interval boundary.
"""

from __future__ import annotations

import time
import weakref
from collections.abc import Callable

import numpy as np

from offline.certify import best_response_for
from offline.solution import Solution, relative_gap


class Siblings:
    """The solvers of one problem with k θ(t) signal scenarios, built on demand.

    Only the last one built is kept: a round moves on to k + 1 and does not come back,
    and the next initial state of a chain starts where the last one ended (its signals
    are handed over). An expanded robot NLP is large, so the older one is freed before
    the next is built. ``build(root, k)`` makes one; the root is held weakly, so no solver
    refers to itself through its siblings and a replaced one is freed at once.
    """

    def __init__(self, root, build: Callable[[object, int], object]) -> None:
        self._root = weakref.ref(root)
        self._build = build
        self._last: tuple[int, object] | None = None

    @property
    def root(self):
        """The solver whose siblings these are."""
        return self._root()

    def get(self, k: int):
        """The solver with ``k`` signal scenarios (the root solver for its own count)."""
        if k == self.root.signals:
            return self.root
        if self._last is None or self._last[0] != k:
            self._last = None  # freed before the next is built
            self._last = (k, self._build(self.root, k))
        return self._last[1]

    def alive(self) -> list:
        """The sibling solvers held now (at most one)."""
        return [] if self._last is None else [self._last[1]]


def best_response_hint(br, best, signal: int, node_t: np.ndarray, col_t: np.ndarray, horizon: float) -> dict:
    """A best response on the certificate's grid as node values of the MCP transcription:
    the guess for the scenario of signal number ``signal``."""
    grid_t = np.append(br.grid.starts, horizon)
    states = {a: np.array([np.interp(col_t, grid_t, xs[:, i]) for i in range(xs.shape[1])])
              for a, xs in enumerate(best.states)}
    return {"signal": signal, "w": best.scenario.w[br.grid.piece_of(node_t)].T, "states": states}


def solve_rounds(root, x0, warm: Solution | None, sensitivity: bool) -> Solution:
    """The rounds from ``x0`` for the MCP solver ``root`` (its spec says how many).

    Each round starts from the one before: the old scenarios from their own values, the
    new one from the certificate's best response (its w and states) with the costates and
    multipliers of its group's costliest scenario. A warm start from an MCP solution of
    the same transcription also hands over its signals (a neighbouring initial state or
    the previous receding-horizon plan usually meets the same θ(t)).
    """
    spec, problem, col = root.spec, root.problem, root.col
    x0 = problem.check_x0(x0)
    start = time.perf_counter()
    cap = spec.theta_rounds
    br = best_response_for(problem, **spec.certificate())
    # Θ lives on nodes 1 … n − 1 (node 0 is extrapolated); a node on a piece boundary is
    # collocated as the end of the interval before it, so it takes that side's value.
    node_t = np.maximum(col.t[1:] - 1e-9 * problem.horizon, 0.0)
    shape = (problem.ntheta, col.n - 1)
    seeds = [] if warm is None else warm.extras.get("theta_signals", [])
    signals = [np.asarray(v, float) for v in seeds if np.shape(v) == shape][-cap:]
    seen: list = []  # worst scenarios so far: extra starts of the next best response
    rounds = []
    hint = None  # the last best response, as a guess for its signal's scenario
    for r in range(cap + 1):
        solver = None  # let the last round's sibling go before the next one is built
        solver = root.siblings.get(len(signals))
        t_round = time.perf_counter()
        sol = solver.solve_once(x0, warm, sensitivity, with_certificate=False,  # certified below
                                signals=signals, hint=hint)
        t_round = time.perf_counter() - t_round
        if not sol.success:
            break
        best = br.solve(x0, sol.t, sol.u, extra_starts=seen[-3:])
        sol.worst_case_cost, sol.gap = best.cost, relative_gap(best.cost, sol.cost)
        rounds.append({"signals": len(signals), "claimed": sol.cost, "worst_case": best.cost, "gap": sol.gap,
                       "iterations": sol.iterations, "ipopt_s": sol.solve_time_s, "solve_s": t_round,
                       "certify_s": best.solve_time_s})
        if sol.gap <= spec.gap_tol:
            sol.status = "certified"
            break
        new = best.scenario.theta[br.grid.piece_of(node_t)].T  # (q × n − 1)
        repeated = any(np.allclose(new, s_) for s_ in signals)
        if repeated or r == cap:
            why = "the best response repeated a θ(t) signal" if repeated else f"theta_rounds = {cap} used up"
            sol.status = "not_certified"
            sol.message = f"{why}, gap {sol.gap:.3g} > gap_tol {spec.gap_tol:g} ({sol.message})"
            break
        signals = (signals + [new])[-cap:]
        seen.append(best.scenario)
        warm = sol
        hint = best_response_hint(br, best, len(signals) - 1, node_t, col.t, problem.horizon)
    sol.extras["theta_signals"] = signals
    sol.extras["theta_rounds"] = rounds
    sol.extras["certify_time_s"] = sum(rd["certify_s"] for rd in rounds)
    sol.solve_time_s = time.perf_counter() - start
    sol.iterations = sum(rd["iterations"] for rd in rounds) or sol.iterations
    return sol
