"""Closed-loop simulation harness.

Imports flow one way through the package:

* data — :mod:`~clients.sim.signals`, :mod:`~clients.sim.scenario` (the validated types)
  and :mod:`~clients.sim.catalog` (scenarios loaded from ``scenarios/*.json``);
* parts — :mod:`~clients.sim.plants` and :mod:`~clients.sim.robots` (true plants),
  :mod:`~clients.sim.controllers` and :mod:`~clients.sim.osc`, :mod:`~clients.sim.plots`;
* registration — :mod:`~clients.sim.registry` (what a system brings),
  :mod:`~clients.sim.builders` (the shared controllers), :mod:`~clients.sim.kr5_tracking`
  and :mod:`~clients.sim.systems` (``default_registry()``, explicit calls);
* running — :mod:`~clients.sim.context`, :mod:`~clients.sim.runner`,
  :mod:`~clients.sim.experiment`, :mod:`~clients.sim.kr5_runs`, :mod:`~clients.sim.sweeps`,
  :mod:`~clients.sim.demo` (with :mod:`~clients.sim.library` and :mod:`~clients.sim.serverproc`).
"""
