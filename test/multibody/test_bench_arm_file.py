"""config/bench_arm.yaml: the built machine, read only by the multibody plant."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest

from flexarm_ros.errors import ConfigError
from flexarm_ros.model.arm import load_arm_parameters
from flexarm_ros.multibody import GRAVITY_ACCEL_RANGE_50G, load_bench_arm

REPO = Path(__file__).resolve().parents[2]
BENCH = REPO / "config" / "bench_arm.yaml"


def test_bench_file_loads_and_differs_from_the_design_like_a_built_machine() -> None:
    bench = load_bench_arm(BENCH)
    nominal = load_arm_parameters(REPO / "config" / "arm.yaml")
    stage = bench.stage
    assert stage.coupling_stiffness < 0.9 * nominal.coupling_stiffness  # noticeably softer
    for name in ("flexural_rigidity", "mass_per_length"):
        ratio = getattr(stage, name) / getattr(nominal, name)
        assert ratio != 1.0 and abs(ratio - 1.0) <= 0.05, name  # within a few percent
    offset = abs(stage.payload_position - nominal.payload_position)
    assert 1e-3 <= offset <= 1e-2  # a few millimetres off
    assert 2 * math.pi * 800 < stage.base_frequency < 2 * math.pi * 1200  # near 1 kHz
    drive = bench.drive
    assert drive.coulomb_friction > 0 and drive.static_friction > drive.coulomb_friction
    assert drive.ripple_amplitude > 0 and drive.ripple_order > 0
    assert drive.encoder_offset != 0 and drive.accel_bias != 0 and drive.accel_gain != 1
    assert drive.torque_limit == 14.4 and drive.delay_samples == 1 and drive.encoder_bits == 20
    assert drive.accel_range == pytest.approx(GRAVITY_ACCEL_RANGE_50G)
    assert bench.integrator.steps_per_sample == 10


def _sources() -> list[Path]:
    files = [p for p in (REPO / "flexarm_ros").rglob("*.py")]
    files += list((REPO / "launch").glob("*")) + [REPO / "setup.py", REPO / "setup.cfg"]
    files += [p for p in (REPO / "config").glob("*") if p.name != "bench_arm.yaml"]
    return [p for p in files if p.is_file()]


def test_only_the_multibody_backend_refers_to_the_bench_file() -> None:
    multibody = REPO / "flexarm_ros" / "multibody"
    pattern = re.compile(r"bench_arm")
    offenders = [
        str(p.relative_to(REPO)) for p in _sources()
        if multibody not in p.parents and pattern.search(p.read_text(encoding="utf-8"))
    ]
    assert offenders == []
    # ... and the multibody package itself never imports the design model
    for path in multibody.rglob("*.py"):
        text = path.read_text(encoding="utf-8")
        assert not re.search(r"^\s*(from|import)\s+flexarm_ros\.(model|sim)\b", text, re.M), path


def test_bad_files_are_rejected_naming_the_parameter(tmp_path: Path) -> None:
    text = BENCH.read_text(encoding="utf-8")
    cases = {
        "payload_position": text.replace("payload_position: 0.1935", "payload_position: 0.30"),
        "coupling_stiffness": text.replace("coupling_stiffness: 760.0",
                                           "coupling_stiffness: -5.0"),
        "flexural_rigidity": text.replace("flexural_rigidity: 12.03", "flexural_rigidity: 0.0"),
        "base_stiffness": text.replace("base_stiffness: 7.28e+5", "base_stiffness: 0.0"),
        "substeps": text.replace("substeps: 0 ", "substeps: 2 "),
        "spectral_radius": text.replace("spectral_radius: 0.9", "spectral_radius: 1.5"),
        "sample_time": text.replace("sample_time: 2.0e-4", "sample_time: -1.0"),
        "bogus": text.replace("seed: 7", "seed: 7\n        bogus: 1"),
    }
    for name, content in cases.items():
        assert content != text, name
        path = tmp_path / f"{name}.yaml"
        path.write_text(content, encoding="utf-8")
        with pytest.raises(ConfigError, match=name):
            load_bench_arm(path)


def test_multibody_imports_neither_ros_nor_the_design_model() -> None:
    import subprocess
    import sys

    code = (
        "import sys, flexarm_ros.multibody\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('rclpy', 'rcl_interfaces',"
        " 'std_msgs', 'sensor_msgs') or m.startswith(('flexarm_ros.model', 'flexarm_ros.sim',"
        " 'flexarm_ros.nodes', 'flexarm_ros.cli')))\n"
        "print(bad)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
