"""What a closed-loop run needs besides its scenario and controller: the registry, a
library server, caches of built problems and worst-case solves, and where those solves
are stored (a setting: nothing is written unless the caller names a directory)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from clients.sim.registry import Registry
from clients.sim.scenario import Scenario
from clients.sim.systems import default_registry


def controller_problem(scenario: Scenario, variant: str = "single", robust: bool = False):
    """The RobustProblem the scenario's controllers use (system defaults + overrides;
    ``robust``: the online robust solvers' problem, with ``controllers.robust_problem`` on top)."""
    from offline.systems import get_system

    overrides = dict(scenario.problem)
    if variant != "single":
        # How models combine and the variant's own options (filter cutoff, θ signals) belong
        # to the multi-model variant; overrides copied from a single-model library must not
        # replace them (a single library stores aggregate="max" and no options).
        overrides.pop("aggregate", None)
        overrides.pop("options", None)
        overrides.update(scenario.controllers.mm_problem)
    if robust:
        overrides.update(scenario.controllers.robust_problem)
    return get_system(scenario.system).problem(variant, **overrides)


@dataclass
class Context:
    """Settings and caches shared by the runs of one experiment.

    Attributes
    ----------
    client, library:
        A :class:`~clients.client.LibraryClient` and the library name, for the library
        controllers (None: no server).
    registry:
        Plants, controllers, metrics and figures by name (default: :func:`default_registry`).
    worst_case_dir:
        Where open-loop worst-case solves are stored as JSON and read back on later runs;
        None keeps them in memory for this context only.
    """

    client: object | None = None
    library: str | None = None
    registry: Registry = field(default_factory=default_registry)
    worst_case_dir: Path | None = None
    problems: dict = field(default_factory=dict)  # built problems by (system, variant, overrides)
    worst_cases: dict = field(default_factory=dict)  # worst-case solves by key

    def problem(self, scenario: Scenario, variant: str = "single", robust: bool = False):
        mm = scenario.controllers.mm_problem if variant != "single" else {}
        rob = scenario.controllers.robust_problem if robust else {}
        key = (scenario.system, variant, json.dumps(scenario.problem, sort_keys=True), json.dumps(mm, sort_keys=True),
               json.dumps(rob, sort_keys=True))
        if key not in self.problems:
            self.problems[key] = controller_problem(scenario, variant, robust)
        return self.problems[key]
