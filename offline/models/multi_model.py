"""Multi-model sets: a nominal model, its augmented copies and how their costs combine
(thesis Def. 5.1–5.2, eq. 5.11–5.12; transcribed as in §5.4).

The models of one robust problem share the control u, the disturbance w, the parameter
θ and the output weights Q, and each starts from the nominal initial state through its
``lift``. :func:`check_models` enforces that for every system (the registry in
:mod:`offline.systems` runs it on each built problem); :func:`multi_model` builds a
checked :class:`ModelSet`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from offline.problem import Model, SpecError

AGGREGATES = ("max", "sum")


@dataclass(frozen=True)
class ModelSet:
    """Checked models (nominal first) and how their costs combine (thesis §5.4)."""

    models: tuple[Model, ...]
    aggregate: Literal["max", "sum"]

    @property
    def nominal(self) -> Model:
        return self.models[0]

    @property
    def nx_total(self) -> int:
        return sum(m.nx for m in self.models)


def _label(k: int) -> str:
    return "nominal" if k == 0 else f"augmented[{k - 1}]"


def _check_one(k: int, m: Model) -> None:
    """One model's own shapes: f(x, u, w, θ, t), h(x), bounds and P all of its state size."""
    where, nx = _label(k), m.nx
    if m.f.n_in() != 5:
        raise SpecError(f"{where}.f: model {m.name!r} must take (x, u, w, theta, t), got {m.f.n_in()} inputs")
    if int(m.f.size1_in(0)) != nx or int(m.f.size1_out(0)) != nx:
        raise SpecError(f"{where}.f: model {m.name!r} maps {int(m.f.size1_in(0))} states to "
                        f"{int(m.f.size1_out(0))} derivatives, expected {nx} (one per state name)")
    if int(m.h.size1_in(0)) != nx:
        raise SpecError(f"{where}.h: model {m.name!r} reads {int(m.h.size1_in(0))} states, expected {nx}")
    for field in ("x_lb", "x_ub"):
        shape = np.shape(getattr(m, field))
        if shape != (nx,):
            raise SpecError(f"{where}.{field}: model {m.name!r} has shape {shape}, expected {(nx,)}")
    if np.shape(m.P) != (nx, nx):
        raise SpecError(f"{where}.P: model {m.name!r} has shape {np.shape(m.P)}, expected {(nx, nx)}")


def check_models(models: Sequence[Model], aggregate: str = "max") -> None:
    """Raise :class:`SpecError` naming the field unless ``models`` (nominal first) form a
    consistent multi-model set combined by ``aggregate`` ('max' or 'sum')."""
    if aggregate not in AGGREGATES:
        raise SpecError(f"aggregate: must be 'max' or 'sum', got {aggregate!r}")
    models = tuple(models)
    if not models:
        raise SpecError("models: a problem needs at least the nominal model")
    nominal = models[0]
    sizes = [(int(m.f.size1_in(1)), int(m.f.size1_in(2)), int(m.f.size1_in(3))) for m in models]
    for k, (m, s) in enumerate(zip(models, sizes)):
        _check_one(k, m)
        if s != sizes[0]:
            raise SpecError(f"{_label(k)}: model {m.name!r} has (nu, nw, ntheta) = {s}, "
                            f"the nominal has {sizes[0]}")
        if m.nh != nominal.nh:
            raise SpecError(f"{_label(k)}.h: model {m.name!r} has {m.nh} outputs, the nominal has {nominal.nh} "
                            "(the models share the output weights Q)")
        if np.shape(m.lift) != (m.nx, nominal.nx):
            raise SpecError(f"{_label(k)}: lift of {m.name!r} has shape {np.shape(m.lift)}, "
                            f"expected {(m.nx, nominal.nx)}")
    names = [m.name for m in models]
    if len(set(names)) != len(names):
        raise SpecError(f"augmented: model names must be unique, got {names}")


def multi_model(nominal: Model, augmented: Sequence[Model] = (), aggregate: Literal["max", "sum"] = "max") -> ModelSet:
    """A checked multi-model set (:func:`check_models`): shared u, w, θ and output sizes,
    lifts from the nominal state, unique names."""
    models = (nominal, *augmented)
    check_models(models, aggregate)
    return ModelSet(models=models, aggregate=aggregate)
