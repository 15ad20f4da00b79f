"""The harness's default registry: the shared controllers and the four systems rtlib ships.

Registration is explicit: :func:`default_registry` calls each system's ``register``; a
new system adds a function like :func:`register_toy2d` (plant, and any controllers,
metrics or figures of its own) and one line here.
"""

from __future__ import annotations

from clients.sim import atlas_library, atlas_push, atlas_rhc, kr5_tracking
from clients.sim.builders import register_shared_controllers
from clients.sim.plants import Toy2dPlant
from clients.sim.plots import plot_com_phase
from clients.sim.registry import Registry
from clients.sim.robots import Biped3Plant


def register_toy2d(registry: Registry) -> None:
    """toy2d (thesis §3.4): its numpy plant."""
    registry.add_plant("toy2d", Toy2dPlant)


def register_biped3(registry: Registry) -> None:
    """biped3 (thesis §6.2): the ``pin.aba`` plant and the COM phase figure (thesis Fig. 6.2, 6.7)."""
    registry.add_plant("biped3", Biped3Plant)
    registry.add_plot("biped3", "com", plot_com_phase)


def default_registry() -> Registry:
    """A new registry holding the shared controllers, toy2d, biped3, kr5 and atlas15."""
    registry = Registry()
    register_shared_controllers(registry)
    register_toy2d(registry)
    register_biped3(registry)
    kr5_tracking.register(registry)
    atlas_push.register(registry)
    atlas_rhc.register(registry)
    atlas_library.register(registry)
    return registry
