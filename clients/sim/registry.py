"""The harness's registry: what each system brings to a closed-loop run.

Systems register into a :class:`Registry` by explicit calls (:func:`clients.sim.systems.default_registry`
registers the shared controllers, toy2d, biped3 and kr5): the true plant, controllers by
name, metrics that run at the end of a run (and may replace the runner's success
verdict), and extra figures. Nothing registers by being imported, and a registry is
passed to the runner through its :class:`~clients.sim.context.Context`, so a caller can
run with a registry of its own.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from clients.sim.controllers import Controller
from clients.sim.plants import Plant
from clients.sim.scenario import Scenario

#: ``factory(**scenario.plant_options) -> Plant`` (and ``problem_options=`` the scenario's
#: problem options, for a factory registered with ``with_problem_options=True``)
PlantFactory = Callable[..., Plant]
#: ``factory(scenario, ctx) -> Controller`` (``ctx`` a :class:`~clients.sim.context.Context`)
ControllerFactory = Callable[[Scenario, Any], Controller]
#: ``metrics(scenario, t, X, U, metrics) -> dict`` merged into the runner's metrics
MetricsFn = Callable[..., dict]
#: ``plot(records, path, title) -> Path``
PlotFn = Callable[[list, Path, str], Path]


@dataclass
class Registry:
    """Plants and metrics by system, controllers by name, figures by system."""

    plants: dict[str, PlantFactory] = field(default_factory=dict)
    controllers: dict[str, ControllerFactory] = field(default_factory=dict)
    metrics: dict[str, MetricsFn] = field(default_factory=dict)
    plots: dict[str, list[tuple[str, PlotFn]]] = field(default_factory=dict)
    _plant_takes_problem: set[str] = field(default_factory=set, repr=False)

    def add_plant(self, system: str, factory: PlantFactory, with_problem_options: bool = False) -> None:
        """``with_problem_options``: the plant's outputs follow the problem's options (as
        kr5's cost outputs do), so the factory also receives them as ``problem_options``."""
        _new("plant", system, self.plants)
        self.plants[system] = factory
        if with_problem_options:
            self._plant_takes_problem.add(system)

    def add_controller(self, name: str, factory: ControllerFactory) -> None:
        _new("controller", name, self.controllers)
        self.controllers[name] = factory

    def add_metrics(self, system: str, metrics: MetricsFn) -> None:
        _new("metrics", system, self.metrics)
        self.metrics[system] = metrics

    def add_plot(self, system: str, suffix: str, plot: PlotFn) -> None:
        """A figure of every scenario of ``system``, written to ``<stem>_<suffix>.png``."""
        figures = self.plots.setdefault(system, [])
        if any(s == suffix for s, _ in figures):
            raise ValueError(f"plot: {system!r} already has a figure {suffix!r}")
        figures.append((suffix, plot))

    def plant(self, system: str, problem_options: dict | None = None, **options) -> Plant:
        """The true plant of ``system`` with the scenario's ``plant_options`` (and its
        problem's options, if the plant was registered to take them)."""
        if system not in self.plants:
            raise ValueError(f"system: no plant for {system!r}; known: {', '.join(sorted(self.plants))}")
        if system in self._plant_takes_problem:
            return self.plants[system](problem_options=dict(problem_options or {}), **options)
        return self.plants[system](**options)

    def controller(self, name: str, scenario: Scenario, ctx) -> Controller:
        """Controller ``name`` built for ``scenario``; unknown names list the known ones."""
        if name not in self.controllers:
            raise ValueError(f"controller: unknown controller {name!r}; known: {', '.join(self.controllers)}")
        return self.controllers[name](scenario, ctx)


def _new(what: str, key: str, table: dict) -> None:
    if key in table:
        raise ValueError(f"{what}: {key!r} is already registered")
