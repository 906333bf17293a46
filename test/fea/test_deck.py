"""Tests of the CalculiX deck writer (flexarm_ros.fea.deck); no solver needed.

The deck is parsed back here with a few lines of independent code (nodes, elements, masses,
springs, equations, boundaries) and checked against closed forms: the strip section, the
brick volumes (sum = S*L), the lumped inertias, the coupling stiffness and the rigid-body
kinematics of the clamp equations.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from flexarm_ros.errors import ModelError
from flexarm_ros.fea.deck import (
    FeaOptions,
    StripSection,
    write_arm_deck,
    write_cantilever_deck,
)
from flexarm_ros.model.arm import ArmParameters

S = 8.9274e-5
I = 6.5182e-11  # noqa: E741 - the paper's symbol


@pytest.fixture
def params() -> ArmParameters:
    return ArmParameters(
        elements=8, rotor_inertia=1.5e-4, coupling_stiffness=982.5, payload_position=0.19
    )


def _cards(text: str) -> list[tuple[str, list[str]]]:
    """Split a deck into (keyword line, data lines); comment lines dropped."""
    cards: list[tuple[str, list[str]]] = []
    for line in text.splitlines():
        if line.startswith("**"):
            continue
        if line.startswith("*"):
            cards.append((line, []))
        elif cards:
            cards[-1][1].append(line)
    return cards


def _nodes(text: str) -> dict[int, np.ndarray]:
    out = {}
    for key, rows in _cards(text):
        if key.upper().startswith("*NODE") and "PRINT" not in key and "FILE" not in key:
            for row in rows:
                v = row.split(",")
                out[int(v[0])] = np.array([float(x) for x in v[1:4]])
    return out


def _elements(text: str, etype: str) -> dict[int, list[int]]:
    out: dict[int, list[int]] = {}
    for key, rows in _cards(text):
        if key.upper().startswith("*ELEMENT") and f"TYPE={etype}" in key.upper():
            pending: list[int] = []
            for row in rows:
                pending += [int(v) for v in row.split(",") if v.strip()]
                if not row.rstrip().endswith(","):
                    out[pending[0]] = pending[1:]
                    pending = []
    return out


def _equations(text: str) -> list[list[tuple[int, int, float]]]:
    eqs = []
    for key, rows in _cards(text):
        if key.upper() != "*EQUATION":
            continue
        i = 0
        while i < len(rows):
            n = int(rows[i])
            terms: list[tuple[int, int, float]] = []
            i += 1
            while len(terms) < n:
                v = [x.strip() for x in rows[i].split(",")]
                terms += [(int(v[k]), int(v[k + 1]), float(v[k + 2])) for k in range(0, len(v), 3)]
                i += 1
            eqs.append(terms)
    return eqs


def _masses(text: str) -> dict[str, float]:
    out = {}
    for key, rows in _cards(text):
        m = re.match(r"\*MASS, ELSET=(\w+)", key)
        if m:
            out[m.group(1)] = float(rows[0])
    return out


def test_strip_section_from_area_and_inertia_closed_form():
    sec = StripSection.from_area_and_inertia(S, I)
    assert sec.thickness == pytest.approx(math.sqrt(12 * I / S), rel=1e-14)
    assert sec.thickness * sec.width == pytest.approx(S, rel=1e-14)
    assert sec.width * sec.thickness**3 / 12 == pytest.approx(I, rel=1e-14)
    assert sec.thickness == pytest.approx(2.9600e-3, abs=1e-7)  # h = 2.96 mm
    assert sec.width == pytest.approx(30.160e-3, abs=1e-6)  # b = 30.16 mm


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"poisson_ratio": 0.5}, "poisson_ratio"),
        ({"poisson_ratio": -0.1}, "poisson_ratio"),
        ({"elements_along": 0}, "elements_along"),
        ({"elements_width": 1.5}, "elements_width"),
        ({"element_type": "C3D8"}, "element_type"),
        ({"hub_radius": 0.0}, "hub_radius"),
        ({"hub_model": "spokes"}, "hub_model"),
        ({"cross_section_area": -1.0}, "area"),
        ({"second_moment": 1e-3}, "strong"),  # h > b: bending about the strong axis
    ],
)
def test_options_reject_bad_values(kwargs, match):
    with pytest.raises(ModelError, match=match):
        FeaOptions(**kwargs)


def test_material_reproduces_the_analytical_rigidity_and_mass(params):
    opts = FeaOptions()
    young, density = opts.material(params)
    assert young * I == pytest.approx(params.flexural_rigidity, rel=1e-14)
    assert density * S == pytest.approx(params.mass_per_length, rel=1e-14)
    assert young == pytest.approx(190.3e9, rel=1e-3)
    assert density == pytest.approx(8030.0, rel=1e-6)


def test_bricks_fill_the_strip_with_positive_volume(params):
    deck = write_arm_deck(params, modes=10, options=FeaOptions(elements_along=12))
    nodes = _nodes(deck.text)
    bricks = _elements(deck.text, "C3D20")
    assert len(bricks) == deck.layout.arm_elements
    total = 0.0
    for conn in bricks.values():
        assert len(conn) == 20
        c = np.array([nodes[n] for n in conn[:8]])
        # Corner order: bottom face 1-2-3-4 counter-clockwise seen from +z, then the top face.
        jac = np.linalg.det(np.array([c[1] - c[0], c[3] - c[0], c[4] - c[0]]))
        assert jac > 0.0
        total += jac
        # mid-edge nodes sit half-way between their corners (edge 1-2 -> node 9, ...)
        for mid, (a, b) in zip(conn[8:12], [(0, 1), (1, 2), (2, 3), (3, 0)], strict=True):
            np.testing.assert_allclose(nodes[mid], 0.5 * (c[a] + c[b]), atol=1e-15)
    assert total == pytest.approx(S * params.arm_length, rel=1e-12)


def test_payload_and_sensor_radii_are_element_ends(params):
    p = params.replace(payload_position=0.1873, sensor_position=0.2211)
    layout = write_arm_deck(p, modes=10).layout
    assert 0.1873 in layout.stations
    assert 0.2211 in layout.stations
    assert layout.stations[0] == 0.0
    assert layout.stations[-1] == p.arm_length
    steps = np.diff(layout.stations)
    assert np.all(steps > 0.0)
    assert steps.max() <= 1.5 * p.arm_length / FeaOptions().elements_along


def test_lever_masses_springs_and_total_inertia(params):
    opts = FeaOptions(hub_radius=0.04)
    deck = write_arm_deck(params, modes=10, options=opts)
    masses = _masses(deck.text)
    r = opts.hub_radius
    assert masses["EHUBMASS"] * r**2 == pytest.approx(params.hub_inertia, rel=1e-12)
    assert masses["EROTORMASS"] * r**2 == pytest.approx(params.rotor_inertia, rel=1e-12)
    assert masses["EPAYLOAD"] == pytest.approx(params.payload_mass, rel=1e-12)
    spring = re.search(r"\*SPRING, ELSET=ECOUPLING\n\n(\S+)", deck.text)
    assert spring is not None
    assert float(spring.group(1)) * r**2 == pytest.approx(params.coupling_stiffness, rel=1e-12)
    h = opts.section.thickness
    expected = params.rigid_body_inertia + params.mass_per_length * params.arm_length * h**2 / 12
    assert deck.layout.total_inertia == pytest.approx(expected, rel=1e-12)


def test_rigid_coupling_puts_the_rotor_on_the_hub(params):
    p = params.replace(coupling_stiffness=math.inf)
    deck = write_arm_deck(p, modes=10)
    masses = _masses(deck.text)
    assert "EROTORMASS" not in masses
    r = FeaOptions().hub_radius
    assert masses["EHUBMASS"] * r**2 == pytest.approx(p.hub_inertia + p.rotor_inertia, rel=1e-12)
    assert deck.layout.motor_dof == deck.layout.hub_dof


def test_clamp_equations_are_the_rigid_rotation_of_the_face(params):
    deck = write_arm_deck(params, modes=10)
    nodes = _nodes(deck.text)
    hub, hub_dof, scale = deck.layout.hub_dof
    theta = 1e-3
    u_hub = theta / scale  # u_y(H) = R theta
    face = [n for n, x in nodes.items() if n < 100_000 and x[0] == 0.0]
    dependent = {}
    for terms in _equations(deck.text):
        (node, dof, coef), rest = terms[0], terms[1:]
        if node in face:
            assert coef == 1.0
            assert dof == 1
            assert [(n, d) for n, d, _ in rest] == [(hub, hub_dof)]
            dependent[node] = -rest[0][2] * u_hub
    for node in face:
        y = nodes[node][1]
        # u_x = -y theta (equation) or an SPC where y = 0
        assert dependent.get(node, 0.0) == pytest.approx(-y * theta, rel=1e-12, abs=1e-18)


def test_payload_and_sensor_equations_average_their_section(params):
    deck = write_arm_deck(params, modes=10)
    nodes = _nodes(deck.text)
    layout = deck.layout
    for special, radius in ((layout.payload_node, 0.19), (layout.sensor_node, 0.235)):
        eqs = [t for t in _equations(deck.text) if t[0][0] == special]
        assert sorted(t[0][1] for t in eqs) == [1, 2, 3]
        for terms in eqs:
            others = terms[1:]
            assert sum(-c for _, _, c in others) == pytest.approx(1.0, abs=1e-12)
            xs = np.array([nodes[n] for n, _, _ in others])
            np.testing.assert_allclose(xs[:, 0], radius, atol=1e-15)
            # the mean of the section nodes is the centroid of the section
            np.testing.assert_allclose(xs.mean(axis=0)[1:], 0.0, atol=1e-15)


def test_frequency_step_and_outputs(params):
    deck = write_arm_deck(params, modes=17)
    assert re.search(r"\*FREQUENCY\n17\n", deck.text)
    assert "*NODE PRINT, NSET=NOUT" in deck.text
    assert "*NODE FILE" in deck.text
    assert deck.layout.expected_rigid_modes == 1
    assert deck.layout.modes == 17


@pytest.mark.parametrize(
    ("change", "kwargs", "match"),
    [
        ({}, {"options": FeaOptions(element_type="B32R")}, "B32R"),
        ({"payload_inertia": 1e-4}, {}, "payload_inertia"),
        ({"sensor_position": 0.0}, {}, "sensor"),
        ({"payload_position": 0.0}, {}, "payload"),
        ({}, {"modes": 0}, "modes"),
        ({}, {"hub": "loose"}, "hub"),
    ],
)
def test_arm_deck_rejects(params, change, kwargs, match):
    with pytest.raises(ModelError, match=match):
        write_arm_deck(params.replace(**change), **kwargs)


def test_b32r_cantilever_deck_is_a_clamped_beam(params):
    deck = write_cantilever_deck(params, options=FeaOptions(element_type="B32R", elements_along=8))
    beams = _elements(deck.text, "B32R")
    assert len(beams) == 8
    assert "*BOUNDARY\n1, 1, 6" in deck.text
    sec = FeaOptions().section
    assert f"{sec.thickness:.12e}, {sec.width:.12e}" in deck.text
    assert deck.layout.motor_dof == (0, 0, 0.0)
    with pytest.raises(ModelError, match="one brick across"):
        write_cantilever_deck(
            params, options=FeaOptions(element_type="B32R", elements_thickness=2)
        )
