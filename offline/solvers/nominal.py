"""Nominal solver: w = 0, θ = nominal — the non-robust baseline (thesis §6.2, "nominal RHC")."""

from __future__ import annotations

from typing import ClassVar, Literal

import casadi as ca
import numpy as np
from pydantic import Field

from offline.problem import RobustProblem, SpecError
from offline.solvers.base import square_control_modes, square_rows
from offline.solvers.collocated import CollocatedSolver, CollocatedSpec


class Nominal(CollocatedSpec):
    """Optimal control of every model with w = 0 and θ at its nominal value."""


    kind: Literal["nominal"] = "nominal"
    supports_contact: ClassVar[bool] = True
    transcription: Literal["full", "square"] = Field(
        "full",
        description="'full': collocate all N nodes of every interval and fix x(0) (thesis §4.3 as written; one "
        "condition per state and interval more than the state polynomial has, which the control absorbs). "
        "'square': leave out each interval's first collocation row, so the states are determined by the "
        "control (as in the mcp solver); the control is then limited to control_modes Legendre modes.",
    )
    control_modes: int = Field(
        0, ge=0, le=200,
        description="Legendre modes of the control per interval (polynomial degree + 1). 0: N // 2 + 1 with "
        "the square transcription, all N with the full one. The square transcription keeps at most N − 1 (the "
        "first node's control is not collocated and follows the others). Fewer modes than nodes keep the control "
        "resolvable by the collocation, which a robot's re-simulation needs on a single long interval.",
    )

    def _build(self, problem: RobustProblem) -> "NominalSolver":
        return NominalSolver(self, problem)


class NominalSolver(CollocatedSolver):
    name = "nominal"
    spec: Nominal

    def control_modes(self) -> int:
        """Legendre modes the control keeps per interval (N: no limit)."""
        N = self.problem.transcription.nodes
        modes = self.spec.control_modes
        if self.spec.transcription == "square":
            return square_control_modes(N, modes)
        return max(2, min(modes, N)) if modes else N

    def _define(self):
        pr, col = self.problem, self.col
        contact = pr.extras.get("contact")
        if contact is not None and self.spec.certify:
            raise SpecError("certify: the certificate does not model contacts; solve a contact problem with certify=False")
        U = self._controls()
        W = ca.DM.zeros(pr.nw, col.n)
        TH = ca.DM(np.tile(pr.theta_nominal[:, None], (1, col.n)))
        g, lbg, ubg, costs = [], [], [], []
        keep = square_rows(pr.transcription) if self.spec.transcription == "square" else None
        # In the square transcription the first node's control enters no defect row; the
        # top-mode row fixes it to the extrapolation of the others, and lower modes smooth
        # the control (see ``control_modes``).
        self._limit_modes(U, self.control_modes(), g, lbg, ubg)
        for a, m in enumerate(pr.models):
            X = self._model_states(a)
            if contact is not None and a == contact.model_index:
                # contact forces and their conditions per node (offline.models.contact)
                defects, cg, clb, cub = contact.collocate(self.x, col, X, U, W, TH, keep=keep)
                g += cg
                lbg += clb
                ubg += cub
            else:
                defects = col.defects(m, X, U, W, TH, keep=keep)
            d = ca.vertcat(ca.vec(defects), self._initial(a, X))
            g.append(d)
            lbg.append(np.zeros(d.size1()))
            ubg.append(np.zeros(d.size1()))
            costs.append(col.cost(m, X, U, W))
        return self._aggregate(costs, g, lbg, ubg), g, lbg, ubg

    def _run(self, x0, guess, lbx, ubx, sensitivity, with_certificate):
        contact = self.problem.extras.get("contact")
        if contact is None:
            return super()._run(x0, guess, lbx, ubx, sensitivity, with_certificate)
        if self.spec.certify if with_certificate is None else with_certificate:
            raise SpecError("certify: the certificate does not model contacts; solve a contact problem with certify=False")
        sol = super()._run(x0, guess, lbx, ubx, sensitivity, False)
        if sol.status == "optimal":  # the defect of a re-simulation with the contact forces
            from offline.models.contact import resimulate

            sol.defect = resimulate(self.problem, sol)[2]
        return sol
