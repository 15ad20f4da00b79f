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

#: ``factory(**scenario.plant_options) -> Plant``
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

    def add_plant(self, system: str, factory: PlantFactory) -> None:
        _new("plant", system, self.plants)
        self.plants[system] = factory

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

    def plant(self, system: str, **options) -> Plant:
        """The true plant of ``system`` with the scenario's ``plant_options``."""
        if system not in self.plants:
            raise ValueError(f"system: no plant for {system!r}; known: {', '.join(sorted(self.plants))}")
        return self.plants[system](**options)

    def controller(self, name: str, scenario: Scenario, ctx) -> Controller:
        """Controller ``name`` built for ``scenario``; unknown names list the known ones."""
        if name not in self.controllers:
            raise ValueError(f"controller: unknown controller {name!r}; known: {', '.join(self.controllers)}")
        return self.controllers[name](scenario, ctx)


def _new(what: str, key: str, table: dict) -> None:
    if key in table:
        raise ValueError(f"{what}: {key!r} is already registered")
