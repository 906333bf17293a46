"""What the tuner says about an empty or useless region (issue 13 sec. 5).

The infeasibility report names the constraints that are empty on their own, each computed alone
(the gain-margin floor as a constraint of its own, ``'gain_margin'``) on the exact per-line
intervals, and a region that is applicable only with a useless bandwidth carries a warning with
the achieved crossover frequency [rad/s]. Plant set: the ROM family of config/plant_sim.yaml
with the controller of config/velocity_controller.yaml (discrete design).
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from flexarm_ros.control import tuning
from flexarm_ros.control.tuning import (
    MIN_USEFUL_CROSSOVER,
    controller_design_from_parameters,
    family_plants,
    tune,
    velocity_path,
)
from flexarm_ros.model.arm import read_ros_parameters
from flexarm_ros.sim.discrete import DiscretePlant

CONFIG = Path(__file__).resolve().parents[2] / "config"


@pytest.fixture(scope="module")
def plants() -> tuple:
    return family_plants(CONFIG / "plant_sim.yaml")


@pytest.fixture(scope="module")
def design() -> tuning.ControllerDesign:
    return controller_design_from_parameters(
        read_ros_parameters(CONFIG / "velocity_controller.yaml", "velocity_controller"))


def _crossover(plants: tuple, design: tuning.ControllerDesign, kp: float, ki: float) -> float:
    """Lowest gain crossover |L(e^{jwT})| = 1 of the discrete loops [rad/s] (brute force)."""
    omega = np.geomspace(1e-5, math.pi / design.dt * (1 - 1e-9), 200_000)
    c = design.with_gains(kp, ki).frequency_response(omega)
    found = []
    for p in plants:
        loop = c * DiscretePlant(velocity_path(p), design.dt).frequency_response(omega)[0, 0]
        mag = np.abs(loop)
        i = int(np.flatnonzero((mag[:-1] >= 1.0) & (mag[1:] < 1.0))[0])
        found.append(float(omega[i]))
    return min(found)


def test_the_gain_margin_floor_is_named_when_it_limits(plants, design):
    # a floor of 1000 leaves only gains 1000x below the stability limit
    got = tune(plants, ["S:1.4"], design=design, gain_margin_floor=1000.0, region=False)
    text = " ".join([got.reason, *got.warnings])
    assert "gain margin" in text, text
    if got.feasible:  # a sliver at tiny gains: applicable but useless, and said so
        assert got.applicable, got.reason
        assert len(got.warnings) == 1 and "crossover" in got.warnings[0]
        assert "gain margin floor 1000" in got.warnings[0]
        assert all(m.gain_margin >= 1000.0 * (1 - 1e-6) for m in got.verification.margins)
        wc = _crossover(plants, design, got.kp, got.ki)
        assert got.crossover_frequency == pytest.approx(wc, rel=1e-3)
        assert wc < MIN_USEFUL_CROSSOVER
    else:
        rep = got.optimum.infeasibility
        assert {c for _, c in rep.individually_empty} == {"gain_margin"}
    # S < 1.4 alone is feasible (the demo's constraint), so it is never blamed
    if not got.feasible:
        assert all(c != "S<1.4" for _, c in got.optimum.infeasibility.individually_empty)


def test_constraints_feasible_alone_are_not_blamed(plants, design):
    # T < 1.0001 (||T|| >= 1 with integral action) and CS < 0.001 each hold alone with tiny
    # gains; together they may not, but neither is "empty on its own"
    got = tune(plants, ["T:1.0001", "CS:0.001"], design=design, region=False)
    if got.feasible:
        assert got.verified, got.reason  # what the region admits passes the verification
    else:
        rep = got.optimum.infeasibility
        assert rep.individually_empty == (), rep
        assert rep.best_gamma_scale > 1.0  # empty means: no point at the posed gammas
        assert "Empty on their own" not in got.reason


def test_a_useless_bandwidth_carries_a_warning_with_the_crossover(plants, design):
    got = tune(plants, ["S:1.01"], design=design, region=False)
    assert got.applicable, got.reason
    wc = _crossover(plants, design, got.kp, got.ki)
    assert wc < MIN_USEFUL_CROSSOVER
    assert len(got.warnings) == 1
    reported = float(re.search(r"crossover ([0-9.eE+-]+) rad/s", got.warnings[0]).group(1))
    assert reported == pytest.approx(wc, rel=1e-3)
    assert got.to_dict()["warnings"] == list(got.warnings)
    assert got.to_dict()["crossover_frequency"] == pytest.approx(wc, rel=1e-3)


def test_the_default_design_has_no_bandwidth_warning(plants, design):
    got = tune(plants, ["S:1.4"], design=design, region=False)
    assert got.applicable
    wc = _crossover(plants, design, got.kp, got.ki)
    assert wc > MIN_USEFUL_CROSSOVER
    assert got.warnings == ()
    assert got.to_dict()["crossover_frequency"] == pytest.approx(wc, rel=1e-3)
