"""ROS 2 node ``tuner``: H-infinity-region PI tuning of a running ``velocity_controller``.

A thin adapter around :func:`flexarm_ros.control.tuning.tune` (sec. 3.7 of Goubej et al. 2021).
On a ``~/tune`` request it reads the fixed part F (notch, low-pass, sample rate) from the target
controller, computes the region and the optimum for the configured plant set, verifies the
optimum independently, and, only if it is applicable, sets ``gains.p`` and ``gains.i`` on the
target in ONE ``set_parameters_atomically`` request.

Services
--------
``~/tune`` (std_srvs/Trigger)
    1. read ``sample_rate`` and the filter parameters of ``target_node`` (``get_parameters``;
       the gains are designed for the F that runs, discrete at its rate by default);
    2. tune (constraints, criterion, gain-margin floor, robust, discrete: the parameters below);
    3. if the region is empty, the optimum fails verification (any norm above
       ``gamma (1 + 1e-6)``, an unstable loop) or the discrete-loop check fails: nothing is
       sent; ``success`` false, ``message`` says why (for an empty region: which plant and
       constraint empty it, and the best achievable gamma);
    4. else ``gains.p``, ``gains.i`` are set atomically (both or neither: a rejection, a crash of
       the tuner or a lost request leaves the controller on its old gains); a rejection
       (``SetParametersResult.successful`` false) is reported with the controller's reason, not
       retried; afterwards the gains and filters are read back and compared with what was
       verified.

    ``success`` is true only when the verified gains were accepted and read back. A
    binding or near-binding peak of the design that the FRFs' measured lines do not back
    (below/above the measured band, or between lines wider apart than half its width) is
    logged as a warning, and ``~/result`` lists it in ``coverage_warnings`` (every checked
    peak in ``peak_coverage``).

``~/load_frf`` (std_srvs/Trigger)
    New FRFs at run time: set ``plants.frf_files`` (live, e.g. ``ros2 param set /tuner
    plants.frf_files "[a.npz, b.npz]"``), then call ``~/load_frf``: the plant set is re-read
    from the ``plants.*`` parameters (family, model files, the FRF files now named) and
    replaces the old one for the next ``~/tune``. Setting the parameter alone changes nothing
    (as the excitation's design takes effect at its next ``~/start``). If a file cannot be
    read (or a tuning request is running), ``success`` is false, ``message`` says why and the
    previous plant set stays in force.

Topics
------
``~/result`` (std_msgs/String, published after every ``~/tune``; reliable, transient local,
    depth 1): JSON object of :meth:`flexarm_ros.control.tuning.TuningResult.to_dict` (gains,
    norms per plant, margins, binding pair, infeasibility report, region envelope, timings,
    ``peak_coverage``, ``coverage_warnings``) plus ``status`` (``applied`` | ``empty_region`` |
    ``not_verified`` | ``rejected`` | ``target_unavailable`` | ``no_plants`` | ``error``),
    ``applied`` (bool), ``target``, ``message`` and ``controller_reason`` (the target's
    rejection reason or '').
``plants.frf_topic`` (std_msgs/Float64MultiArray, subscribed when the parameter is not empty;
    reliable, transient local): the live FRF of ``frf_estimator`` (``frf_estimator/frf``,
    layout ``[quantity, output, line]`` with its sample rate, documented and decoded in
    :mod:`flexarm_ros.nodes._frf_wire`); the latest message is one more plant of the set
    ("live FRF", output ``motor_velocity``), built exactly as an FRF file is
    (:func:`flexarm_ros.control.tuning.frf_plant`: the same gains to rounding).

Parameters
----------
See :meth:`TunerNode._declare_parameters`. ``plants.*`` are read-only except
``plants.frf_files`` (the plant set is loaded at start-up, where a missing file stops the node
with exit code 2, and again by ``~/load_frf``). ``result.*`` are outputs: set by
the node after each ``~/tune`` and refused to anyone else. The others are live.

Executor: the service callback is a coroutine awaiting the parameter-client futures; it runs
in its own reentrant callback group (so the client responses and the wait timers are processed
while it waits) on ``rclpy.spin``'s SingleThreadedExecutor. The computation itself (about 3 s
for five 30-state plants) runs inside the callback; the node has no other time-critical work.
"""

from __future__ import annotations

import json
import math
import time
import traceback
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor, ParameterType, SetParametersResult
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import Trigger

from flexarm_ros.cli.paths import default_config_path
from flexarm_ros.control.hinf_region import FrfPlant
from flexarm_ros.control.tuning import (
    CONTROLLER_PARAMETERS,
    CRITERIA,
    TuningResult,
    controller_design_from_parameters,
    family_plants,
    fit_frf_plants,
    frf_plant,
    load_frf_plants,
    load_model_plants,
    parse_constraint,
    tune,
)
from flexarm_ros.errors import ConfigError, FlexarmError
from flexarm_ros.nodes._common import declare, run_node
from flexarm_ros.nodes._frf_wire import decode_frf_message

__all__ = ["RESULT_PARAMETERS", "TunerNode", "main"]

#: Output parameters of the node (set after each ``~/tune``, refused to external requests).
RESULT_PARAMETERS = (
    "result.kp",
    "result.ki",
    "result.feasible",
    "result.applied",
    "result.status",
    "result.region.kp",
    "result.region.ki_low",
    "result.region.ki_high",
)
_TARGET_PARAMETERS = ("sample_rate", *CONTROLLER_PARAMETERS)


def _latched() -> QoSProfile:
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )


class _TuneError(Exception):
    """A tuning request that ends before gains are sent (status, message)."""

    def __init__(self, message: str, *, status: str) -> None:
        super().__init__(message)
        self.status = status
        self.message = message


class TunerNode(Node):
    """Thin ROS adapter around :func:`flexarm_ros.control.tuning.tune`."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__("tuner", **kwargs)
        self._internal = False
        self._declare_parameters()
        for name in ("constraints", "criterion", "gain_margin", "target_node", "timeout"):
            reason = self._reason(name, self._param(name))
            if reason is not None:
                raise ConfigError(reason)
        self._plants = self._load_plants()
        self._live_frf: FrfPlant | None = None
        self._group = ReentrantCallbackGroup()
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._param_clients: dict[str, AsyncParameterClient] = {}
        self._busy = False
        self._pub_result = self.create_publisher(String, "~/result", _latched())
        topic = str(self._param("plants.frf_topic"))
        if topic:
            self.create_subscription(Float64MultiArray, topic, self._on_frf, _latched())
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.create_service(Trigger, "~/tune", self._on_tune, callback_group=self._group)
        self.create_service(Trigger, "~/load_frf", self._on_load_frf)
        sources = f"{len(self._plants)} plant(s)" + (f" + live FRF {topic!r}" if topic else "")
        self.get_logger().info(
            f"tuner: {sources}, target {self._param('target_node')!r}, constraints "
            f"{list(self._param('constraints'))}, criterion {self._param('criterion')}"
        )

    # ------------------------------------------------------------ parameters
    def _declare_parameters(self) -> None:
        """Declare every parameter."""
        declare(self, "constraints", ["S:1.4"],
                "Constraints 'KIND:GAMMA' (KIND S, T, PS or CS): ||S_KIND||_inf < GAMMA (eq. 48).")
        declare(self, "criterion", "max_ki", f"Selection rule: one of {', '.join(CRITERIA)}.")
        declare(self, "gain_margin", 0.0,
                "Upward gain-margin floor (factor > 1); 0 = none.", low=0.0, high=1e6)
        declare(self, "robust", False, "Use the FRF confidence discs (FRF plants only).")
        declare(self, "discrete", True,
                "Design the discrete loop at the target's sample rate (ZOH plant, Tustin PI).")
        declare(self, "target_node", "velocity_controller",
                "Controller node whose gains.p / gains.i are set (its filters define F).")
        declare(self, "timeout", 5.0,
                "Wall time [s] to wait for the target's parameter services and answers.",
                low=0.01, high=3600.0)
        declare(self, "plants.family", False,
                "Use the analytical ROM family of plants.plant_config's model block (eq. 46).",
                read_only=True)
        declare(self, "plants.plant_config", "",
                "plant_sim parameter file of the family; '' = the installed "
                "config/plant_sim.yaml.", read_only=True)
        for name, what, fixed in (
                ("plants.model_files", "NPZ plant files of the plant set.", True),
                ("plants.frf_files", "FRF files of the plant set (live: read at start-up and "
                 "by ~/load_frf).", False)):
            self.declare_parameter(
                name, Parameter.Type.STRING_ARRAY,
                ParameterDescriptor(description=what, read_only=fixed),
            )
        declare(self, "plants.frf_fit_order", 0,
                "0 = design on the FRF data; N > 0 = on order-N z-domain fits of the FRF files "
                "(eq. 29-32, rigid-body integrator imposed).", read_only=True, low=0, high=200)
        declare(self, "plants.frf_topic", "",
                "Live FRF topic (e.g. frf_estimator/frf); '' = none.", read_only=True)
        declare(self, "plants.confidence", 0.95,
                "Confidence level of the FRF discs (robust design).", read_only=True,
                low=1e-6, high=0.999999)
        # outputs (refused to external set requests in _on_set_parameters)
        out = "Output of the last ~/tune (set by the node only): "
        declare(self, "result.kp", math.nan, out + "chosen kp [N m s/rad].")
        declare(self, "result.ki", math.nan, out + "chosen ki [N m/rad].")
        declare(self, "result.feasible", False, out + "region non-empty and gains verified.")
        declare(self, "result.applied", False, out + "gains accepted by the target.")
        declare(self, "result.status", "", out + "status (see ~/result).")
        for name, what in (("kp", "kp grid [N m s/rad]"), ("ki_low", "lowest admissible ki"),
                           ("ki_high", "highest admissible ki (NaN: empty)")):
            self.declare_parameter(
                f"result.region.{name}", Parameter.Type.DOUBLE_ARRAY,
                ParameterDescriptor(description=out + f"region envelope, {what}."),
            )

    def _param(self, name: str) -> Any:
        return self.get_parameter(name).value

    def _strings(self, name: str) -> list[str]:
        """Return a string-array parameter; [] while not set (declared typed, no default)."""
        try:
            return [str(v) for v in self.get_parameter(name).value or []]
        except ParameterUninitializedException:
            return []

    @staticmethod
    def _reason(name: str, value: Any) -> str | None:
        """Why ``value`` is invalid for a live parameter (None if valid)."""
        if name == "constraints":
            if not value:
                return "Parameter constraints needs at least one 'KIND:GAMMA' entry."
            for text in value:
                try:
                    parse_constraint(text)
                except FlexarmError as err:
                    return f"Parameter constraints: {err}"
        if name == "criterion" and value not in CRITERIA:
            return f"Parameter criterion must be one of {CRITERIA!r}, got {value!r}."
        if name == "gain_margin" and not (value == 0.0 or (math.isfinite(value) and value > 1.0)):
            return f"Parameter gain_margin must be 0 (none) or a factor > 1, got {value!r}."
        if name == "target_node" and not str(value).strip():
            return "Parameter target_node must name a node."
        return None

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        for p in params:
            if p.name.startswith("result.") and not self._internal:
                return SetParametersResult(
                    successful=False,
                    reason=f"Parameter {p.name} is an output of the tuner and cannot be set.",
                )
            reason = self._reason(p.name, p.value)
            if reason is not None:
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _set_outputs(self, values: dict[str, Any]) -> None:
        self._internal = True
        try:
            results = self.set_parameters(
                [Parameter(k, value=v) for k, v in values.items()]
            )
        finally:
            self._internal = False
        for p, r in zip(values, results, strict=True):
            if not r.successful:
                self.get_logger().error(f"could not set {p}: {r.reason}")

    # ---------------------------------------------------------------- plants
    def _load_plants(self) -> list[Any]:
        plants: list[Any] = []
        try:
            if self._param("plants.family"):
                config = str(self._param("plants.plant_config")) or default_config_path(
                    "plant_sim.yaml")
                plants.extend(family_plants(config))
            plants.extend(load_model_plants(self._strings("plants.model_files")))
            fit_order = int(self._param("plants.frf_fit_order"))
            if fit_order > 0:
                plants.extend(fit_frf_plants(self._strings("plants.frf_files"), order=fit_order))
            else:
                plants.extend(load_frf_plants(self._strings("plants.frf_files"),
                                              confidence=float(self._param("plants.confidence"))))
        except FlexarmError as err:
            msg = f"The plant set cannot be loaded: {err}"
            raise ConfigError(msg) from err
        return plants

    def _on_frf(self, msg: Float64MultiArray) -> None:
        # The same path as an FRF file: message -> FrfData -> frf_plant (low-frequency
        # integrator extension, confidence discs), as load_frf_plants does for a file.
        try:
            self._live_frf = frf_plant(decode_frf_message(msg), name="live FRF",
                                       confidence=float(self._param("plants.confidence")))
        except FlexarmError as err:
            self.get_logger().warning(f"live FRF ignored: {err}")

    def _on_load_frf(self, _request: Trigger.Request, response: Trigger.Response
                     ) -> Trigger.Response:
        """``~/load_frf``: reload the plant set with the current ``plants.frf_files``."""
        files = self._strings("plants.frf_files")
        if self._busy:
            response.success = False
            response.message = "A tuning request is running; load the FRF files afterwards."
        else:
            try:
                plants = self._load_plants()
            except Exception as err:  # noqa: BLE001 - any failure keeps the old plant set
                response.success = False
                response.message = (f"Plant set unchanged ({len(self._plants)} plant(s)): "
                                    f"{err}")
            else:
                self._plants = plants
                response.success = True
                response.message = (f"Plant set loaded: {len(plants)} plant(s), "
                                    f"{len(files)} FRF file(s) {files!r}.")
        if response.success:
            self.get_logger().info(f"~/load_frf: {response.message}")
        else:
            self.get_logger().warning(f"~/load_frf: {response.message}")
        return response

    def _plant_set(self) -> list[Any]:
        plants = list(self._plants)
        if self._live_frf is not None:
            plants.append(self._live_frf)
        return plants

    # ---------------------------------------------------------------- waiting
    async def _sleep(self, seconds: float) -> None:
        done = Future()
        timer = self.create_timer(seconds, lambda: done.set_result(True) if not done.done()
                                  else None, callback_group=self._group, clock=self._steady)
        try:
            await done
        finally:
            self.destroy_timer(timer)

    async def _await(self, future: Future, what: str) -> Any:
        timeout = float(self._param("timeout"))

        def expire() -> None:
            if not future.done():
                future.cancel()

        timer = self.create_timer(timeout, expire, callback_group=self._group,
                                  clock=self._steady)
        try:
            await future
        finally:
            self.destroy_timer(timer)
        if not future.done():
            msg = f"No answer to {what} within {timeout:g} s."
            raise _TuneError(msg, status="target_unavailable")
        return future.result()

    async def _client(self, target: str) -> AsyncParameterClient:
        client = self._param_clients.get(target)
        if client is None:
            client = AsyncParameterClient(self, target, callback_group=self._group)
            self._param_clients[target] = client
        timeout = float(self._param("timeout"))
        deadline = time.monotonic() + timeout
        while not client.services_are_ready():
            if time.monotonic() >= deadline:
                msg = (f"The parameter services of the target node {target!r} are not "
                       f"available (waited {timeout:g} s): nothing was changed.")
                raise _TuneError(msg, status="target_unavailable")
            await self._sleep(0.05)
        return client

    async def _read(self, client: AsyncParameterClient, names: list[str], target: str
                    ) -> dict[str, Any]:
        response = await self._await(client.get_parameters(names),
                                     f"get_parameters on {target!r}")
        values = {}
        for name, value in zip(names, response.values, strict=True):
            if value.type == ParameterType.PARAMETER_NOT_SET:
                msg = f"The target node {target!r} has no parameter {name!r}."
                raise _TuneError(msg, status="target_unavailable")
            values[name] = parameter_value_to_python(value)
        if len(response.values) != len(names):
            msg = f"Incomplete answer from {target!r}."
            raise _TuneError(msg, status="target_unavailable")
        return values

    async def _gains_token(self, client: AsyncParameterClient, target: str) -> str:
        """The target's ``gains.token`` if its design is locked (``gains.locked``), else ''.

        An unlocked controller gets no token: it would only spread the secret into every
        ``/parameter_events`` record (and bag) of a gain change.
        """
        try:
            response = await self._await(client.get_parameters(["gains.locked", "gains.token"]),
                                         f"get_parameters on {target!r}")
        except _TuneError:
            return ""
        values = list(response.values)
        if (len(values) != 2 or values[0].type != ParameterType.PARAMETER_BOOL
                or not values[0].bool_value
                or values[1].type != ParameterType.PARAMETER_STRING):
            return ""
        return str(values[1].string_value)

    # --------------------------------------------------------------- service
    async def _on_tune(self, _request: Trigger.Request, response: Trigger.Response
                       ) -> Trigger.Response:
        if self._busy:
            response.success = False
            response.message = "A tuning request is already running; try again later."
            return response
        self._busy = True
        try:
            report = await self._tune()
        except Exception as err:  # noqa: BLE001
            self.get_logger().error(f"tuning failed:\n{traceback.format_exc()}")
            report = {"status": "error", "applied": False, "message": f"Tuning failed: {err}",
                      "controller_reason": ""}
        finally:
            self._busy = False
        report.setdefault("target", str(self._param("target_node")))
        self._pub_result.publish(String(data=json.dumps(report, allow_nan=False)))
        outputs: dict[str, Any] = {
            "result.applied": bool(report["applied"]),
            "result.status": str(report["status"]),
        }
        if "kp" in report and report["kp"] is not None:
            region = report.get("region") or {}
            outputs.update({
                "result.kp": float(report["kp"]),
                "result.ki": float(report["ki"]) if report["ki"] is not None else math.nan,
                "result.feasible": bool(report.get("applicable", False)),
                "result.region.kp": [_nan(v) for v in region.get("kp", [])],
                "result.region.ki_low": [_nan(v) for v in region.get("ki_low", [])],
                "result.region.ki_high": [_nan(v) for v in region.get("ki_high", [])],
            })
        else:
            outputs["result.feasible"] = False
        self._set_outputs(outputs)
        response.success = report["status"] == "applied"
        response.message = str(report["message"])
        if response.success:
            self.get_logger().info(f"~/tune: {response.message}")
        else:  # (one call site per severity: rclpy's logger caches it per line)
            self.get_logger().warning(f"~/tune: {response.message}")
        return response

    async def _tune(self) -> dict[str, Any]:
        target = str(self._param("target_node"))
        try:
            client = await self._client(target)
            current = await self._read(client, list(_TARGET_PARAMETERS), target)
            result = self._compute(current)
        except _TuneError as failure:
            return {"status": failure.status, "applied": False, "message": failure.message,
                    "controller_reason": ""}
        report = result.to_dict()
        report.update(target=target, controller_reason="", applied=False)
        for warning in result.coverage_warnings:  # (also in the report: coverage_warnings)
            self.get_logger().warning(f"~/tune: {warning}")
        if not result.applicable:
            report["status"] = "empty_region" if not result.feasible else "not_verified"
            report["message"] = f"Nothing sent to {target!r}: {result.reason}"
            return report
        return await self._apply(client, target, result, current, report)

    def _compute(self, current: dict[str, Any]) -> TuningResult:
        """Tune for the plant set and the target's current filters (``current`` values)."""
        try:
            design = controller_design_from_parameters(current)
        except FlexarmError as err:
            msg = f"The target's parameters are unusable: {err}"
            raise _TuneError(msg, status="error") from err
        plants = self._plant_set()
        if not plants:
            msg = ("No plant configured (plants.family, plants.model_files, plants.frf_files "
                   "or plants.frf_topic).")
            raise _TuneError(msg, status="no_plants")
        gm = float(self._param("gain_margin"))
        try:
            return tune(
                plants, list(self._param("constraints")), design=design,
                discrete=bool(self._param("discrete")),
                criterion=str(self._param("criterion")),  # type: ignore[arg-type]
                gain_margin_floor=gm if gm > 0.0 else None,
                robust=bool(self._param("robust")),
            )
        except FlexarmError as err:
            msg = f"Tuning failed: {err}"
            raise _TuneError(msg, status="error") from err

    async def _apply(self, client: AsyncParameterClient, target: str, result: TuningResult,
                     current: dict[str, Any], report: dict[str, Any]) -> dict[str, Any]:
        kp, ki = result.kp, result.ki
        request = [Parameter("gains.p", Parameter.Type.DOUBLE, kp),
                   Parameter("gains.i", Parameter.Type.DOUBLE, ki)]
        token = await self._gains_token(client, target)
        if token:  # a locked controller (gains.locked) accepts a request carrying its token
            request.append(Parameter("gains.unlock", Parameter.Type.STRING, token))
        gains = f"kp = {kp:.9g}, ki = {ki:.9g}"
        try:
            answer = await self._await(client.set_parameters_atomically(request),
                                       f"set_parameters_atomically on {target!r}")
        except _TuneError:
            answer = None
        if answer is not None and not answer.result.successful:
            report.update(status="rejected", controller_reason=answer.result.reason,
                          message=f"{target!r} rejected the verified gains {gains}: "
                          f"{answer.result.reason}")
            return report
        try:
            now = await self._read(client, list(_TARGET_PARAMETERS), target)
        except _TuneError as failure:
            report.update(status="target_unavailable",
                          message=f"Sent {gains} to {target!r} but could not read them back: "
                          f"{failure.message}")
            return report
        applied = now["gains.p"] == kp and now["gains.i"] == ki
        changed = [n for n in _TARGET_PARAMETERS
                   if n not in ("gains.p", "gains.i") and now[n] != current[n]]
        if not applied:
            report.update(status="target_unavailable" if answer is None else "error",
                          message=f"{target!r} runs kp = {now['gains.p']!r}, ki = "
                          f"{now['gains.i']!r}, not the sent {gains}.")
            return report
        report["applied"] = True
        if changed:
            report.update(status="error", message=f"Applied {gains} to {target!r}, but its "
                          f"parameters {changed!r} changed while tuning: re-tune.")
            return report
        worst = max(n.ratio for n in result.verification.norms)  # type: ignore[union-attr]
        report.update(status="applied", message=(
            f"Applied {gains} to {target!r} (verified: max norm/gamma = {worst:.9g}, "
            f"binding {result.optimum.binding_plant} {result.optimum.binding_constraint} at "
            f"{result.optimum.binding_frequency:.6g} rad/s)."))
        return report


def _nan(value: float | None) -> float:
    return math.nan if value is None else float(value)


def main(args: list[str] | None = None) -> None:
    """Entry point of ``ros2 run flexarm_ros tuner``."""
    run_node(TunerNode, "tuner", args, executor="single")


if __name__ == "__main__":
    main()

