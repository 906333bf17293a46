"""The velocity controller of eq. (47): PI × notch × Butterworth low-pass, discretised.

Design (continuous time, eq. (47) with the notch typos of the print corrected)::

    C(s) = (kp + ki / s) · N(s) · L(s),
    N(s) = (s² + 2 ζz ωn s + ωn²) / (s² + 2 ζp ωn s + ωn²),      0 ≤ ζz < ζp,
    L(s) = ωf² / (s² + 2 ζf ωf s + ωf²),                          ζf = 1/√2 (Butterworth).

``F = N · L`` is the *fixed part* (not tuned by the H∞-region tuner); ``kp + ki · I`` the PI part
with ``I(s) = 1/s``.

Discretisation at the loop sample time T (method ``"tustin"``, the default with ``prewarp=True``):

* the integrator by plain Tustin, ``I(z) = T/2 · (z + 1)/(z − 1)``;
* each filter by Tustin with pre-warping at its own centre frequency, ``s ← c (z − 1)/(z + 1)``
  with ``c = ω0 / tan(ω0 T / 2)`` (ω0 = ωn for the notch, ωf for the low-pass). The discrete
  response at ω0 then equals the continuous one exactly: the notch bottom ``N(e^{jωnT}) = ζz/ζp``
  is at ωn, and the low-pass is −3 dB (Butterworth) and −90° exactly at ωf. With
  ``prewarp=False`` both use ``c = 2/T``.

So the discrete controller is exactly ``C(z) = (kp + ki I(z)) · F(z)``, the product the tuner
designs against (:meth:`ControllerDesign.integrator_response`,
:meth:`ControllerDesign.fixed_response`).

Realisation (:class:`VelocityController`), per sample k, error ``e = reference − measurement``::

    i_k = i_{k−1} + ki T/2 (e[k] + e[k−1])     Tustin integral term [N m]
    p   = kp e[k] + i_k                        PI output, input of the filters
    r   = F(z) p                               notch, then low-pass: two DF-II-transposed biquads
    u   = clamp(r, u_clamp_min, u_clamp_max)   torque command [N m], the last element

The integrator state is the integral term's own contribution ``i`` (in N m, ``ki`` applied), so
a change of ``ki`` only changes future increments, and a change of ``kp`` is made bumpless by
``i ← i − (kp_new − kp_old) e[k−1]`` (the PI output evaluated at the last error is unchanged).
The clamp acts on the filter output; the anti-windup feeds the integral term (through F, whose DC
gain is 1): ``"back_calculation"`` adds ``(T/Tt)(u − r)`` to ``i`` after each sample,
``"conditional_integration"`` skips the sample's increment when the output is clamped and the
error pushes further into the clamp, ``(r − u) e > 0`` (the conditions of ros2_controllers'
``pid_controller`` / control_toolbox ``Pid``). The per-sample code is plain float arithmetic
(no numpy).

References
----------
.. [1] L. Goubej et al., "Employment of the FEM in the design of a mechatronic system: a flexible
   arm motion stage", Appl. Sci. 11 (2021) 3689, eqs. (33), (35), (47).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np
import scipy.signal
from numpy.typing import ArrayLike, NDArray

from flexarm_ros.errors import ControlError

__all__ = [
    "ANTIWINDUP_STRATEGIES",
    "BUTTERWORTH_DAMPING",
    "DEFAULT_LOWPASS_FREQUENCY",
    "DEFAULT_NOTCH_FREQUENCY",
    "DEFAULT_NOTCH_POLE_DAMPING",
    "DEFAULT_NOTCH_ZERO_DAMPING",
    "DEFAULT_SAMPLE_TIME",
    "NYQUIST_MARGIN",
    "AntiwindupStrategy",
    "ControllerDesign",
    "VelocityController",
    "check_design_change",
    "notch_damping_from_depth_width",
]

FloatArray = NDArray[np.float64]
ComplexArray = NDArray[np.complex128]

AntiwindupStrategy = Literal["none", "back_calculation", "conditional_integration"]
#: Accepted values of ``antiwindup_strategy`` (ros2_controllers' names).
ANTIWINDUP_STRATEGIES: tuple[str, ...] = get_args(AntiwindupStrategy)

#: The paper's loop rate, 5 kHz [s].
DEFAULT_SAMPLE_TIME = 2.0e-4
#: Notch centre frequency of sec. 3.7 (actuator–arm bending mode) [rad/s].
DEFAULT_NOTCH_FREQUENCY = 2640.0
#: Notch zero damping ζz. Not stated in the paper: chosen with ζp for a −20 dB deep notch
#: (depth ζz/ζp = 0.1) whose −3 dB width 2 ζp ωn ≈ ωn tolerates the shift of the mode.
DEFAULT_NOTCH_ZERO_DAMPING = 0.05
#: Notch pole damping ζp (see :data:`DEFAULT_NOTCH_ZERO_DAMPING`).
DEFAULT_NOTCH_POLE_DAMPING = 0.5
#: Low-pass cut-off frequency of sec. 3.7 [rad/s].
DEFAULT_LOWPASS_FREQUENCY = 4750.0
#: Damping of a 2nd-order Butterworth low-pass, 1/√2.
BUTTERWORTH_DAMPING = 1.0 / math.sqrt(2.0)
#: Filter frequencies must lie below ``NYQUIST_MARGIN · π / T`` (pre-warping diverges at Nyquist).
NYQUIST_MARGIN = 0.9
#: Automatic tracking time constant never below this many sample times.
_MIN_AUTO_TRACKING_SAMPLES = 10.0

_AW_NONE, _AW_BACK, _AW_CONDITIONAL = 0, 1, 2
_AW_CODES = {
    "none": _AW_NONE,
    "back_calculation": _AW_BACK,
    "conditional_integration": _AW_CONDITIONAL,
}

_IDENTITY_BIQUAD = (np.array([1.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]))


def notch_damping_from_depth_width(
    depth: float, width: float, frequency: float
) -> tuple[float, float]:
    """Damping ratios (ζz, ζp) of the notch from its depth and width.

    Parameters
    ----------
    depth : float
        Gain at the centre, ``|N(jωn)| = ζz/ζp``, in [0, 1) (0.1 = −20 dB).
    width : float
        Width ``2 ζp ωn`` [rad/s]: the −3 dB bandwidth of the notch for depth → 0.
    frequency : float
        Centre frequency ωn [rad/s].

    Returns
    -------
    tuple of float
        ``(zeta_z, zeta_p) = (depth · width / (2 ωn), width / (2 ωn))``.
    """
    for name, value in (("depth", depth), ("width", width), ("frequency", frequency)):
        if not _is_real(value) or not math.isfinite(value):
            msg = f"Notch {name} must be a finite number, got {value!r}."
            raise ControlError(msg)
    if not 0.0 <= depth < 1.0:
        msg = f"Notch depth must lie in [0, 1) (a gain ratio), got {depth!r}."
        raise ControlError(msg)
    if not (width > 0.0 and frequency > 0.0):
        msg = f"Notch width and frequency must be positive, got {width!r} and {frequency!r} rad/s."
        raise ControlError(msg)
    zeta_p = width / (2.0 * frequency)
    return depth * zeta_p, zeta_p


def _is_real(value: object) -> bool:
    real = isinstance(value, int | float | np.integer | np.floating)
    return real and not isinstance(value, bool)


def _prewarp_constant(omega0: float, dt: float, *, prewarp: bool) -> float:
    """Bilinear constant c of ``s ← c (z − 1)/(z + 1)``: ``ω0 / tan(ω0 T/2)`` or ``2/T``."""
    if prewarp:
        return omega0 / math.tan(0.5 * omega0 * dt)
    return 2.0 / dt


@dataclass(frozen=True, kw_only=True)
class ControllerDesign:
    """Design parameters of the controller (47) and its discretisation; validated on creation.

    Parameters
    ----------
    kp : float
        Proportional gain [N m / (rad/s)], ≥ 0.
    ki : float
        Integral gain [N m / rad], ≥ 0.
    dt : float
        Loop sample time T [s] (2e-4 = 5 kHz).
    notch_frequency : float or None
        Notch centre ωn [rad/s]; ``None`` for no notch.
    notch_zero_damping, notch_pole_damping : float
        ζz ≥ 0 and ζp > ζz of the notch (see :func:`notch_damping_from_depth_width`).
    lowpass_frequency : float or None
        Low-pass natural frequency ωf [rad/s]; ``None`` for no low-pass.
    lowpass_damping : float
        ζf > 0 (1/√2: Butterworth).
    u_clamp_min, u_clamp_max : float
        Output clamp [N m], ``u_clamp_min < u_clamp_max``; ±inf for none (ros2_controllers names).
    antiwindup_strategy : {"none", "back_calculation", "conditional_integration"}
        Anti-windup of the integral term when the output is clamped.
    tracking_time_constant : float
        Tt [s] of back-calculation; 0 selects ``max(kp/ki, 10 T)`` (control_toolbox's kp/ki).
    prewarp : bool
        Pre-warp each filter at its centre frequency (default); plain Tustin otherwise.

    Raises
    ------
    ControlError
        If a field is not a finite number (clamps may be infinite), a gain is negative, a filter
        frequency is not below ``NYQUIST_MARGIN · π/T``, a damping ratio is out of range, the
        clamps are not ordered, or the back-calculation tracking loop would be unstable.
    """

    kp: float
    ki: float
    dt: float = DEFAULT_SAMPLE_TIME
    notch_frequency: float | None = DEFAULT_NOTCH_FREQUENCY
    notch_zero_damping: float = DEFAULT_NOTCH_ZERO_DAMPING
    notch_pole_damping: float = DEFAULT_NOTCH_POLE_DAMPING
    lowpass_frequency: float | None = DEFAULT_LOWPASS_FREQUENCY
    lowpass_damping: float = BUTTERWORTH_DAMPING
    u_clamp_min: float = -math.inf
    u_clamp_max: float = math.inf
    antiwindup_strategy: AntiwindupStrategy = "none"
    tracking_time_constant: float = 0.0
    prewarp: bool = True

    # ---------------------------------------------------------------- validation
    def __post_init__(self) -> None:
        dt = self._number("dt", low=0.0, strict=True, note=" (a sample time in s)")
        self._number("kp", low=0.0)
        self._number("ki", low=0.0)
        nyquist = math.pi / dt
        for name in ("notch_frequency", "lowpass_frequency"):
            if getattr(self, name) is not None:
                self._number(
                    name,
                    low=0.0,
                    strict=True,
                    high=NYQUIST_MARGIN * nyquist,
                    note=f" rad/s ({NYQUIST_MARGIN} x the Nyquist frequency pi/dt = {nyquist!r})",
                )
        zeta_p = self._number("notch_pole_damping", low=0.0, strict=True)
        self._number(
            "notch_zero_damping", low=0.0, high=zeta_p, note=" = notch_pole_damping (a notch)"
        )
        self._number("lowpass_damping", low=0.0, strict=True)
        self._number("tracking_time_constant", low=0.0, note=" (0: automatic)")
        self._validate_options()

    def _number(
        self,
        name: str,
        *,
        low: float,
        strict: bool = False,
        high: float | None = None,
        note: str = "",
    ) -> float:
        """Coerce field ``name`` to a finite float in its range or raise ControlError."""
        value = getattr(self, name)
        ok = _is_real(value) and math.isfinite(value)
        if ok:
            ok = (value > low if strict else value >= low) and (high is None or value < high)
        if not ok:
            bounds = f"{'>' if strict else '>='} {low!r}"
            if high is not None:
                bounds += f" and < {high!r}"
            msg = f"Controller field {name} must be a finite number {bounds}{note}, got {value!r}."
            raise ControlError(msg)
        value = float(value)
        object.__setattr__(self, name, value)
        return value

    def _validate_options(self) -> None:
        for name in ("u_clamp_min", "u_clamp_max"):
            value = getattr(self, name)
            if not _is_real(value) or math.isnan(value):
                msg = f"Controller field {name} must be a number (inf for none), got {value!r}."
                raise ControlError(msg)
            object.__setattr__(self, name, float(value))
        if not self.u_clamp_min < self.u_clamp_max:
            msg = (
                "Controller fields u_clamp_min < u_clamp_max required, got "
                f"u_clamp_min = {self.u_clamp_min!r} and u_clamp_max = {self.u_clamp_max!r}."
            )
            raise ControlError(msg)
        if self.antiwindup_strategy not in ANTIWINDUP_STRATEGIES:
            msg = (
                f"Controller field antiwindup_strategy must be one of {ANTIWINDUP_STRATEGIES!r}, "
                f"got {self.antiwindup_strategy!r}."
            )
            raise ControlError(msg)
        if not isinstance(self.prewarp, bool | np.bool_):
            msg = f"Controller field prewarp must be a bool, got {self.prewarp!r}."
            raise ControlError(msg)
        object.__setattr__(self, "prewarp", bool(self.prewarp))
        if self.antiwindup_strategy == "back_calculation" and self.ki > 0.0:
            radius = self.tracking_loop_spectral_radius()
            if not radius < 1.0:
                msg = (
                    f"Controller field tracking_time_constant = {self.tracking_time_constant!r} s "
                    f"is too small for dt = {self.dt!r} s: the back-calculation loop through the "
                    f"filters is unstable (spectral radius {radius:.6g})."
                )
                raise ControlError(msg)

    # ------------------------------------------------------------- derived data
    def with_gains(self, kp: float, ki: float) -> ControllerDesign:
        """Return a validated copy with new PI gains (everything else unchanged)."""
        return dataclasses.replace(self, kp=kp, ki=ki)

    @property
    def nyquist_frequency(self) -> float:
        """π / T [rad/s]."""
        return math.pi / self.dt

    @property
    def notch_depth(self) -> float:
        """Notch gain at its centre, ζz/ζp (1 when there is no notch)."""
        if self.notch_frequency is None:
            return 1.0
        return self.notch_zero_damping / self.notch_pole_damping

    @property
    def notch_width(self) -> float:
        """Notch width 2 ζp ωn [rad/s] (0 when there is no notch)."""
        if self.notch_frequency is None:
            return 0.0
        return 2.0 * self.notch_pole_damping * self.notch_frequency

    @property
    def effective_tracking_time_constant(self) -> float:
        """Tt used by back-calculation [s]: the field, or ``max(kp/ki, 10 T)`` when it is 0.

        ``inf`` when ``ki == 0`` with the automatic choice (nothing to wind up).
        """
        if self.tracking_time_constant > 0.0:
            return self.tracking_time_constant
        if self.ki == 0.0:
            return math.inf
        return max(self.kp / self.ki, _MIN_AUTO_TRACKING_SAMPLES * self.dt)

    def notch_coefficients(self) -> tuple[FloatArray, FloatArray]:
        """Discrete notch ``(b, a)``, 3 coefficients each in powers of z⁻¹, ``a[0] = 1``."""
        if self.notch_frequency is None:
            return _IDENTITY_BIQUAD[0].copy(), _IDENTITY_BIQUAD[1].copy()
        wn = self.notch_frequency
        b = [1.0, 2.0 * self.notch_zero_damping * wn, wn * wn]
        a = [1.0, 2.0 * self.notch_pole_damping * wn, wn * wn]
        return self._bilinear(b, a, wn)

    def lowpass_coefficients(self) -> tuple[FloatArray, FloatArray]:
        """Discrete low-pass ``(b, a)``, 3 coefficients each in powers of z⁻¹, ``a[0] = 1``."""
        if self.lowpass_frequency is None:
            return _IDENTITY_BIQUAD[0].copy(), _IDENTITY_BIQUAD[1].copy()
        wf = self.lowpass_frequency
        b = [0.0, 0.0, wf * wf]
        a = [1.0, 2.0 * self.lowpass_damping * wf, wf * wf]
        return self._bilinear(b, a, wf)

    def _bilinear(
        self, b: list[float], a: list[float], omega0: float
    ) -> tuple[FloatArray, FloatArray]:
        c = _prewarp_constant(omega0, self.dt, prewarp=self.prewarp)
        # scipy's bilinear maps s <- 2 fs (z - 1)/(z + 1); fs = c/2 gives the pre-warped map.
        bz, az = scipy.signal.bilinear(b, a, fs=0.5 * c)
        bz = np.asarray(bz, dtype=float)
        az = np.asarray(az, dtype=float)
        return bz / az[0], az / az[0]

    def sos(self) -> FloatArray:
        """Return the fixed part F as sections ``[b0, b1, b2, 1, a1, a2]``, shape (2, 6).

        Row 0 is the notch, row 1 the low-pass (an identity row for a disabled filter); the
        format of :func:`scipy.signal.sosfilt`.
        """
        rows = []
        for b, a in (self.notch_coefficients(), self.lowpass_coefficients()):
            rows.append(np.concatenate([b, a]))
        return np.array(rows)

    @property
    def fixed_feedthrough(self) -> float:
        """Direct feedthrough ``F(z → ∞) = b0_notch · b0_lowpass`` of the discrete fixed part."""
        return float(self.notch_coefficients()[0][0] * self.lowpass_coefficients()[0][0])

    # ------------------------------------------------------------ responses
    def _points(self, omega: ArrayLike) -> FloatArray:
        w = np.atleast_1d(np.asarray(omega, dtype=float))
        if w.ndim != 1 or not np.all(np.isfinite(w)):
            msg = f"Frequencies omega must be a finite 1-D array in rad/s, got shape {w.shape}."
            raise ControlError(msg)
        return w

    def integrator_response(self, omega: ArrayLike, *, discrete: bool = True) -> ComplexArray:
        """Return the integrator I(ω) with ``C = (kp + ki I) F``, shape (k,) [s].

        Discrete (Tustin): ``T/2 (z + 1)/(z − 1)`` at ``z = e^{jωT}``, i.e. ``T / (2j tan(ωT/2))``;
        continuous: ``1/(jω)``. Infinite at ω = 0.
        """
        w = self._points(omega)
        with np.errstate(divide="ignore", invalid="ignore"):
            if discrete:
                z = np.exp(1j * w * self.dt)
                return 0.5 * self.dt * (z + 1.0) / (z - 1.0)
            return 1.0 / (1j * w)

    def pi_response(self, omega: ArrayLike, *, discrete: bool = True) -> ComplexArray:
        """Return the PI part ``kp + ki I(ω)``, shape (k,) (eq. 33)."""
        integ = self.integrator_response(omega, discrete=discrete)
        if self.ki == 0.0:
            return np.full(integ.shape, complex(self.kp))
        return self.kp + self.ki * integ

    def notch_response(self, omega: ArrayLike, *, discrete: bool = True) -> ComplexArray:
        """Return the notch N(ω), shape (k,) (1 when disabled)."""
        w = self._points(omega)
        if self.notch_frequency is None:
            return np.ones(w.shape, dtype=complex)
        if discrete:
            return _biquad_response(*self.notch_coefficients(), w, self.dt)
        wn = self.notch_frequency
        s = 1j * w
        return (s * s + 2.0 * self.notch_zero_damping * wn * s + wn * wn) / (
            s * s + 2.0 * self.notch_pole_damping * wn * s + wn * wn
        )

    def lowpass_response(self, omega: ArrayLike, *, discrete: bool = True) -> ComplexArray:
        """Return the low-pass L(ω), shape (k,) (1 when disabled)."""
        w = self._points(omega)
        if self.lowpass_frequency is None:
            return np.ones(w.shape, dtype=complex)
        if discrete:
            return _biquad_response(*self.lowpass_coefficients(), w, self.dt)
        wf = self.lowpass_frequency
        s = 1j * w
        return wf * wf / (s * s + 2.0 * self.lowpass_damping * wf * s + wf * wf)

    def fixed_response(self, omega: ArrayLike, *, discrete: bool = True) -> ComplexArray:
        """Return the fixed part ``F(ω) = N(ω) L(ω)``, shape (k,)."""
        return self.notch_response(omega, discrete=discrete) * self.lowpass_response(
            omega, discrete=discrete
        )

    def frequency_response(self, omega: ArrayLike, *, discrete: bool = True) -> ComplexArray:
        """Return the controller ``C(ω) = (kp + ki I(ω)) F(ω)`` (eq. 47), shape (k,).

        Unit N m/(rad/s).

        Parameters
        ----------
        omega : array_like
            Angular frequencies [rad/s], shape (k,).
        discrete : bool
            ``C(e^{jωT})`` of the implementation (default) or the continuous design ``C(jω)``.
        """
        return self.pi_response(omega, discrete=discrete) * self.fixed_response(
            omega, discrete=discrete
        )

    # ------------------------------------------------------ models of the loop
    def discrete_transfer_function(self) -> tuple[FloatArray, FloatArray]:
        """``C(z)`` as ``(num, den)`` in descending powers of z (scipy ``dlti`` convention).

        ``num`` and ``den`` have length 4 + 2 (PI order 1, two biquads); the PI factor is
        ``((kp + ki T/2) z + (ki T/2 − kp)) / (z − 1)``.
        """
        h = 0.5 * self.ki * self.dt
        num = np.array([self.kp + h, h - self.kp])
        den = np.array([1.0, -1.0])
        for b, a in (self.notch_coefficients(), self.lowpass_coefficients()):
            num = np.polymul(num, b)
            den = np.polymul(den, a)
        return num, den

    def continuous_transfer_function(self) -> tuple[FloatArray, FloatArray]:
        """``C(s)`` of eq. (47) as ``(num, den)`` in descending powers of s."""
        num = np.array([self.kp, self.ki])
        den = np.array([1.0, 0.0])
        if self.notch_frequency is not None:
            wn = self.notch_frequency
            num = np.polymul(num, [1.0, 2.0 * self.notch_zero_damping * wn, wn * wn])
            den = np.polymul(den, [1.0, 2.0 * self.notch_pole_damping * wn, wn * wn])
        if self.lowpass_frequency is not None:
            wf = self.lowpass_frequency
            num = np.polymul(num, [wf * wf])
            den = np.polymul(den, [1.0, 2.0 * self.lowpass_damping * wf, wf * wf])
        return num, den

    def discrete_state_space(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Minimal state space of the linear (unclamped) discrete controller, e → u.

        Returns
        -------
        tuple of ndarray
            ``(A, B, C, D)`` of shapes (5, 5), (5, 1), (1, 5), (1, 1); states
            ``[q, s1_notch, s2_notch, s1_lowpass, s2_lowpass]`` with
            ``q[k] = i[k−1] + ki T/2 e[k−1]`` (so ``p = q + (kp + ki T/2) e``,
            ``q⁺ = q + ki T e``) and the DF-II-transposed biquad states of
            :class:`VelocityController`. With ``ki = 0`` the integrator state is left out (it
            would be an unreachable mode at z = 1): 4 states.
        """
        h = 0.5 * self.ki * self.dt
        if self.ki == 0.0:
            a, b, c = np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0))
        else:
            a, b, c = np.array([[1.0]]), np.array([[self.ki * self.dt]]), np.array([[1.0]])
        d = np.array([[self.kp + h]])
        for bq, aq in (self.notch_coefficients(), self.lowpass_coefficients()):
            a2 = np.array([[-aq[1], 1.0], [-aq[2], 0.0]])
            b2 = np.array([[bq[1] - aq[1] * bq[0]], [bq[2] - aq[2] * bq[0]]])
            c2 = np.array([[1.0, 0.0]])
            d2 = np.array([[bq[0]]])
            a, b, c, d = _series(a, b, c, d, a2, b2, c2, d2)
        return a, b, c, d

    def tracking_loop_spectral_radius(self) -> float:
        """Largest |root| of the back-calculation loop ``z − 1 + (T/Tt) F(z) = 0`` while clamped.

        With the output clamped, ``i⁺ = i + (T/Tt)(u_clamp − F i)`` (the error acts as an input),
        whose characteristic polynomial is ``(z − 1) den_F(z) + (T/Tt) num_F(z)``.
        """
        tt = self.effective_tracking_time_constant
        if math.isinf(tt):
            return 1.0
        num = np.array([1.0])
        den = np.array([1.0])
        for b, a in (self.notch_coefficients(), self.lowpass_coefficients()):
            num = np.polymul(num, b)
            den = np.polymul(den, a)
        feedback = (self.dt / tt) * np.concatenate([[0.0], num])
        poly = np.polyadd(np.polymul([1.0, -1.0], den), feedback)
        return float(np.max(np.abs(np.roots(poly))))


def _biquad_response(b: FloatArray, a: FloatArray, w: FloatArray, dt: float) -> ComplexArray:
    zi = np.exp(-1j * w * dt)
    return (b[0] + zi * (b[1] + zi * b[2])) / (a[0] + zi * (a[1] + zi * a[2]))


def _series(
    a1: FloatArray,
    b1: FloatArray,
    c1: FloatArray,
    d1: FloatArray,
    a2: FloatArray,
    b2: FloatArray,
    c2: FloatArray,
    d2: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """State space of system 2 after system 1 (states stacked [x1; x2])."""
    n1, n2 = a1.shape[0], a2.shape[0]
    a = np.zeros((n1 + n2, n1 + n2))
    a[:n1, :n1] = a1
    a[n1:, :n1] = b2 @ c1
    a[n1:, n1:] = a2
    b = np.vstack([b1, b2 @ d1])
    c = np.hstack([d2 @ c1, c2])
    return a, b, c, d2 @ d1


def check_design_change(current: ControllerDesign, proposed: ControllerDesign) -> None:
    """Raise :class:`ControlError` if ``proposed`` cannot replace ``current`` in a running loop.

    Only the sample time is structural (the loop rate); gains, filters, clamps and anti-windup may
    change live (:meth:`VelocityController.set_design`).
    """
    if not isinstance(proposed, ControllerDesign):
        msg = f"Proposed design must be a ControllerDesign, got {type(proposed).__name__!r}."
        raise ControlError(msg)
    if proposed.dt != current.dt:
        msg = (
            f"Controller sample time dt cannot change in a running loop: {current.dt!r} s "
            f"-> {proposed.dt!r} s."
        )
        raise ControlError(msg)


class VelocityController:
    r"""The discrete controller of eq. (47) with clamp, anti-windup, bumpless gains and hold.

    Parameters
    ----------
    design : ControllerDesign
        Gains, filters, clamps and anti-windup; the sample time is fixed for the object's life.

    Notes
    -----
    One call of :meth:`update` per sample: see the module docstring for the realisation.

    Bumpless gain change (:meth:`set_gains` / :meth:`set_design` with ``bumpless=True``): at the
    change, ``i ← i − (kp_new − kp_old) e[k−1]``. Compared with continuing with the old gains from
    the same state, the command at the next sample then differs by exactly

    .. math:: Δr[k] = f_0 (Δk_p (e[k] − e[k−1]) + Δk_i \tfrac{T}{2} (e[k] + e[k−1])),

    ``f0 = b0_notch b0_lowpass`` (:attr:`ControllerDesign.fixed_feedthrough`), because only the
    filter input at sample k differs and F passes it through with gain f0. The clamp is
    1-Lipschitz, so ``|Δu[k]| ≤ |Δr[k]|`` with "none" and "back_calculation" (with
    "conditional_integration" the freeze decision may differ: add
    ``f0 ki_new T/2 |e[k] + e[k−1]|``).
    Without the correction the jump would contain ``f0 Δkp e[k]`` — large whenever the error is.

    Hold (:meth:`hold`, for a watchdog): :meth:`update` returns 0 and changes no state;
    :meth:`release` resumes from the frozen state, so the held interval is simply cut out of the
    controller's time line.
    """

    __slots__ = (
        "_aw_gain",
        "_aw_mode",
        "_design",
        "_e_prev",
        "_held",
        "_i",
        "_ki_half_dt",
        "_kp",
        "_la1",
        "_la2",
        "_lb0",
        "_lb1",
        "_lb2",
        "_ls1",
        "_ls2",
        "_na1",
        "_na2",
        "_nb0",
        "_nb1",
        "_nb2",
        "_ns1",
        "_ns2",
        "_p_prev",
        "_r",
        "_u",
        "_u_max",
        "_u_min",
    )

    def __init__(self, design: ControllerDesign) -> None:
        if not isinstance(design, ControllerDesign):
            msg = f"VelocityController needs a ControllerDesign, got {type(design).__name__!r}."
            raise ControlError(msg)
        self._held = False
        self._load(design)
        self.reset()

    # -------------------------------------------------------------- settings
    def _load(self, design: ControllerDesign) -> None:
        self._design = design
        self._kp = design.kp
        self._ki_half_dt = 0.5 * design.ki * design.dt
        (nb, na), (lb, la) = design.notch_coefficients(), design.lowpass_coefficients()
        self._nb0, self._nb1, self._nb2 = (float(v) for v in nb)
        self._na1, self._na2 = float(na[1]), float(na[2])
        self._lb0, self._lb1, self._lb2 = (float(v) for v in lb)
        self._la1, self._la2 = float(la[1]), float(la[2])
        self._u_min = design.u_clamp_min
        self._u_max = design.u_clamp_max
        self._aw_mode = _AW_CODES[design.antiwindup_strategy]
        tt = design.effective_tracking_time_constant
        self._aw_gain = 0.0 if (design.ki == 0.0 or math.isinf(tt)) else design.dt / tt

    @property
    def design(self) -> ControllerDesign:
        """The current design."""
        return self._design

    def set_gains(self, kp: float, ki: float, *, bumpless: bool = True) -> None:
        """Change the PI gains (validated, bumpless by default; see the class notes)."""
        self.set_design(self._design.with_gains(kp, ki), bumpless=bumpless)

    def set_design(self, design: ControllerDesign, *, bumpless: bool = True) -> None:
        """Replace the design in a running loop (same ``dt``).

        Gains: the integral term is corrected for a bumpless ``kp`` change (see class notes).
        Filters: if their coefficients change, their states are re-initialised to the steady
        state of the new filters for the last filter input (no stale-state transient).
        Clamps and anti-windup: take effect at the next sample.
        """
        check_design_change(self._design, design)
        old = self._design
        if bumpless and design.kp != old.kp:
            self._i -= (design.kp - old.kp) * self._e_prev
        filters_changed = not np.array_equal(old.sos(), design.sos())
        self._load(design)
        if filters_changed:
            self._steady_filters(self._p_prev)

    # ----------------------------------------------------------------- state
    def reset(self, *, output: float = 0.0) -> None:
        """Reset to the steady state that commands ``output`` [N m] with zero error.

        The integral term is set to ``output``, the previous error to 0 and the filter states to
        their steady state for the constant input ``output`` (the DC gain of F is 1). Does not
        change :attr:`held`.
        """
        if not _is_real(output) or not math.isfinite(output):
            msg = f"Reset output must be a finite number in N m, got {output!r}."
            raise ControlError(msg)
        output = float(output)
        self._i = output
        self._e_prev = 0.0
        self._p_prev = output
        self._steady_filters(output)
        self._r = output
        self._u = min(max(output, self._u_min), self._u_max)

    def _steady_filters(self, x: float) -> None:
        # DF-II transposed in steady state for constant input x with unit DC gain (y = x):
        # s2 = (b2 - a2) x, s1 = (b1 - a1) x + s2.
        self._ns2 = (self._nb2 - self._na2) * x
        self._ns1 = (self._nb1 - self._na1) * x + self._ns2
        self._ls2 = (self._lb2 - self._la2) * x
        self._ls1 = (self._lb1 - self._la1) * x + self._ls2

    def hold(self) -> None:
        """Command zero and freeze every state (watchdog); :meth:`release` resumes."""
        self._held = True

    def release(self) -> None:
        """Resume from the state frozen by :meth:`hold`."""
        self._held = False

    @property
    def held(self) -> bool:
        """True while held."""
        return self._held

    @property
    def integral_term(self) -> float:
        """Integral term i [N m] (its value at the last sample, anti-windup applied)."""
        return self._i

    @property
    def last_output(self) -> float:
        """Clamped command u of the last sample [N m]."""
        return self._u

    @property
    def last_unsaturated_output(self) -> float:
        """Filter output r (before the clamp) of the last sample [N m]."""
        return self._r

    @property
    def saturated(self) -> bool:
        """True if the clamp was active at the last sample."""
        return self._u != self._r

    # ---------------------------------------------------------------- update
    def update(self, error: float) -> float:
        """One sample: torque command u[k] [N m] from the velocity error e[k] [rad/s].

        Returns 0.0 (and changes nothing) while held. Raises :class:`ControlError` for a
        non-finite error (the state is left unchanged).
        """
        if self._held:
            return 0.0
        e = error
        if e - e != 0.0:  # NaN or inf
            msg = f"Velocity error must be finite, got {error!r}."
            raise ControlError(msg)
        i = self._i
        di = self._ki_half_dt * (e + self._e_prev)  # Tustin increment of the integral term
        p = self._kp * e + i + di
        nb0 = self._nb0
        y1 = nb0 * p + self._ns1  # notch output
        lb0 = self._lb0
        r = lb0 * y1 + self._ls1  # low-pass output = unclamped command
        u_max = self._u_max
        u_min = self._u_min
        if r > u_max or r < u_min:
            u = u_max if r > u_max else u_min
            mode = self._aw_mode
            if mode == _AW_CONDITIONAL and (r - u) * e > 0.0:
                # Freeze: take this sample's increment back out of the filter input.
                p -= di
                y1 = nb0 * p + self._ns1
                r = lb0 * y1 + self._ls1
                u = u_max if r > u_max else max(r, u_min)
                i_next = i
            elif mode == _AW_BACK:
                i_next = i + di + self._aw_gain * (u - r)
            else:
                i_next = i + di
        else:
            u = r
            i_next = i + di
        self._ns1 = self._nb1 * p - self._na1 * y1 + self._ns2
        self._ns2 = self._nb2 * p - self._na2 * y1
        self._ls1 = self._lb1 * y1 - self._la1 * r + self._ls2
        self._ls2 = self._lb2 * y1 - self._la2 * r
        self._i = i_next
        self._e_prev = e
        self._p_prev = p
        self._r = r
        self._u = u
        return u

    def compute(self, reference: float, measurement: float) -> float:
        """:meth:`update` with ``e = reference − measurement`` [rad/s]."""
        return self.update(reference - measurement)

    def run(self, errors: ArrayLike) -> FloatArray:
        """Apply :meth:`update` to a sequence of errors, shape (N,) → commands (N,) [N m]."""
        e = np.asarray(errors, dtype=float)
        if e.ndim != 1:
            msg = f"Error sequence must be 1-D, got shape {e.shape}."
            raise ControlError(msg)
        update = self.update
        return np.array([update(v) for v in e.tolist()], dtype=float)
