"""Static state feedback about an operating point: a robust problem whose decision is the
feedforward v(t) of the played control

    u = v + K (x − x_op),

with K a fixed gain and x_op a fixed state (a robot's stand). :func:`with_state_feedback`
turns a problem into an ordinary one on the same state x, ẋ = f(x, v + K(x − x_op), w, θ, t),
with the cost of the played control, ½∫(‖h(x)‖²_Q + ‖v + K(x − x_op)‖²_R − γ²‖w‖²) dt. A
problem with ground contacts (``extras["contact"]``, :mod:`offline.models.contact`) gets the
same law in its contact right-hand side, so every scenario copy of the exchange solver, the
nominal solve and the best response on the compliant ground play it.

Why not :func:`offline.models.feedback.with_feedback`: its reference x̄ re-integrates the
model under v and, on a plant unstable without feedback, falls with it. Here a deviation δx
from any planned path gets the same correction K δx as a tracking controller about that
path (u = u_plan + K(x − x_plan) is this law with v = u_plan − K(x_plan − x_op)), without
a reference state or a coupling between the scenario copies. Input bounds: the problem's box
bounds v, as in ``with_feedback``; the played sum is not saturated (the NLPs need it smooth).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field, fields

import casadi as ca
import numpy as np

from offline.models.robot import RobotModel
from offline.problem import Model, RobustProblem, SpecError


@dataclass(frozen=True)
class StateFeedbackProblem(RobustProblem):
    """A problem made by :func:`with_state_feedback`: control v, played control
    u = v + K(x − x_op) on the plant's own state x. ``plant`` is the original problem."""

    K: np.ndarray = field(default=None, compare=False)
    x_op: np.ndarray = field(default=None, compare=False)
    plant: RobustProblem = field(default=None, compare=False, repr=False)

    def played(self, x, v):
        """u = v + K(x − x_op) (CasADi or numeric; numeric arrays may be stacked, time first)."""
        if isinstance(x, np.ndarray) and isinstance(v, np.ndarray):
            return v + (x - self.x_op) @ self.K.T
        return _law(self.K, self.x_op, x, v)

    def stage_cost(self, model: Model, x, u, w):
        """The original stage cost of the played control."""
        return super().stage_cost(model, x, self.played(x, u), w)

    def feedforward(self, x, u) -> np.ndarray:
        """v = u − K(x − x_op): the feedforward that plays the controls ``u`` along the states
        ``x`` (arrays, time first), e.g. a plan of the original problem as a warm start."""
        return np.asarray(u, float) - (np.asarray(x, float) - self.x_op) @ self.K.T


def _law(K: np.ndarray, x_op: np.ndarray, x, v):
    return v + ca.mtimes(ca.DM(K), x - ca.DM(x_op))


def _wrap(fun: ca.Function, K: np.ndarray, x_op: np.ndarray, name: str) -> ca.Function:
    """fun(x, v + K(x − x_op), *rest): the same inputs and outputs, the control replaced."""
    ins = [ca.SX.sym(fun.name_in(i), fun.size_in(i)) for i in range(fun.n_in())]
    args = list(ins)
    args[1] = _law(K, x_op, ins[0], ins[1])
    return ca.Function(name, ins, fun.call(args), fun.name_in(), fun.name_out())


def _wrap_numeric(inner, K: np.ndarray, x_op: np.ndarray):
    def numeric(x, v, *rest):
        x = np.asarray(x, float).ravel()
        return inner(x, np.asarray(v, float).ravel() + K @ (x - x_op), *rest)

    return numeric


def with_state_feedback(problem: RobustProblem, K: np.ndarray, x_op) -> StateFeedbackProblem:
    """The problem of the feedforward v under u = v + K(x − x_op) (module docstring).

    ``K`` (nu × nx) and ``x_op`` (nx) finite; single-model problems (a contact model, if
    any, is model 0's). The transformed model's ``f`` (and its Pinocchio twin, and the
    contact model's ``f`` and twin) evaluate the original at the played control."""
    if isinstance(problem, StateFeedbackProblem):
        raise SpecError("problem: already a state-feedback problem")
    if len(problem.models) != 1:
        raise SpecError(f"problem: state feedback needs a single-model problem, got {len(problem.models)} models")
    m = problem.nominal
    K, x_op = np.asarray(K, float), np.asarray(x_op, float).ravel()
    if K.shape != (problem.nu, m.nx):
        raise SpecError(f"K: expected shape {(problem.nu, m.nx)} (controls × states), got {K.shape}")
    if x_op.shape != (m.nx,):
        raise SpecError(f"x_op: expected {m.nx} states, got {x_op.size}")
    if not (np.all(np.isfinite(K)) and np.all(np.isfinite(x_op))):
        raise SpecError("K/x_op: values must be finite")
    changes = {"name": f"{m.name}+state_feedback", "f": _wrap(m.f, K, x_op, "f")}
    if isinstance(m, RobotModel) and getattr(m, "numeric", None) is not None:
        changes["numeric"] = _wrap_numeric(m.numeric, K, x_op)
    model = dataclasses.replace(m, **changes)
    extras = {k: v for k, v in problem.extras.items() if not k.startswith("_")}
    contact = extras.get("contact")
    if contact is not None:
        extras["contact"] = dataclasses.replace(
            contact, f=_wrap(contact.f, K, x_op, "f_contact"), numeric=_wrap_numeric(contact.numeric, K, x_op))
    base = {f_.name: getattr(problem, f_.name) for f_ in fields(RobustProblem)}
    base.update(models=(model,), extras=extras)
    return StateFeedbackProblem(**base, K=K, x_op=x_op, plant=problem)
