"""`amr-hil tune`: LM629 filter values (kp, ki, kd, il, derivative interval) for a stated
velocity-loop bandwidth and overshoot, from the motor model in the config (``[motor]``, as
``amr-hil identify`` writes it), checked on the emulated chip and motor (``amr_hil.tuning``,
docs/tuning.md).

The pole placement's damping is corrected on the emulated loop (a velocity step from 0.3 to
0.4 of ``limits.wheel_speed_max``, at once: acceleration word = velocity word) until the
measured overshoot is the stated one within 5 %; values that are no LM629 word are refused.
Prints the words and the loop's measured figures; ``--out`` writes them as ``[lm629]``.

Exit status: 0 tuned; 1 the overshoot could not be met; 2 a user error or no LM629 word.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from amr_hil.cli import config_from_args
from amr_hil.commands.overlay import emit_overlay
from amr_hil.config import Config, Lm629Config
from amr_hil.errors import AmrHilError, ConfigError
from amr_hil.identify import toml_text
from amr_hil.motor_fit import ChipSetup, groups_of, step_speeds
from amr_hil.settings import emulator_settings, wheel_units
from amr_hil.tuning import FilterWords, NotAWord, design
from amr_hil_drivers.lm629 import Filter

STEP_FROM, STEP_TO = 0.3, 0.4
"""The check's velocity step, as fractions of limits.wheel_speed_max."""
STEP_S = 0.6
SMOOTH = 4
"""The shaft speed is judged as its mean over 4 samples (1 ms at 8 MHz): the output's 8-bit
steps make it ripple from sample to sample."""
TOLERANCE = 0.05
"""The measured overshoot must be within 5 % (relative) of the stated one."""
ITERATIONS = 12


def _number(low: float, high: float, what: str) -> Any:
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if not low < value < high:
            raise argparse.ArgumentTypeError(f"must be in ({low:g}, {high:g}), got {text!r}")
        return value

    return parse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--bandwidth", type=_number(0.0, 1000.0, "a frequency in Hz"), default=8.0,
        metavar="HZ", help="velocity-loop bandwidth, -3 dB [Hz] (default 8)",
    )  # fmt: skip
    parser.add_argument(
        "--overshoot", type=_number(0.0, 100.0, "a percentage"), default=10.0,
        metavar="PERCENT", help="velocity step overshoot [%%] (default 10)",
    )  # fmt: skip
    parser.add_argument("--out", type=Path, metavar="FILE.toml", help="write [lm629] overlay")


@dataclasses.dataclass(frozen=True)
class StepCheck:
    overshoot: float
    rise_time_s: float | None
    settling_time_s: float | None


def check_step(config: Config, words: FilterWords) -> StepCheck:
    """The emulated loop's velocity step with these words (module docstring)."""
    world = emulator_settings(config)
    units = wheel_units(config)
    v_max = config.limits.wheel_speed_max
    w0, w1 = units.velocity_word(STEP_FROM * v_max), units.velocity_word(STEP_TO * v_max)
    setup = ChipSetup(
        Filter(words.derivative_interval, kp=words.kp, ki=words.ki, kd=words.kd, il=words.il),
        config.lm629.position_error_limit, abs(w1), world.encoder_lines,
    )  # fmt: skip
    t_s = world.sample_period_s
    n = round(STEP_S / t_s)
    raw = step_speeds(setup, world.motor, t_s, w0, w1, n, n)
    speeds = np.convolve(raw, np.full(SMOOTH, 1.0 / SMOOTH), mode="valid")  # 1 ms means
    per_word = 2.0 * math.pi / (4 * world.encoder_lines) / t_s / 65536.0  # rad/s per word
    before, after = w0 * per_word, w1 * per_word
    y = (speeds - before) / (after - before)
    overshoot = max(0.0, float(np.max(y)) - 1.0)
    t10 = np.flatnonzero(y >= 0.1)
    t90 = np.flatnonzero(y >= 0.9)
    rise = (t90[0] - t10[0]) * t_s if t10.size and t90.size else None
    outside = np.flatnonzero(np.abs(y - 1.0) > 0.02)
    settling = (outside[-1] + 1) * t_s if outside.size and outside[-1] < n - 1 else None
    return StepCheck(overshoot, rise, settling)


def tune(config: Config, bandwidth_hz: float, overshoot: float) -> tuple[FilterWords, StepCheck]:
    """Design, check, correct zeta (secant on the log of the overshoot); AmrHilError if the
    overshoot cannot be met."""
    groups = groups_of(_host_motor(config))
    t_s = emulator_settings(config).sample_period_s
    speed_max_radps = (
        config.limits.wheel_speed_max / config.robot.wheel_radius * config.motor.gear_ratio
    )

    def attempt(zeta: float) -> tuple[FilterWords, StepCheck]:
        words = design(groups, config.encoder.lines, t_s, bandwidth_hz, zeta, speed_max_radps)
        return words, check_step(config, words)

    zeta = 1.0
    tried: list[tuple[float, float]] = []
    best: tuple[FilterWords, StepCheck] | None = None
    for _ in range(ITERATIONS):
        words, check = attempt(zeta)
        if best is None or abs(check.overshoot - overshoot) < abs(best[1].overshoot - overshoot):
            best = (words, check)
        if abs(check.overshoot - overshoot) <= TOLERANCE * overshoot:
            return words, check
        tried.append((zeta, math.log(max(check.overshoot, 1e-4))))
        if len(tried) >= 2 and tried[-1][1] != tried[-2][1]:
            (z0, o0), (z1, o1) = tried[-2], tried[-1]
            zeta = z1 + (math.log(overshoot) - o1) * (z1 - z0) / (o1 - o0)
        else:
            zeta *= 1.2 if check.overshoot > overshoot else 0.8
        zeta = min(max(zeta, 0.05), 3.0)
    assert best is not None
    raise TuneError(
        f"no damping meets {100 * overshoot:g} % overshoot at {bandwidth_hz:g} Hz on the "
        f"emulated loop (closest: {100 * best[1].overshoot:.1f} %); try another bandwidth"
    )


class TuneError(AmrHilError):
    """The stated overshoot cannot be met."""


def _host_motor(config: Config) -> Any:
    from amr_hil.settings import MOTOR_KEYS
    from amr_hil_firmware_sim.settings import MotorParams

    return MotorParams(**{key: getattr(config.motor, key) for key in MOTOR_KEYS})


def main(args: argparse.Namespace) -> int:
    config = config_from_args(args)
    overshoot = args.overshoot / 100.0
    try:
        words, check = tune(config, args.bandwidth, overshoot)
    except NotAWord as err:
        raise AmrHilError(str(err)) from None
    except TuneError as err:
        print(f"amr-hil tune: {err}; nothing written")
        return 1
    try:
        Lm629Config(**dataclasses.asdict(words))
    except ConfigError as err:
        raise AmrHilError(f"not LM629 words: {err}") from None
    rise = "-" if check.rise_time_s is None else f"{check.rise_time_s * 1000:.1f} ms"
    settle = "-" if check.settling_time_s is None else f"{check.settling_time_s * 1000:.1f} ms"
    print(
        f"lm629: kp {words.kp}, ki {words.ki}, kd {words.kd}, il {words.il}, "
        f"derivative_interval {words.derivative_interval} (kd every "
        f"{words.derivative_interval + 1} samples)"
    )
    print(
        f"emulated velocity step {STEP_FROM:g} -> {STEP_TO:g} x limits.wheel_speed_max: "
        f"overshoot {100 * check.overshoot:.1f} % (asked {args.overshoot:g} %), rise {rise}, "
        f"settling (2 %) {settle}"
    )
    text = toml_text({"lm629": dataclasses.asdict(words)}, header=(
        f"amr-hil tune, {datetime.now(UTC).isoformat(timespec='seconds')}: "
        f"{args.bandwidth:g} Hz, {args.overshoot:g} % overshoot",
    ))  # fmt: skip
    emit_overlay(text, args.out)
    return 0


__all__ = ["add_arguments", "main", "tune"]
