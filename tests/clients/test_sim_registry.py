"""The harness registry: systems register plants, controllers, metrics and figures explicitly."""

import numpy as np
import pytest

from clients.sim.catalog import default_catalog, get_scenario
from clients.sim.context import Context
from clients.sim.controllers import Controller
from clients.sim.plants import Toy2dPlant
from clients.sim.registry import Registry
from clients.sim.runner import run
from clients.sim.scenario import CONTROLLERS
from clients.sim.systems import default_registry


class _Zero(Controller):
    name = "zero"

    def control(self, t, x):
        return np.zeros(1)


def test_default_registry_knows_every_controller_name_and_every_system_of_the_catalog():
    reg = default_registry()
    assert list(reg.controllers) == list(CONTROLLERS)  # the names scenario files may use
    assert {sc.system for sc in default_catalog()} <= set(reg.plants)
    assert set(reg.metrics) == {"kr5", "atlas15"}
    assert {s: [suffix for suffix, _ in p] for s, p in reg.plots.items()} == {"biped3": ["com"], "kr5": ["ee_path"],
                                                                              "atlas15": ["push"]}


def test_registries_are_independent_and_refuse_a_second_registration():
    a, b = default_registry(), default_registry()
    a.add_controller("zero", lambda sc, ctx: _Zero())
    assert "zero" not in b.controllers
    with pytest.raises(ValueError, match="controller: 'zero' is already registered"):
        a.add_controller("zero", lambda sc, ctx: _Zero())
    with pytest.raises(ValueError, match="plant: 'toy2d' is already registered"):
        a.add_plant("toy2d", Toy2dPlant)
    with pytest.raises(ValueError, match="plot: 'kr5' already has a figure 'ee_path'"):
        a.add_plot("kr5", "ee_path", lambda recs, path, title: path)
    with pytest.raises(ValueError, match="system: no plant for 'nope'; known: atlas15, biped3, kr5, toy2d"):
        a.plant("nope")


def test_the_runner_uses_the_registry_of_its_context():
    reg = Registry()
    reg.add_plant("toy2d", Toy2dPlant)
    reg.add_controller("zero", lambda sc, ctx: _Zero())
    reg.add_metrics("toy2d", lambda sc, t, X, U, m: {"success": False, "reason": "judged by the system", "n": len(t)})
    sc = get_scenario("toy2d-nodist").with_(duration=0.2)
    rec = run(sc, "zero", Context(registry=reg))
    assert rec.controller == "zero" and np.all(rec.u == 0.0)
    assert rec.metrics["reason"] == "judged by the system" and rec.metrics["n"] == 21
    with pytest.raises(ValueError, match="controller: unknown controller 'lqr'; known: zero"):
        run(sc, "lqr", Context(registry=reg))
