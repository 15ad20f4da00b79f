"""Multi-model sets: the consistency checks hold for every system, robots and toy2d alike."""

from __future__ import annotations

from dataclasses import replace

import casadi as ca
import numpy as np
import pytest

from offline.models.augment import with_input_filter, with_robot_input_filter, with_theta_signal
from offline.models.multi_model import check_models, multi_model
from offline.problem import SpecError
from offline.systems import biped3, get_system, toy2d


def test_multi_model_checks_sizes_names_and_aggregate():
    nom = biped3.nominal_model()
    ms = multi_model(nom, [with_robot_input_filter(nom, 10.0)], aggregate="sum")
    assert ms.nx_total == 18 and ms.aggregate == "sum" and ms.nominal is nom
    with pytest.raises(SpecError, match="augmented: model names must be unique"):
        multi_model(nom, [nom])
    with pytest.raises(SpecError, match=r"augmented\[0\]: model 'toy2d' has \(nu, nw, ntheta\)"):
        multi_model(nom, [toy2d.nominal_model()])
    with pytest.raises(SpecError, match="aggregate: must be 'max' or 'sum'"):
        multi_model(nom, [], aggregate="mean")


def test_toy2d_multi_model_variants_pass_the_checks():
    for variant, nx in (("mm_theta", 6), ("mm_filter", 6)):
        pr = get_system("toy2d").problem(variant)
        assert sum(m.nx for m in pr.models) == nx
        check_models(pr.models, pr.spec.aggregate)


def test_bad_toy2d_multi_models_are_rejected_naming_the_field():
    nom = toy2d.nominal_model()
    filt = with_input_filter(nom, 10.0)
    with pytest.raises(SpecError, match=r"augmented\[0\]: lift of 'toy2d\+lowpass10Hz' has shape \(2, 2\), "
                                        r"expected \(4, 2\)"):
        multi_model(nom, [replace(filt, lift=np.eye(2))])
    with pytest.raises(SpecError, match=r"augmented\[0\]\.P: model 'toy2d\+lowpass10Hz' has shape \(2, 2\)"):
        multi_model(nom, [replace(filt, P=np.eye(2))])
    with pytest.raises(SpecError, match=r"augmented\[1\]\.x_lb: model 'short' has shape \(1,\), expected \(2,\)"):
        multi_model(nom, [filt, replace(nom, name="short", x_lb=np.zeros(1))])
    with pytest.raises(SpecError, match="augmented: model names must be unique, got \\['toy2d', 'toy2d'\\]"):
        multi_model(nom, [with_theta_signal(nom, lambda t: 0.5 * ca.sin(t), "toy2d")])
    x = ca.SX.sym("x", 2)
    two = replace(nom, name="two outputs", h=ca.Function("h", [x], [x], ["x"], ["z"]))
    with pytest.raises(SpecError, match=r"augmented\[0\]\.h: model 'two outputs' has 2 outputs, the nominal has 1"):
        multi_model(nom, [two])


def test_the_registry_checks_problems_a_builder_assembled_by_hand():
    """A system whose builder skips :func:`multi_model` still gets its models checked."""
    system = get_system("toy2d")
    nom = toy2d.nominal_model()

    def sloppy(spec):
        good = toy2d.build(spec)
        return replace(good, models=(nom, replace(with_input_filter(nom, 10.0), lift=np.eye(2))))

    bad = replace(system, builder=sloppy)
    with pytest.raises(SpecError, match=r"augmented\[0\]: lift of 'toy2d\+lowpass10Hz' has shape \(2, 2\)"):
        bad.build(bad.spec("mm_filter"))
    assert len(system.build(system.spec("mm_filter")).models) == 2
