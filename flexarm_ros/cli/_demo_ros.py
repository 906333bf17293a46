"""The ROS side of ``flexarm demo``: an in-process rclpy node that drives the graph.

It talks to the nodes only through their ROS interfaces: parameters (``AsyncParameterClient``),
std_srvs/Trigger services and the JSON status topics.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from rclpy.signals import SignalHandlerOptions
from rcl_interfaces.msg import Parameter as ParameterMsg
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String
from std_srvs.srv import Trigger

from flexarm_ros.cli.demo_cmd import DemoError
from flexarm_ros.cli.graph import NodeGraph

__all__ = ["Orchestrator"]

_STATUS = {
    "plant_sim": "/plant_sim/status",
    "excitation": "/excitation/status",
    "frf_estimator": "/frf_estimator/status",
    "recorder": "/recorder/status",
    "velocity_controller": "/velocity_controller/status",
}


class Orchestrator:
    """Drive the demo's node graph over ROS interfaces."""

    def __init__(self, graph: NodeGraph, stages: Any, *,  # noqa: ANN401
                 synchronous: bool = True) -> None:
        self.graph = graph
        self.stages = stages
        self.synchronous = synchronous  # the controller applies the value stamped per sample
        # No rclpy signal handler: Ctrl-C must raise KeyboardInterrupt in the demo (which then
        # stops the recorder over its service), not shut the context down under it.
        rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
        self.node = Node("flexarm_demo")
        self.status: dict[str, dict[str, Any]] = {}
        self.tuner_result: dict[str, Any] | None = None
        for name, topic in _STATUS.items():
            self.node.create_subscription(
                String, topic, lambda msg, n=name: self._on_status(n, msg), 10
            )
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.node.create_subscription(String, "/tuner/result", self._on_tuner_result, latched)
        self.params = {
            name: AsyncParameterClient(self.node, name)
            for name in ("plant_sim", "velocity_controller", "frf_estimator", "tuner", "excitation")
        }
        self.services = {
            key: self.node.create_client(Trigger, key)
            for key in ("/excitation/start", "/excitation/stop", "/frf_estimator/reset",
                        "/tuner/load_frf", "/tuner/tune", "/recorder/stop")
        }

    # ----------------------------------------------------------------- plumbing
    def _on_status(self, name: str, msg: String) -> None:
        try:
            self.status[name] = json.loads(msg.data)
        except json.JSONDecodeError:
            pass

    def _on_tuner_result(self, msg: String) -> None:
        try:
            self.tuner_result = json.loads(msg.data)
        except json.JSONDecodeError:
            pass

    def spin(self, seconds: float = 0.05) -> None:
        rclpy.spin_once(self.node, timeout_sec=seconds)

    def wait(self, predicate, timeout: float, what: str) -> None:  # noqa: ANN001
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                msg = f"Timed out after {timeout:.0f} s waiting for {what}."
                raise DemoError(msg)
            self.graph.check()
            self.spin()

    def _future(self, future, timeout: float, what: str) -> Any:  # noqa: ANN001, ANN401
        self.wait(future.done, timeout, what)
        return future.result()

    def trigger(self, service: str, timeout: float = 60.0) -> Trigger.Response:
        client = self.services[service]
        self.wait(lambda: client.service_is_ready(), 30.0, f"service {service}")
        response = self._future(client.call_async(Trigger.Request()), timeout, f"{service} to answer")
        return response

    def set_params(self, node: str, values: dict[str, Any], *, atomic: bool = False) -> None:
        client = self.params[node]
        self.wait(client.services_are_ready, 30.0, f"the parameter services of {node}")
        params = [Parameter(k, value=v) for k, v in values.items()]
        call = client.set_parameters_atomically if atomic else client.set_parameters
        response = self._future(call(params), 30.0, f"{node} to set {sorted(values)}")
        results = [response.result] if atomic else list(response.results)
        for res in results:
            if not res.successful:
                msg = f"{node} rejected {values!r}: {res.reason}"
                raise DemoError(msg)

    def get_params(self, node: str, names: list[str]) -> dict[str, Any]:
        client = self.params[node]
        self.wait(client.services_are_ready, 30.0, f"the parameter services of {node}")
        response = self._future(client.get_parameters(names), 30.0, f"{node}'s parameters")
        return {n: Parameter.from_parameter_msg(ParameterMsg(name=n, value=v)).value
                for n, v in zip(names, response.values)}

    def sim_time(self) -> float:
        self._sim_time = max(getattr(self, "_sim_time", 0.0),
                             float(self.status.get("plant_sim", {}).get("time", 0.0)))
        return self._sim_time

    def wait_sim_time(self, t: float, timeout: float) -> None:
        self.wait(lambda: self.sim_time() >= t, timeout, f"simulated time {t:.3f} s")

    # ------------------------------------------------------------------ stages
    def wait_ready(self, timeout: float) -> None:
        self.wait(lambda: all(k in self.status for k in ("plant_sim", "excitation",
                                                         "frf_estimator")),
                  timeout, "the nodes to report their status")
        for service in self.services:
            client = self.services[service]
            self.wait(lambda c=client: c.service_is_ready(), timeout, f"service {service}")
        self.wait(lambda: self.sim_time() > 0.0, timeout, "the simulation to run")
        # The controller applies the excitation's values sample by sample only once it receives
        # them (at start-up the DDS graph can lag behind the data): wait for that before the
        # first experiment.
        if self.synchronous:  # (otherwise it applies the latest value, whenever that came)
            self.wait(lambda: int(self.status.get("velocity_controller", {}).get(
                "additive_applied", 0)) > 0, timeout, "the controller to receive the excitation")
        self.stages.say("all nodes are up; the simulation runs")

    def set_load_position(self, position: float) -> None:
        """Set plant_sim's load position and wait until its status reports it (so that the
        recording says which position is in force before the next experiment starts)."""
        self.set_params("plant_sim", {"load_position": float(position)})
        self.status.pop("plant_sim", None)
        self.wait(lambda: abs(float(self.status.get("plant_sim", {}).get("load_position", -1.0))
                              - position) < 1e-12,
                  30.0, f"plant_sim to report load position {position!r} m")

    def identify(self, out: Path, position: float, timeout: float, tag: str = "") -> Path:
        mm = round(position * 1000.0, 3)
        frf_file = out / "frf" / f"frf_{mm:g}mm{tag}.npz"
        frf_file.parent.mkdir(parents=True, exist_ok=True)
        self.set_load_position(position)
        self.set_params("frf_estimator", {"output_file": str(frf_file),
                                          "load_position": float(position)})
        response = self.trigger("/frf_estimator/reset")
        if not response.success:
            raise DemoError(f"frf_estimator/reset failed: {response.message}")
        response = self.trigger("/excitation/start", timeout=120.0)
        if not response.success:
            raise DemoError(f"excitation/start failed: {response.message}")
        self.stages.say(f"{mm:g} mm: multisine started ({response.message})")
        last = -1.0
        deadline = time.monotonic() + timeout
        while True:
            self.graph.check()
            self.spin(0.1)
            st = self.status.get("frf_estimator", {})
            if st.get("state") == "failed":
                raise DemoError(f"frf_estimator failed at {mm:g} mm: {st.get('error')}")
            if st.get("saved") and Path(str(st.get("saved"))) == frf_file and frf_file.is_file():
                break
            exc = self.status.get("excitation", {})
            done = exc.get("period_index")
            if isinstance(done, (int, float)) and done != last:
                last = done
                self.stages.say(
                    f"{mm:g} mm: period {int(done)}/{exc.get('periods_total')} "
                    f"(sim time {self.sim_time():.2f} s; FRF periods averaged "
                    f"{st.get('periods_averaged', 0)})"
                )
            if time.monotonic() > deadline:
                raise DemoError(f"Identification at {mm:g} mm did not finish in {timeout:.0f} s.")
        self.stages.say(f"{mm:g} mm: FRF saved to {frf_file}")
        return frf_file

    def tune(self, frf_files: list[Path]) -> dict[str, Any]:
        # The running tuner takes the measured FRFs: set its plants.frf_files, then ~/load_frf.
        self.set_params("tuner", {"plants.frf_files": [str(f) for f in frf_files]})
        response = self.trigger("/tuner/load_frf", timeout=120.0)
        if not response.success:
            raise DemoError(f"tuner/load_frf failed: {response.message}")
        self.stages.say(f"tuner: {response.message}")
        self.tuner_result = None
        response = self.trigger("/tuner/tune", timeout=300.0)
        self.stages.say(f"tuner: {response.message}")
        if not response.success:
            raise DemoError(f"tuner/tune failed: {response.message}")
        gains = self.get_params("velocity_controller", ["gains.p", "gains.i"])
        self.wait(lambda: self.tuner_result is not None, 10.0, "the tuner's result topic")
        result = dict(self.tuner_result or {})
        result["controller_gains"] = gains
        return result

    def validate(self, position: float, settings: dict[str, Any]) -> dict[str, Any]:
        self.set_load_position(position)
        settle = float(settings.get("settle_time", 0.3))
        step_amplitude = float(settings.get("step_amplitude", 10.0))
        step_duration = float(settings.get("step_duration", 0.6))
        dist_amplitude = float(settings.get("disturbance_amplitude", 1.0))
        self.set_params("velocity_controller", {"state.publish_every": 1})
        t_step = self.sim_time() + settle
        self.set_params("velocity_controller", {"reference.profile": "step",
                                                "reference.step_time": t_step,
                                                "reference.amplitude": step_amplitude})
        self.stages.say(f"velocity step of {step_amplitude:g} rad/s at sim time {t_step:.3f} s")
        self.wait_sim_time(t_step + step_duration, 600.0)
        t_dist = self.sim_time() + float(settings.get("disturbance_settle_time", settle))
        self.set_params("velocity_controller", {"disturbance.profile": "step",
                                                "disturbance.step_time": t_dist,
                                                "disturbance.amplitude": dist_amplitude})
        self.stages.say(f"input-disturbance step of {dist_amplitude:g} N m at sim time {t_dist:.3f} s")
        self.wait_sim_time(t_dist + step_duration, 600.0)
        self.set_params("velocity_controller", {"disturbance.profile": "none"})
        return {"step_time": t_step, "disturbance_time": t_dist, "load_position": position}

    def run_workflow(self, out: Path, positions: list[float], settings: dict[str, Any]) -> dict[str, Any]:
        self.stages.begin("identification")
        # The FRFs need joint_states, accel and excitation/signal only: the controller's
        # per-sample ~/state record (a message per sample to the recorder, on the lock-step
        # loop's critical path) is off until the validation, which needs every sample (a
        # thinned record would read as gaps to the analysis). Gain changes are in the bag's
        # /parameter_events.
        self.set_params("velocity_controller", {"state.publish_every": 0})
        timeout = float(settings.get("identification_timeout", 600.0))
        main = [self.identify(out, p, timeout) for p in positions]
        files = main
        low = settings.get("low_frequency") or {}
        if low:
            # The low-frequency |S| peak of the PI loop lies below the main grid's first line:
            # a second experiment with a longer period puts lines there (demo.yaml
            # low_frequency), positions in reverse order (the plant stays where it is).
            self.set_params("excitation", {k: v for k, v in low.items()})
            self.stages.say(f"low-frequency experiments: {low}")
            lows = {p: self.identify(out, p, timeout, tag="_low") for p in reversed(positions)}
            files = [_merge(f, lows[p]) for p, f in zip(positions, main)]
        self.stages.begin("tuning")
        result = self.tune(files)
        kp, ki = result["controller_gains"]["gains.p"], result["controller_gains"]["gains.i"]
        self.stages.say(f"controller now runs kp = {kp:.6g}, ki = {ki:.6g}")
        for warning in result.get("coverage_warnings", []):
            self.stages.say(f"WARNING: {warning}")
        checks = self.check_gains(files, positions)
        ms = _ms_per_plant(result, len(positions))
        # Worst case: the largest Ms (ties, within 1e-3, go to the larger load position, the
        # paper's worst case: the first resonance lowest, the most phase lag).
        if ms and all(math.isfinite(m) for m in ms):
            top = max(ms)
            worst = max(p for p, m in zip(positions, ms) if m >= top - 1e-3)
        else:
            worst = max(positions)
        self.stages.begin("validation")
        validation = self.validate(worst, settings)
        return {
            "kp": kp,
            "ki": ki,
            "feasible": bool(result.get("feasible", True)),
            "ms": ms,
            "load_positions_mm": [round(p * 1000.0, 3) for p in positions],
            "worst_case_position_mm": round(worst * 1000.0, 3),
            "validation": validation,
            "frf_files": [str(f) for f in files],
            "tuning": {k: result.get(k) for k in ("binding", "criterion", "constraints")
                       if k in result},
            # each binding/near-binding peak of the design: inside the measured band? resolved?
            "peak_coverage": result.get("peak_coverage", []),
            "coverage_warnings": result.get("coverage_warnings", []),
            "binding_measured": all(p.get("covered") for p in result.get("peak_coverage", [])),
            **checks,
        }

    def check_gains(self, files: list[Path], positions: list[float]) -> dict[str, Any]:
        """Ms of the gains that run: on the measured lines and on a dense grid of the ROMs."""
        from flexarm_ros.control.tuning import (  # noqa: PLC0415 (scipy: only here)
            CONTROLLER_PARAMETERS,
            check_discrete_loop,
            controller_design_from_parameters,
            family_plants,
        )
        from flexarm_ros.io.frf_file import load_frf  # noqa: PLC0415

        names = ["sample_rate", *CONTROLLER_PARAMETERS]
        design = controller_design_from_parameters(self.get_params("velocity_controller", names))
        lines = []
        for f in files:
            data = load_frf(f)
            row = data.output_index("motor_velocity")
            keep = data.valid[row]
            w = data.omega[keep]
            sens = 1.0 / (1.0 + design.frequency_response(w, discrete=True) * data.frf[row, keep])
            lines.append(float(np.max(np.abs(sens))))
        config = self.graph.config_dir / "plant_sim.yaml"
        roms = {round(float(p.metadata["load_position"]), 6): p for p in family_plants(config)}
        dense = [check_discrete_loop(roms[round(p, 6)], design, ["S:1.4"]).norms[0][1]
                 if round(p, 6) in roms else math.nan for p in positions]
        return {"ms_measured_lines": lines, "ms_rom_dense": dense}

    def stop_recorder(self) -> None:
        if self.services["/recorder/stop"].service_is_ready():
            self.trigger("/recorder/stop", timeout=30.0)

    def close(self) -> None:
        try:
            self.node.destroy_node()
        finally:
            rclpy.try_shutdown()


def _merge(main: Path, low: Path) -> Path:
    """``frf_<mm>mm.npz`` + ``frf_<mm>mm_low.npz`` -> ``frf_<mm>mm_merged.npz`` (merge_frf)."""
    from flexarm_ros.io.frf_file import load_frf, merge_frf, save_frf  # noqa: PLC0415

    return save_frf(main.with_name(main.stem + "_merged.npz"),
                    merge_frf(load_frf(main), load_frf(low)))


def _ms_per_plant(result: dict[str, Any], count: int) -> list[float]:
    """Peak |S| per measured plant (in the tuner's order) from the tuner's verification."""
    names = [p.get("name") for p in result.get("plants", []) if p.get("kind") == "frf"]
    ms = {n.get("plant"): float(n["norm"]) for n in result.get("norms", [])
          if n.get("kind") == "S" and n.get("norm") is not None}
    values = [ms.get(name, math.nan) for name in names]
    return values if len(values) == count else [math.nan] * count
