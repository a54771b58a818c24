"""`amr-hil identify`: fit the emulator's motor model to the real wheels, write a TOML overlay.

With the wheels off the ground, each wheel in turn is driven through the designed sequence of
LM629 velocity commands (``amr_hil.identify.design_sequence``) at the loop rate; every cycle
records the wheel's real position (RDRP, in the CYCLE reply) and the chip's integration sum
(RDSUM, DS p24: the integral term, the effort that holds a speed against back-EMF and friction).
The board is then stopped and the emulator's own motor model is fitted to each wheel's
recording (``amr_hil.motor_fit``): mechanical time constant, speed per unit of effort and dead
band, each with a standard error; the closed-loop figures of the LM629's velocity loop are
printed from the measured speeds. The overlay sets ``[motor]`` (what the host believes) and the
same values in ``[emulator.plant]`` (what an emulator twin of this robot is).

Exit status: 0 fitted (overlay written if ``--out``); 1 the fit did not converge or its errors
are too large (nothing written); 2 a user error, or a wheel that did not move; 3 link lost; 4
board fault; 130 / 143 / 129 a signal. The wheels are stopped on every exit.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from amr_hil.cli import config_from_args
from amr_hil.commands.boards import (
    DRIVE_FAILURES,
    Interrupted,
    add_board_arguments,
    failed_drive,
    open_board,
)
from amr_hil.commands.overlay import emit_overlay
from amr_hil.config import Config
from amr_hil.errors import AmrHilError
from amr_hil.identify import (
    Segment,
    StepFigures,
    design_sequence,
    speeds_of,
    step_figures,
    toml_text,
)
from amr_hil.log import RunLogWriter, topics
from amr_hil.motor_fit import (
    GROUP_NAMES,
    AxisRecord,
    ChipSetup,
    MotorFit,
    MotorGroups,
    UnmappableFit,
    fit_motor,
    groups_of,
    motor_with,
)
from amr_hil.odometry import counts_delta
from amr_hil.safety import SignalStop, StopRequest
from amr_hil.settings import MOTOR_KEYS, board_settings, wheel_units
from amr_hil_drivers.clock import Clock
from amr_hil_drivers.lm629 import Command, decode_reply
from amr_hil_drivers.units import Side

MOVED_FRACTION = 0.2
"""A wheel that ran less than this fraction of its first step's commanded travel has not moved."""
MAX_RELATIVE_ERROR = 0.05
"""A time constant or speed gain whose standard error exceeds 5 % of it is not determined."""
MAX_DEAD_BAND_ERROR = 0.005
"""Nor a dead band whose standard error exceeds 0.5 % of full duty."""
FITTED_KEYS = ("torque_constant", "back_emf_constant", "load_inertia", "coulomb_friction")
"""The motor keys the fit changes (``motor_fit.motor_with``); the others are kept."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_board_arguments(parser)
    parser.add_argument(
        "--axis", choices=("left", "right", "both"), default="both",
        help="which wheel to identify (default both, one after the other)",
    )  # fmt: skip
    parser.add_argument("--out", type=Path, metavar="FILE.toml", help="write the TOML overlay")
    parser.add_argument("--log", type=Path, metavar="FILE.mcap", help="log every cycle to MCAP")
    parser.add_argument(
        "--yes", action="store_true", help="do not wait for Enter (the wheels are off the ground)"
    )


class IdentifyError(AmrHilError):
    """A wheel that did not move, or a fit that cannot be mapped back onto the config."""


@dataclass(frozen=True)
class WheelRecording:
    side: Side
    axis: int
    record: AxisRecord
    commanded_mps: tuple[float, ...]
    measured_mps: tuple[float, ...]


class _Sequence:
    """Named so the log's ``path`` metadata says what was driven."""

    def __init__(self, segments: tuple[Segment, ...], rate_hz: float) -> None:
        self.segments = segments
        self.rate_hz = rate_hz

    def to_dict(self) -> dict[str, Any]:
        return {
            "source": "amr-hil identify",
            "rate_hz": self.rate_hz,
            "segments": [
                {"kind": s.kind, "start": s.start, "cycles": len(s.speeds_mps)}
                for s in self.segments
            ],
        }


def _confirm(args: argparse.Namespace) -> None:
    print(
        "identify: the wheels must be OFF THE GROUND: each is driven alone up to "
        "limits.wheel_speed_max, both ways.",
        flush=True,
    )
    if args.yes or args.lockstep:
        return
    if not sys.stdin.isatty():
        raise AmrHilError("stdin is not a terminal: lift the wheels, then pass --yes")
    input("Lift the wheels off the ground, then press Enter (Ctrl-C to abort) ")


def record_wheel(
    board: Any, clock: Clock, config: Config, side: Side, segments: tuple[Segment, ...],
    request: StopRequest, log: RunLogWriter | None, t_offset_s: float,
) -> WheelRecording:
    """Drive ``side`` through ``segments`` (the other wheel at 0), one CYCLE and one RDSUM a
    cycle; raise IdentifyError if the wheel did not move in its first step."""
    units = wheel_units(config, side)
    wheels = config.wheels
    axis = wheels.left_axis if side == "left" else wheels.right_axis
    sign = wheels.left_sign if side == "left" else wheels.right_sign
    period_s = 1.0 / config.loop.rate_hz
    sample_us = 2048.0 / config.lm629.clock_hz * 1e6
    board.configure()
    first = board.read_encoders()
    first_sample = math.floor((first.board_time_us + 0.5) / sample_us)
    speeds = speeds_of(segments)
    samples: list[int] = []
    words: list[int] = []
    counts: list[int] = []
    sums: list[int] = []
    start_counts = first.left_counts if side == "left" else first.right_counts
    check_at = segments[1].start + len(segments[1].speeds_mps)
    deadline = clock.now_s()
    for k, v in enumerate(speeds):
        if request:
            raise Interrupted
        left, right = (v, 0.0) if side == "left" else (0.0, v)
        reply = board.cycle(left, right)
        rdsum = decode_reply(Command.RDSUM, board.chip_command(axis, Command.RDSUM))
        raw = reply.left_counts if side == "left" else reply.right_counts
        # The board time is that of the request; the positions read are of the last chip
        # sample completed by then (the samples run at whole multiples of T since power-on).
        at_us = first.board_time_us + counts_delta(reply.board_time_us, first.board_time_us)
        samples.append(math.floor((at_us + 0.5) / sample_us) - first_sample)
        words.append(sign * units.velocity_word(v))
        counts.append(counts_delta(raw, start_counts))
        sums.append(rdsum)
        if log is not None:
            t_s = t_offset_s + k * period_s
            t_ns = log.time_origin_ns + round(t_s * 1e9)
            log.write(topics.WHEELS_COMMAND, t_ns, topics.wheels_command(t_s, left, right))
            encoder = topics.wheels_encoder(
                t_s, reply.left_counts, reply.right_counts, reply.board_time_us
            )
            log.write(topics.WHEELS_ENCODER, t_ns, encoder | {f"{side}_rdsum": rdsum})
        if k == check_at:
            _check_moved(side, axis, segments[1], sign * counts[-1], units.counts_per_m, period_s)
        deadline += period_s
        clock.sleep_until(deadline)
    metres = np.diff(np.asarray(counts, dtype=float)) * sign / units.counts_per_m
    measured = (*(float(m) / period_s for m in metres), 0.0)
    record = AxisRecord(
        tuple(samples), tuple(words), tuple(counts), tuple(sums), sample_us * 1e-6
    )
    return WheelRecording(side, axis, record, tuple(speeds), measured)


def _check_moved(
    side: Side, axis: int, step: Segment, moved_counts: int, counts_per_m: float, period_s: float
) -> None:
    commanded_m = sum(step.speeds_mps) * period_s
    moved_m = moved_counts / counts_per_m
    if abs(moved_m) < MOVED_FRACTION * abs(commanded_m) or moved_m * commanded_m < 0:
        raise IdentifyError(
            f"the {side} wheel (axis {axis}) did not follow: commanded "
            f"{step.speeds_mps[0]:+.3g} m/s for {len(step.speeds_mps) * period_s:g} s "
            f"({commanded_m:+.3f} m), its encoder saw {moved_counts:+d} counts "
            f"({moved_m:+.4f} m); motor off, wheel blocked, or wheels.{side}_axis / "
            f"wheels.{side}_sign wrong? (stopped)"
        )


def _format_fit(side: Side, fit: MotorFit, prior: MotorGroups) -> list[str]:
    units = {"time_constant_s": "s", "speed_per_duty_radps": "rad/s per duty",
             "dead_band_duty": "duty"}  # fmt: skip
    lines = [f"{side} wheel: rms misfit {fit.rms_residual_counts:.2f} counts "
             f"({fit.evaluations} model runs, {fit.message})"]  # fmt: skip
    for name, value, error, before in zip(
        GROUP_NAMES, fit.groups.as_tuple(), fit.standard_errors.as_tuple(), prior.as_tuple(),
        strict=True,
    ):
        lines.append(
            f"  {name:<21} {value:.5g} +/- {error:.2g} {units[name]} "
            f"({100 * error / abs(value) if value else float('inf'):.2g} %; config {before:.5g})"
        )
    return lines


def _format_steps(figures: list[StepFigures]) -> list[str]:
    def n(v: float | None, fmt: str) -> str:
        return "-" if v is None else format(v, fmt)

    lines = ["  velocity loop (measured at the loop rate; chip ramp at limits.wheel_accel_max):"]
    for f in figures:
        lines.append(
            f"    {f.from_mps:+.3f} -> {f.to_mps:+.3f} m/s: rise {n(f.rise_time_s, '.3f')} s, "
            f"overshoot {n(None if f.overshoot is None else 100 * f.overshoot, '.1f')} %, "
            f"settling {n(f.settling_time_s, '.3f')} s, steady error "
            f"{n(f.steady_error_mps, '+.4f')} m/s"
        )
    return lines


NOTE = (
    "note: the data cannot separate viscous friction from back-EMF damping, Kt from Vs / R, nor "
    "the rotor's inertia from the load's: the overlay keeps motor.armature_resistance, "
    "armature_inductance, supply_voltage, viscous_friction and rotor_inertia as configured "
    "(measure R and L by hand), sets Kt = Ke, and puts the rest of the inertia in load_inertia. "
    "Off the ground the load is the wheel alone: add the robot's share, m r^2 / (2 N^2), to "
    "motor.load_inertia by hand (the emulator does not model lifted wheels)."
)


def fitted_overlay(config: Config, groups: MotorGroups) -> dict[str, dict[str, Any]]:
    """``[motor]`` and ``[emulator.plant]`` tables with the motor that has ``groups``."""
    motor = motor_with(groups, _host_motor(config))
    table = {key: float(getattr(motor, key)) for key in FITTED_KEYS}
    return {"motor": table, "emulator.plant": dict(table)}


def main(args: argparse.Namespace) -> int:
    config = config_from_args(args)
    # identify drives the chips itself, not through the path controller: they ramp at
    # limits.wheel_accel_max, as the sequence is designed (the lookahead mode's accel_headroom
    # is the controller's, docs/control.md), so the board is set up as in scale mode.
    config = dataclasses.replace(config, limits=dataclasses.replace(config.limits, mode="scale"))
    sides: tuple[Side, ...] = ("left", "right") if args.axis == "both" else (args.axis,)
    segments = design_sequence(config.limits.wheel_speed_max, config.loop.rate_hz)
    _confirm(args)
    request = StopRequest()
    recordings: list[WheelRecording] = []
    side: Side = sides[0]
    log: RunLogWriter | None = None
    with SignalStop(request), open_board(args, config) as (board, target):
        info = board.ping()
        print(f"board: {target.description} ({'simulator' if info.simulator else 'hardware'})",
              flush=True)  # fmt: skip
        if args.log is not None:
            log = RunLogWriter(
                args.log, config=config, path=_Sequence(segments, config.loop.rate_hz),
                versions={"command": "identify", "board": target.description,
                          "started_utc": datetime.now(UTC).isoformat()},
                threaded=target.realtime,
            )  # fmt: skip
            log.set_time_origin(time.time_ns())  # log times: Unix, this wall time + run time
        try:
            for i, side in enumerate(sides):
                seconds = len(speeds_of(segments)) / config.loop.rate_hz
                print(f"{side} wheel: {seconds:.1f} s of velocity commands", flush=True)
                recordings.append(record_wheel(
                    board, target.clock, config, side, segments, request, log,
                    i * len(speeds_of(segments)) / config.loop.rate_hz,
                ))  # fmt: skip
                board.stop_smoothly()
        except DRIVE_FAILURES as err:
            return failed_drive("identify", err, board, request, f"{side} wheel")
        finally:
            if log is not None:
                log.close()
        board.motor_off()
    return _fit_and_report(args, config, recordings)


def judge_fit(side: Side, fit: MotorFit) -> str | None:
    """Why this fit must not be written (did not converge, errors too large), or None."""
    tau_err, gain_err, _ = fit.relative_errors()
    if not fit.converged:
        return f"{side} wheel: the fit did not converge ({fit.message})"
    if not all(np.isfinite(fit.standard_errors.as_tuple())) or max(tau_err, gain_err) > (
        MAX_RELATIVE_ERROR
    ):
        return (
            f"{side} wheel: standard errors too large (time constant {100 * tau_err:.2g} %, "
            f"gain {100 * gain_err:.2g} %; at most {100 * MAX_RELATIVE_ERROR:g} %)"
        )
    if fit.standard_errors.dead_band_duty > MAX_DEAD_BAND_ERROR:
        return (
            f"{side} wheel: dead band not determined (+/- "
            f"{fit.standard_errors.dead_band_duty:.3g} duty, at most {MAX_DEAD_BAND_ERROR:g})"
        )
    return None


def _fit_and_report(
    args: argparse.Namespace, config: Config, recordings: list[WheelRecording]
) -> int:
    settings = board_settings(config)
    start = _host_motor(config)
    prior = groups_of(start)
    fits: list[MotorFit] = []
    failed: list[str] = []
    for rec in recordings:
        units = wheel_units(config, rec.side)
        setup = ChipSetup(
            settings.filter, settings.position_error_limit,
            units.acceleration_word(settings.wheel_accel_max_mps2), config.encoder.lines,
        )  # fmt: skip
        print(f"{rec.side} wheel: fitting the motor model ...", flush=True)
        fit = fit_motor([rec.record], setup, start)
        fits.append(fit)
        print("\n".join(_format_fit(rec.side, fit, prior)))
        segments = design_sequence(config.limits.wheel_speed_max, config.loop.rate_hz)
        figures = step_figures(rec.measured_mps, rec.commanded_mps, config.loop.rate_hz, segments)
        print("\n".join(_format_steps(figures)))
        problem = judge_fit(rec.side, fit)
        if problem is not None:
            failed.append(problem)
    print(NOTE)
    if failed:
        for line in failed:
            print(f"amr-hil identify: {line}; nothing written", file=sys.stderr)
        return 1
    mean = MotorGroups(*(float(np.mean(v)) for v in zip(*(f.groups.as_tuple() for f in fits),
                                                         strict=True)))  # fmt: skip
    try:
        overlay = fitted_overlay(config, mean)
    except UnmappableFit as err:
        raise IdentifyError(f"the fit cannot be written as a config: {err}") from None
    if len(fits) == 2:
        print("overlay: the mean of both wheels (the config has one motor)")
    text = toml_text(overlay, header=(
        f"amr-hil identify, {datetime.now(UTC).isoformat(timespec='seconds')}: fitted "
        + ", ".join(f"{n} = {v:.5g}" for n, v in zip(GROUP_NAMES, mean.as_tuple(), strict=True)),
        "Use with --config (merge into your config file); [emulator.plant] makes an emulator "
        "this robot's twin.",
    ))  # fmt: skip
    emit_overlay(text, args.out)
    return 0


def _host_motor(config: Config) -> Any:
    """The host's ``[motor]`` as the emulator's MotorParams (the fit starts from it)."""
    from amr_hil_firmware_sim.settings import MotorParams

    return MotorParams(**{key: getattr(config.motor, key) for key in MOTOR_KEYS})


__all__ = ["add_arguments", "judge_fit", "main"]
