"""The compiled sample loop (firmware_sim/fastworld.py, fastworld.c) against the reference models.

Two worlds get the same commands at the same samples: one always runs chip.py, motor.py and
plant.py (``fast=False``), the other the C loop where it can. After every sample (and after
chunks of several samples, one C call each) the whole chip state, the motor state, the encoder
counts and the pose must be equal, bit for bit.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable

import pytest

from amr_hil.config import Config, EmulatorConfig
from amr_hil.settings import emulator_settings, wheel_units
from amr_hil_drivers.lm629 import (
    Command,
    Filter,
    TrajectoryControl,
    encode_lfil,
    encode_lpes,
    encode_ltrj,
    stop_trajectory,
    velocity_trajectory,
)
from amr_hil_firmware_sim import fastworld
from amr_hil_firmware_sim.world import EmulatedWorld

CONFIG = Config()
UNITS = wheel_units(CONFIG)

if not fastworld.AVAILABLE:
    # Built by `pip install -e .` with a C compiler (pyproject's ext-modules, optional). In CI
    # (AMR_HIL_REQUIRE_FIRMWARE=1, .ci/run) a missing build fails instead of skipping.
    why = "amr_hil_firmware_sim._fastworld was not compiled (no C compiler at install?)"
    if os.environ.get("AMR_HIL_REQUIRE_FIRMWARE") == "1":
        raise RuntimeError(why)
    pytest.skip(why, allow_module_level=True)

Command_ = Callable[[EmulatedWorld], None]


def state(world: EmulatedWorld) -> tuple[object, ...]:
    """Everything a sample can change: all chip attributes, motor state, counts, pose."""
    chips = tuple(sorted(vars(chip).items()) for chip in world.chips)
    axes = tuple((a.current_a, a.speed_radps, a.angle_rad, a.stuck, a.counts) for a in world.axes)
    robot = world.robot
    return chips, axes, (robot.x_m, robot.y_m, robot.theta_rad), world.samples


def configure(world: EmulatedWorld, position_error_limit: int = 2000) -> None:
    lm = CONFIG.lm629
    for chip in world.chips:
        chip.command(
            Command.LFIL, encode_lfil(Filter(lm.derivative_interval, lm.kp, lm.ki, lm.kd, lm.il))
        )
        chip.command(Command.UDF)
        chip.command(Command.LPES, encode_lpes(position_error_limit))


def drive(left_mps: float, right_mps: float, accel_mps2: float | None = None) -> Command_:
    def command(world: EmulatedWorld) -> None:
        acc = None if accel_mps2 is None else UNITS.acceleration_word(accel_mps2)
        for chip, rim in zip(world.chips, (left_mps, -right_mps), strict=True):
            trajectory = velocity_trajectory(UNITS.velocity_word(rim), acc)
            chip.command(Command.LTRJ, encode_ltrj(trajectory))
            chip.command(Command.STT)

    return command


def stop(how: TrajectoryControl) -> Command_:
    def command(world: EmulatedWorld) -> None:
        for chip in world.chips:
            chip.command(Command.LTRJ, encode_ltrj(stop_trajectory(how)))
            chip.command(Command.STT)

    return command


def load(torque_nm: float) -> Command_:
    def command(world: EmulatedWorld) -> None:
        world.set_wheel_load(0, torque_nm)

    return command


def run_both(
    script: dict[int, Command_],
    samples: int,
    chunk: int,
    config: Config = CONFIG,
    limit: int = 2000,
) -> EmulatedWorld:
    """Run ``script`` (sample -> command) on a reference and a fast world, comparing the whole
    state after every ``chunk`` samples; returns the fast world."""
    settings = emulator_settings(config)
    reference, fast = EmulatedWorld(settings, fast=False), EmulatedWorld(settings)
    assert reference.fast is None and fast.fast is not None
    for world in (reference, fast):
        configure(world, limit)
    assert state(reference) == state(fast)
    n = 0
    while n < samples:
        for world in (reference, fast):
            if n in script:
                script[n](world)
        step = min(chunk, samples - n, min((k for k in script if k > n), default=samples) - n)
        reference.advance(step)
        fast.advance(step)
        n += step
        assert state(reference) == state(fast), f"differ after sample {n}"
    return fast


# 3906 samples a second at 8 MHz.
DRIVE = {
    0: drive(0.3, 0.3, 2.0),
    2000: drive(0.5, 0.1),
    3500: drive(-0.2, 0.4),
    5000: stop(TrajectoryControl.STOP_SMOOTHLY),
    6500: drive(0.01, -0.01, 0.5),  # slow: the shaft sticks and slips
    8000: stop(TrajectoryControl.STOP_ABRUPTLY),
    9000: stop(TrajectoryControl.MOTOR_OFF),
}


@pytest.mark.slow
def test_every_sample_equals_the_reference_through_ramps_stops_and_stick_slip() -> None:
    fast = run_both(DRIVE, 10_000, chunk=1)
    assert fast.fast is not None
    assert fast.fast.samples_fast > 9000  # the C loop did nearly all of it
    assert fast.fast.samples_reference > 0  # and stick/slip samples went to the reference


@pytest.mark.parametrize(
    "chunk",  # 10 000 samples on the reference models each: make test-fast keeps one
    [pytest.param(7, marks=pytest.mark.slow), 39, pytest.param(1000, marks=pytest.mark.slow)],
)
def test_chunks_of_samples_in_one_call_equal_the_reference(chunk: int) -> None:
    run_both(DRIVE, 10_000, chunk=chunk)


def test_a_position_error_trip_turns_the_motor_off_as_the_reference_does() -> None:
    # A brake the motor cannot overcome at a small LPES limit: status bits 5 and 7, motor off.
    script = {0: drive(0.3, 0.3, 2.0), 500: load(5.0)}
    fast = run_both(script, 3000, chunk=50, limit=200)
    assert fast.chips[0].motor_off and not fast.chips[1].motor_off


def test_a_slipping_robot_with_unequal_wheels_equals_the_reference() -> None:
    config = dataclasses.replace(CONFIG, emulator=EmulatorConfig(wheel_slip=0.1))
    run_both({0: drive(0.4, 0.2, 1.0)}, 3000, chunk=100, config=config)


def test_encoder_noise_runs_the_reference() -> None:
    config = dataclasses.replace(CONFIG, emulator=EmulatorConfig(encoder_noise_counts=2.0))
    fast = run_both({0: drive(0.3, 0.3, 2.0)}, 500, chunk=100, config=config)
    assert fast.fast is not None and fast.fast.samples_fast == 0


def test_position_mode_runs_the_reference() -> None:
    def position(world: EmulatedWorld) -> None:
        from amr_hil_drivers.lm629 import Trajectory

        for chip in world.chips:
            control = (
                TrajectoryControl.ACCEL_LOADED
                | TrajectoryControl.VELOCITY_LOADED
                | TrajectoryControl.POSITION_LOADED
            )
            chip.command(Command.LTRJ, encode_ltrj(Trajectory(control, 2000, 300_000, 5000)))
            chip.command(Command.STT)

    fast = run_both({0: position}, 2000, chunk=100)
    # the move (a trapezoid, chip.py's _profile_step) in the reference, the hold after it in C
    assert fast.fast is not None and fast.fast.samples_reference > 0
    assert fast.chips[0].desired_position == 5000


def test_the_compiled_loop_knows_the_chip_of_this_checkout() -> None:
    # chip.py changed its state: fastworld.c and fastworld.KNOWN_CHIP_ATTRIBUTES must follow
    assert vars(EmulatedWorld(emulator_settings(CONFIG)).chips[0]).keys() == (
        fastworld.KNOWN_CHIP_ATTRIBUTES
    )


def test_a_chip_the_compiled_loop_does_not_know_runs_the_reference() -> None:
    # e.g. a newer chip.py with a bus-face busy state: an attribute fastworld.py does not pack
    world = EmulatedWorld(emulator_settings(CONFIG))
    assert world.fast is not None and world.fast.usable()
    world.chips[0].bus_busy_until = 3  # type: ignore[attr-defined]
    again = fastworld.FastWorld(world)
    assert not again.represented and again.advance(10) == 0
