"""One drive axis: H-bridge, brushed DC motor, gear head and x4 incremental encoder.

Model (all SI units, motor shaft side)::

    L di/dt = V - R i - Ke w             V = duty * supply_voltage (averaged sign/magnitude PWM)
    J dw/dt = Kt i - b w - tau_c sgn(w) + tau_ext
    dth/dt  = w                          J = rotor_inertia + load_inertia

``tau_c`` is the resisting (Coulomb-like) torque: the motor's ``coulomb_friction`` plus a settable
``load_torque_nm`` (a brake or rolling resistance on the wheel, referred to the motor shaft).
``tau_ext`` is a signed external torque (a slope, a push); both are held over one step.

The linear part is discretised exactly for zero-order-hold inputs (matrix exponential of the
augmented system, computed once per step size with ``scipy.linalg.expm``), so splitting a step
into shorter ones with the same held inputs gives the same state to rounding error. The resisting
torque switches the flow: a stopped shaft stays stopped while ``|Kt i + tau_ext| <= tau_c``, its
current then following ``L di/dt = V - R i``; a turning shaft that reaches zero speed stops there
(no chattering through zero) and sticks or reverses. Each switching instant within a step is
located (breakaway in closed form, stop by root finding on the exact flow) and the step goes on
from it, so stick/slip too is independent of the step size.

The PWM itself is averaged (no ripple); the LMD18200-type bridge is ideal (no dead time, no
current limit). The encoder counts every quadrature edge: ``counts = floor(th * 4 lines / 2 pi)``,
index mark at ``counts % (4 lines) == 0``.

Use::

    axis = Dme60Axis(settings.motor, settings.encoder_lines, dt_s=settings.sample_period_s)
    counts = axis.step(duty)          # one sample period at the held duty in [-1, 1]
    axis.counts, axis.angle_rad, axis.speed_radps, axis.current_a, axis.wheel_angle_rad
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm
from scipy.optimize import brentq

from amr_hil_firmware_sim.settings import MotorParams

TWO_PI = 2.0 * math.pi
_MAX_SWITCHES = 8  # stick/slip switchings located within one step


@dataclass(frozen=True)
class DiscreteMotor:
    """Exact ZOH discretisation of the linear motor for one step ``dt_s``.

    ``ad`` (3x3, state ``[i, w, th]``) and ``bd`` (3x2, inputs ``[V, tau]``) give
    ``x+ = ad x + bd u``; ``stuck_a``, ``stuck_b`` give the current of a stopped shaft,
    ``i+ = stuck_a i + stuck_b V``.
    """

    dt_s: float
    ad: tuple[tuple[float, float, float], ...]
    bd: tuple[tuple[float, float], ...]
    stuck_a: float
    stuck_b: float
    continuous: np.ndarray  # the 5x5 augmented matrix; expm(continuous * t) for part of a step

    @classmethod
    def build(cls, motor: MotorParams, dt_s: float) -> DiscreteMotor:
        """The discretisation of ``motor`` for ``dt_s``, computed once per (motor, step): every
        world of a test run or a sweep with the same motor shares it (it is immutable)."""
        return _discretise(motor, dt_s)


@functools.lru_cache(maxsize=64)
def _discretise(motor: MotorParams, dt_s: float) -> DiscreteMotor:
    r, ind = motor.armature_resistance, motor.armature_inductance
    j = motor.rotor_inertia + motor.load_inertia
    m = np.zeros((5, 5))
    m[0, 0] = -r / ind
    m[0, 1] = -motor.back_emf_constant / ind
    m[1, 0] = motor.torque_constant / j
    m[1, 1] = -motor.viscous_friction / j
    m[2, 1] = 1.0
    m[0, 3] = 1.0 / ind
    m[1, 4] = 1.0 / j
    e = expm(m * dt_s)
    ad = tuple(tuple(float(e[row, col]) for col in range(3)) for row in range(3))
    bd = tuple(tuple(float(e[row, col]) for col in (3, 4)) for row in range(3))
    stuck_a = math.exp(-r * dt_s / ind)
    m.setflags(write=False)  # shared by every axis built from the cache
    return DiscreteMotor(dt_s, ad, bd, stuck_a, (1.0 - stuck_a) / r, m)


class Dme60Axis:
    """A DME60-class servo behind an H-bridge, with gear head and x4 encoder; see module doc.

    ``step(duty)`` advances one ``dt_s`` and returns the raw encoder count (unbounded int; the
    LM629 keeps its own 32-bit counter). ``load_torque_nm`` and ``external_torque_nm`` may be
    changed between steps.
    """

    __slots__ = (
        "_a00", "_a01", "_a10", "_a11", "_a20", "_a21", "_b", "_b00", "_b01", "_b10", "_b11",
        "_b20", "_b21", "_coulomb", "_cpr_per_rad", "_dt_per_j", "_kt", "_m", "_r", "_sa", "_sb",
        "_tau_e", "_vs", "angle_rad", "counts", "counts_per_rev", "current_a", "discrete",
        "external_torque_nm", "gear_ratio", "load_torque_nm", "speed_radps", "stuck",
    )  # fmt: skip

    def __init__(
        self,
        motor: MotorParams,
        encoder_lines: int,
        dt_s: float,
        load_torque_nm: float = 0.0,
    ) -> None:
        d = DiscreteMotor.build(motor, dt_s)
        self.discrete = d
        (self._a00, self._a01, _), (self._a10, self._a11, _), (self._a20, self._a21, _) = d.ad
        (self._b00, self._b01), (self._b10, self._b11), (self._b20, self._b21) = d.bd
        self._sa, self._sb = d.stuck_a, d.stuck_b
        self._m = d.continuous
        self._dt_per_j = dt_s / (motor.rotor_inertia + motor.load_inertia)
        self._r = motor.armature_resistance
        self._tau_e = motor.armature_inductance / motor.armature_resistance
        self._kt = motor.torque_constant
        self._b = motor.viscous_friction
        self._vs = motor.supply_voltage
        self._coulomb = motor.coulomb_friction
        self.counts_per_rev = 4 * int(encoder_lines)
        self._cpr_per_rad = self.counts_per_rev / TWO_PI
        self.gear_ratio = motor.gear_ratio
        self.load_torque_nm = load_torque_nm
        self.external_torque_nm = 0.0
        self.current_a = 0.0
        self.speed_radps = 0.0
        self.angle_rad = 0.0
        self.stuck = True
        self.counts = 0

    @property
    def wheel_angle_rad(self) -> float:
        """Gear-head output angle (the wheel), same sign as the motor shaft."""
        return self.angle_rad / self.gear_ratio

    def step(self, duty: float) -> int:
        """Advance one step at the held bridge duty in [-1, 1]; return the encoder count."""
        if duty > 1.0:
            duty = 1.0
        elif duty < -1.0:
            duty = -1.0
        v = duty * self._vs
        i = self.current_a
        w = self.speed_radps
        ext = self.external_torque_nm
        resist = self._coulomb + self.load_torque_nm
        if resist <= 0.0:
            sgn = 0.0
        elif self.stuck:
            drive = self._kt * i + ext
            if -resist <= drive <= resist:
                i_end = self._sa * i + self._sb * v
                drive = self._kt * i_end + ext
                if -resist <= drive <= resist:
                    self.current_a = i_end
                    return self.counts
                return self._switching_step(v, 0.0)
            sgn = 1.0 if drive > 0.0 else -1.0
        else:
            sgn = 1.0 if w > 0.0 else -1.0
        tau = ext - resist * sgn
        w_new = self._a10 * i + self._a11 * w + self._b10 * v + self._b11 * tau
        i_new = self._a00 * i + self._a01 * w + self._b00 * v + self._b01 * tau
        if sgn != 0.0:
            if w_new * sgn <= 0.0:  # it reached zero speed
                return self._switching_step(v, 0.0)
            torque0 = (self._kt * i - self._b * w + tau) * sgn
            torque1 = (self._kt * i_new - self._b * w_new + tau) * sgn
            if (
                torque0 < 0.0 < torque1
                and min(w, w_new) * sgn <= 2.0 * (torque1 - torque0) * self._dt_per_j
            ):  # slowed down and sped up again, slowly enough to have touched zero on the way
                return self._switching_step(v, 0.0)
        self.current_a = i_new
        self.speed_radps = w_new
        self.stuck = False
        th = self.angle_rad + self._a20 * i + self._a21 * w + self._b20 * v + self._b21 * tau
        self.angle_rad = th
        c = math.floor(th * self._cpr_per_rad)
        self.counts = c
        return c

    def _switching_step(self, v: float, t_s: float) -> int:
        """The rest of a step from ``t_s`` in which the shaft sticks, breaks away or stops: each
        switching instant is located (breakaway in closed form, stop by root finding on the exact
        flow) and the step continues from it, so the result does not depend on the step size."""
        kt, ext = self._kt, self.external_torque_nm
        resist = self._coulomb + self.load_torque_nm
        i, w, th = self.current_a, self.speed_radps, self.angle_rad
        dt = self.discrete.dt_s
        breaking = 0.0
        for _ in range(_MAX_SWITCHES):
            rest = dt - t_s
            if rest <= 0.0:
                break
            if breaking:
                sgn, breaking = breaking, 0.0
            elif w == 0.0:
                drive = kt * i + ext
                if -resist <= drive <= resist:
                    i_end = self._held_current(i, v, rest)
                    drive = kt * i_end + ext
                    if -resist <= drive <= resist:
                        i = i_end
                        break
                    sgn = 1.0 if drive > 0.0 else -1.0
                    i_break, i_inf = (resist * sgn - ext) / kt, v / self._r
                    t_s += min(rest, self._tau_e * math.log((i - i_inf) / (i_break - i_inf)))
                    i, breaking = i_break, sgn
                    continue
                sgn = 1.0 if drive > 0.0 else -1.0
            else:
                sgn = 1.0 if w > 0.0 else -1.0
            u = (i, w, th, v, ext - resist * sgn)
            x = self._flow(u, rest)
            t_end = rest
            if x[1] * sgn > 0.0:
                t_end = self._dip_to_zero(u, x, rest, sgn)
                if t_end is None:
                    i, w, th = float(x[0]), float(x[1]), float(x[2])
                    break
            t_turn = self._turning_from(u, rest, sgn)
            if t_turn is None:  # from rest it cannot turn this way: held for the rest
                i = self._held_current(i, v, rest)
                break
            t_stop = brentq(lambda t, u=u: self._flow(u, t)[1], t_turn, t_end, xtol=1e-15 * dt)
            x = self._flow(u, t_stop)
            i, w, th = float(x[0]), 0.0, float(x[2])
            t_s += t_stop
        else:
            i = self._held_current(i, v, dt - t_s) if w == 0.0 else i
        self.current_a, self.speed_radps, self.angle_rad = i, w, th
        self.stuck = w == 0.0
        c = math.floor(th * self._cpr_per_rad)
        self.counts = c
        return c

    def _held_current(self, i: float, v: float, t_s: float) -> float:
        """Current of a held shaft after ``t_s``: ``L di/dt = V - R i``."""
        i_inf = v / self._r
        return i_inf + (i - i_inf) * math.exp(-t_s / self._tau_e)

    def _dip_to_zero(
        self, u: tuple[float, float, float, float, float], x: np.ndarray, rest: float, sgn: float
    ) -> float | None:
        """For a flow from ``u`` turning in direction ``sgn`` at both ends of ``rest`` (end state
        ``x``): the time of its slowest speed if that is zero or reversed, else None."""
        kt, b, tau = self._kt, self._b, u[4]
        if u[1] == 0.0 or (kt * u[0] - b * u[1] + tau) * sgn >= 0.0:
            return None
        if (kt * x[0] - b * x[1] + tau) * sgn <= 0.0:
            return None

        def accel(t: float) -> float:
            y = self._flow(u, t)
            return float(kt * y[0] - b * y[1] + tau)

        t_min = brentq(accel, 0.0, rest, xtol=1e-15 * self.discrete.dt_s)
        return t_min if self._flow(u, t_min)[1] * sgn <= 0.0 else None

    def _turning_from(
        self, u: tuple[float, float, float, float, float], rest: float, sgn: float
    ) -> float | None:
        """A time in (0, rest) at which the flow from ``u`` turns in direction ``sgn`` (0.0 if
        it already does), to bracket the stop of a shaft that breaks away and stops again."""
        if u[1] != 0.0:
            return 0.0
        t = rest
        for _ in range(60):
            t *= 0.5
            if self._flow(u, t)[1] * sgn > 0.0:
                return t
        return None

    def _flow(self, u: tuple[float, float, float, float, float], t_s: float) -> np.ndarray:
        """State ``[i, w, th]`` after ``t_s`` of the linear flow from ``u = (i, w, th, V, tau)``."""
        return expm(self._m * t_s)[:3] @ np.array(u)
