"""Settings of the MCP solver and the checks that need the problem (thesis §4.3; relaxation
eq. 6.38–6.39)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal

from pydantic import Field

from offline.models.uncertainty import ThetaClass
from offline.problem import RobustProblem, SpecError
from offline.solvers.collocated import CollocatedSpec

if TYPE_CHECKING:
    from offline.solvers.mcp.solver import MCPSolver


class MCP(CollocatedSpec):
    """First-order (complementarity) robust solver of thesis §4.3."""


    kind: Literal["mcp"] = "mcp"
    eps: float = Field(1e-6, gt=0, le=1, description="Complementarity relaxation ε in Gᵢ·Hᵢ ≤ ε (thesis eq. 6.39).")
    theta_mode: Literal["vertices", "nodes"] = Field(
        "vertices",
        description="'vertices': θ constant at each vertex of its box and at its nominal value, one w adversary "
        "per value (the inner problem is then concave in its variables when γ exceeds the gain); 'nodes': θ free "
        "at every node with first-order conditions only (thesis §4.3 as written; its stationary points can be minima).",
    )
    control_modes: int = Field(
        0, ge=0, le=200,
        description="Legendre modes of the control per interval (polynomial degree + 1); 0: N // 2 + 1. "
        "With all N − 1 modes the square transcription allows, a robot's robust control can use node-to-node "
        "patterns that the collocation does not resolve (a large re-simulation defect).",
    )
    theta_rounds: int = Field(
        0, ge=0, le=10,
        description="Rounds of θ(t) exchange after the solve: the certificate's worst time-varying θ(t) (best "
        "response on the fine grid, sampled at the nodes) joins the scenarios as a fixed signal with its own w "
        "adversary and the game is solved again, until gap ≤ gap_tol (status certified) or this many signals "
        "were added (not_certified). 0: none, the thesis's formulation. Needs certify=True.",
    )
    theta_class: ThetaClass = Field(
        default_factory=ThetaClass,
        description="The θ(t) signals the game defends against and its certificate searches "
        "(offline.models.uncertainty): {'kind': 'problem'} (the problem's theta_pieces), {'kind': 'constant'}, "
        "{'kind': 'piecewise', 'pieces': K} or {'kind': 'rate', 'pieces': K, 'rate': [ρ]}. Needs "
        "theta_mode='vertices' unless 'problem'.",
    )
    gap_tol: float = Field(1e-2, gt=0, lt=1, description="Gap that ends the θ(t) rounds (``theta_rounds``).")
    gain_check: bool = Field(
        True,
        description="Before a cold solve, compare γ with the open-loop L2 gain from w to the cost's output along "
        "the nominal plan (offline.gain); at or above it the inner maximisation is not concave, its first-order "
        "conditions admit minima, and the solve is reported failed without running IPOPT. False: solve anyway.",
    )
    saddle_tol: float = Field(
        1e-6, gt=0, lt=1,
        description="Relative tolerance of the saddle-point check: claimed ≥ calm-adversary cost − tol·max(1, |cost|) "
        "and reduced inner Hessian eigenvalues ≤ tol·max(1, max |eigenvalue|).",
    )

    def certificate(self) -> dict:
        # the certificate searches the class the game defends against
        return {**super().certificate(), "theta_class": self.theta_class}

    def without_certificate(self) -> "MCP":
        # the θ(t) rounds come from the certificate
        return super().without_certificate().model_copy(update={"theta_rounds": 0})

    def _build(self, problem: RobustProblem) -> "MCPSolver":
        from offline.solvers.mcp.solver import MCPSolver

        pieces, intervals = self.theta_class.pieces_for(problem), problem.spec.intervals
        if self.theta_class.kind != "problem" and problem.ntheta:
            if self.theta_mode != "vertices":
                raise SpecError(f"theta_class: {self.theta_class.describe()} needs theta_mode='vertices' (with "
                                "'nodes' θ is free at every node, outside the class)")
            self.theta_class.step_bound(problem)  # checks the number of rates
        if self.theta_rounds and problem.ntheta:
            if not self.certify:
                raise SpecError("theta_rounds: the θ(t) rounds come from the certificate; set certify=True "
                                "or theta_rounds=0")
            if not pieces or intervals % pieces:
                raise SpecError(
                    f"theta_rounds: the certificate's θ(t) steps must fall on mesh-interval boundaries, so the "
                    f"problem's intervals ({intervals}) must be a multiple of its theta_pieces "
                    f"({pieces}{' = one value per fine-grid piece' if not pieces else ''})"
                    f"{'' if self.theta_class.kind == 'problem' else ' of theta_class: ' + self.theta_class.describe()}; "
                    "e.g. theta_pieces=5 with intervals=10")
        return MCPSolver(self, problem)
