"""What callers of a solver rely on: settings (``SolverSpec``) and a built solver (``BuiltSolver``).

A spec is an immutable, JSON-serialisable pydantic model; ``spec.build(problem)`` checks it
against the problem once and returns a built solver, which is reused for many initial
states (precompute's workers, the receding-horizon controllers, ``rtlib solve``)::

    built = make_solver("mcp", eps=1e-6).build(problem)
    sol = built.solve(x0, warm_start=neighbour)   # -> offline.solution.Solution

Each spec class declares only the options its solver accepts; ``make_solver`` rejects any
other with the list of allowed ones.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar, Protocol, runtime_checkable

import casadi as ca
from pydantic import BaseModel, ConfigDict, Field, field_validator

if TYPE_CHECKING:
    from offline.problem import RobustProblem
    from offline.solution import Solution


@runtime_checkable
class BuiltSolver(Protocol):
    """A solver built for one problem.

    ``solve(x0, warm_start=None, sensitivity=False)`` returns a :class:`Solution` whatever
    happens: a failed solve has ``status="failed"`` and the reason in ``message``.
    ``warm_start`` is any solution of the same system (a library neighbour, the previous
    receding-horizon plan, a coarser solve); the solver interpolates it onto its own nodes.
    ``sensitivity=True`` also fills ``Solution.sensitivity`` (∂u/∂x₀ at the nodes).
    """

    name: str
    spec: "SolverSpec"
    problem: "RobustProblem"

    def solve(self, x0, warm_start: "Solution | None" = None, sensitivity: bool = False) -> "Solution": ...


class SolverSpec(BaseModel):
    """Settings every solver accepts; subclasses add their own and implement ``_build``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    #: Hints for options a solver does not accept although others do (make_solver's error).
    option_hints: ClassVar[dict[str, str]] = {}
    #: whether the solver transcribes ``problem.extras["contact"]`` (offline.models.contact)
    supports_contact: ClassVar[bool] = False

    max_iter: int = Field(500, ge=1, le=100000, description="IPOPT iteration cap per NLP solve.")
    tol: float = Field(1e-8, gt=0, lt=1, description="IPOPT convergence tolerance.")
    certify: bool = Field(
        True,
        description="Run the fine-grid best response after the solve and fill worst_case_cost/gap "
        "(nominal, mcp). Exchange's rounds end with that best response, so it certifies either way.",
    )
    certify_starts: int = Field(1, ge=0, le=20, description="Random starts of the best response besides the deterministic ones.")
    certify_cold_starts: str = Field(
        "all",
        description="Which cold starts the certificate's best response runs: 'all', or a comma-separated "
        "subset of nominal, theta_ub, theta_lb, random (fewer starts search less; measure which win first).",
    )
    ipopt: dict[str, str | int | float] = Field(
        default_factory=dict,
        description="Extra IPOPT options for the solver's own NLPs, by IPOPT's names without the 'ipopt.' "
        "prefix (e.g. {'mu_strategy': 'monotone'}); applied after the solver's defaults. The certificate "
        "has its own: certify_ipopt.",
    )
    certify_ipopt: dict[str, str | int | float] = Field(
        default_factory=dict,
        description="Extra IPOPT options for the best responses of the certificate (and of exchange's rounds), "
        "as for ipopt.",
    )
    coarse_nodes: int = Field(
        0, ge=0, le=200,
        description="Coarse-to-fine start (thesis §6.5): first solve the problem with this many LGL nodes per "
        "interval, without the certificate, and start the solve from that solution interpolated (a caller's "
        "warm start then seeds the coarse solve). 0: off; otherwise at least 3, with fewer node values than the "
        "problem's mesh.",
    )
    coarse_intervals: int = Field(0, ge=0, le=200, description="Mesh intervals of the coarse solve; 0: the problem's.")

    @field_validator("ipopt", "certify_ipopt")
    @classmethod
    def _known_ipopt_options(cls, value: dict) -> dict:
        return check_ipopt_options(value)

    @field_validator("certify_cold_starts")
    @classmethod
    def _known_cold_starts(cls, value: str) -> str:
        from offline.certify import COLD_STARTS

        kinds = [k.strip() for k in value.split(",")]
        if value != "all" and (not value.strip() or any(k not in COLD_STARTS for k in kinds)):
            raise ValueError(f"certify_cold_starts: 'all' or a comma-separated subset of {', '.join(COLD_STARTS)}, got {value!r}")
        return value

    @field_validator("coarse_nodes")
    @classmethod
    def _coarse_nodes_range(cls, value: int) -> int:
        if value and value < 3:
            raise ValueError(f"coarse_nodes: 0 (off) or 3..200, got {value}")
        return value

    # -- the protocol ---------------------------------------------------------------------
    def build(self, problem: "RobustProblem") -> BuiltSolver:
        """Check these settings against ``problem`` and build the solver (once, then reuse it)."""
        if problem.extras.get("contact") is not None and not self.supports_contact:
            from offline.problem import SpecError

            kind = getattr(self, "kind", type(self).__name__)
            raise SpecError(f"solver: {kind!r} does not model contacts; problem {problem.spec.system!r} "
                            f"variant {problem.spec.variant!r} has them; use the nominal solver")
        if self.coarse_nodes:
            from offline.solvers.coarse_to_fine import CoarseToFineSolver

            return CoarseToFineSolver(self, problem)
        return self._build(problem)

    def _build(self, problem: "RobustProblem") -> BuiltSolver:
        raise NotImplementedError(f"{type(self).__name__} does not build a solver")

    def canonical(self) -> dict:
        """Every option as a JSON value, defaults included (the solver part of a
        library's identity, :func:`library_db.identity.library_config`)."""
        return self.model_dump(mode="json")

    def certificate(self) -> dict:
        """Keyword arguments of :func:`offline.certify.best_response_for` for this spec's certificate."""
        return {"random_starts": self.certify_starts, "ipopt": self.certify_ipopt,
                "cold_starts": self.certify_cold_starts}

    def without_certificate(self) -> "SolverSpec":
        """These settings for a solve whose result is only a starting point (the coarse
        solve of coarse-to-fine): no separate certificate, no coarse-to-fine of its own."""
        return self.model_copy(update={"certify": False, "coarse_nodes": 0, "coarse_intervals": 0})


def check_ipopt_options(options: dict) -> dict:
    """Reject option names or values IPOPT does not accept, naming them.

    IPOPT reads its options only when it solves, and then stops with Invalid_Option and a
    message on the console; a one-variable NLP with these options finds that out here.
    """
    if not options:
        return options
    prefixed = [k for k in options if k.startswith("ipopt.")]
    if prefixed:
        raise ValueError(f"give IPOPT option names without the 'ipopt.' prefix, got {prefixed}")
    x = ca.SX.sym("x")
    opts = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
            **{f"ipopt.{k}": v for k, v in options.items()}}
    try:
        probe = ca.nlpsol("ipopt_option_check", "ipopt", {"x": x, "f": x**2}, opts)
        probe(x0=1.0)
        status = probe.stats().get("return_status")
    except RuntimeError as exc:
        raise ValueError(f"IPOPT rejected the options {options}: {str(exc).splitlines()[-1]}") from None
    if status == "Invalid_Option":
        raise ValueError(f"IPOPT rejected one of the options {options} (an unknown name, or a value out of "
                         "its range); IPOPT's option list: https://coin-or.github.io/Ipopt/OPTIONS.html")
    return options
