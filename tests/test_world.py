"""EmulatedWorld (firmware_sim/world.py): chips + motors + robot, stepped per LM629 sample."""

from __future__ import annotations

import dataclasses

import pytest

from amr_hil.config import Config, EmulatorConfig, Lm629Config
from amr_hil.settings import emulator_settings, wheel_units
from amr_hil_drivers.lm629 import (
    Command,
    Filter,
    Status,
    TrajectoryControl,
    decode_rddv,
    encode_lfil,
    encode_lpes,
    encode_ltrj,
    encode_rsti,
    stop_trajectory,
    velocity_trajectory,
)
from amr_hil_firmware_sim.errors import EmulatorValueError
from amr_hil_firmware_sim.world import EmulatedWorld

CONFIG = Config()
UNITS = wheel_units(CONFIG)


def configure(world: EmulatedWorld, lm: Lm629Config = CONFIG.lm629) -> None:
    """What Board.configure does over the wire: gains, UDF, LPES, flags cleared."""
    for chip in world.chips:
        filt = Filter(lm.derivative_interval, lm.kp, lm.ki, lm.kd, lm.il)
        chip.command(Command.LFIL, encode_lfil(filt))
        chip.command(Command.UDF)
        chip.command(Command.LPES, encode_lpes(lm.position_error_limit))
        chip.command(Command.RSTI, encode_rsti(0))


def drive(world: EmulatedWorld, axis: int, rim_mps: float, accel_mps2: float | None) -> None:
    acc = None if accel_mps2 is None else UNITS.acceleration_word(accel_mps2)
    chip = world.chips[axis]
    chip.command(Command.LTRJ, encode_ltrj(velocity_trajectory(UNITS.velocity_word(rim_mps), acc)))
    chip.command(Command.STT)
    assert chip.last_error is None


def test_step_response_ramps_at_the_acceleration_and_settles_at_the_velocity() -> None:
    world = EmulatedWorld(emulator_settings(CONFIG))
    configure(world)
    drive(world, 0, 0.5, 2.0)  # 0.5 m/s at 2 m/s^2: a 0.25 s ramp
    chip = world.chips[0]
    acc_word = UNITS.acceleration_word(2.0)
    vel_word = UNITS.velocity_word(0.5)
    desired, real_window = [], []
    positions = [world.encoder_counts(0)]
    for _ in range(int(0.5 / world.sample_period_s)):
        world.advance(1)
        desired.append(decode_rddv(chip.command(Command.RDDV)))
        positions.append(world.encoder_counts(0))
    # the desired velocity rises by exactly the acceleration word per sample, then holds
    ramp = vel_word // acc_word
    assert desired[:ramp] == [acc_word * (k + 1) for k in range(ramp)]
    assert desired[ramp + 1 :] == [vel_word] * (len(desired) - ramp - 1)
    # the real velocity follows the ramp: halfway up, it is within 10 % of the desired one
    half = ramp // 2
    window = 40
    real_half = (positions[half + window // 2] - positions[half - window // 2]) / window
    assert real_half == pytest.approx(desired[half] / 65536, rel=0.1)
    # and settles: the last 0.1 s average the commanded counts/sample within 1 %
    n = int(0.1 / world.sample_period_s)
    real_window = (positions[-1] - positions[-1 - n]) / n
    assert real_window == pytest.approx(vel_word / 65536, rel=0.01)
    assert not chip.read_status() & (Status.POSITION_ERROR | Status.MOTOR_OFF)


def test_step_response_tracks_with_a_small_position_error() -> None:
    world = EmulatedWorld(emulator_settings(CONFIG))
    configure(world)
    drive(world, 1, -0.5, 2.0)
    chip = world.chips[1]
    worst = 0
    for _ in range(2000):
        world.advance(1)
        worst = max(worst, abs(chip.desired_position - chip.position))
    assert worst < 50  # counts; 2000 counts = one motor revolution


def test_a_stalled_wheel_trips_lpes_and_the_motor_goes_off() -> None:
    world = EmulatedWorld(emulator_settings(CONFIG))
    configure(world)
    world.set_wheel_load(0, 50.0)  # N m at the motor shaft: far beyond the stall torque
    drive(world, 0, 0.5, 2.0)
    drive(world, 1, 0.5, 2.0)
    world.advance_to(1.0)
    status = world.chips[0].read_status()
    assert status & Status.MOTOR_OFF and status & Status.POSITION_ERROR
    assert world.chips[0].output_word == 0
    assert world.encoder_counts(0) == 0
    assert not world.chips[1].read_status() & (Status.MOTOR_OFF | Status.POSITION_ERROR)


def test_stop_smoothly_brings_the_wheel_to_rest() -> None:
    world = EmulatedWorld(emulator_settings(CONFIG))
    configure(world)
    drive(world, 0, 0.5, 2.0)
    world.advance_to(0.5)
    chip = world.chips[0]
    chip.command(Command.LTRJ, encode_ltrj(stop_trajectory(TrajectoryControl.STOP_SMOOTHLY)))
    chip.command(Command.STT)
    world.advance_to(1.0)
    assert chip.read_status() & Status.TRAJECTORY_COMPLETE
    before = world.encoder_counts(0)
    world.advance_to(1.2)
    assert abs(world.encoder_counts(0) - before) <= 1


def test_wheel_signs_forward_counts_drive_the_robot_straight_ahead() -> None:
    world = EmulatedWorld(emulator_settings(CONFIG))  # left on axis 0 (+1), right on axis 1 (-1)
    configure(world)
    drive(world, 0, 0.4, 2.0)
    drive(world, 1, -0.4, 2.0)
    world.advance_to(1.0)
    pose = world.truth_pose()
    assert 0.3 < pose.x_m < 0.4  # 0.4 m/s for 1 s less the 0.1 s ramp
    assert abs(pose.y_m) < 1e-3 and abs(pose.theta_rad) < 1e-2


def test_wheel_signs_positive_counts_on_both_axes_spin_clockwise() -> None:
    world = EmulatedWorld(emulator_settings(CONFIG))
    configure(world)
    drive(world, 0, 0.2, 2.0)  # left forward
    drive(world, 1, 0.2, 2.0)  # right backward (sign -1)
    world.advance_to(0.5)
    pose = world.truth_pose()
    assert pose.theta_rad < -0.2  # omega = (vr - vl) / (2 Cr) < 0
    assert abs(pose.x_m) < 1e-6 and abs(pose.y_m) < 1e-6


def test_swapped_axes_follow_the_wheel_config() -> None:
    wheels = dataclasses.replace(CONFIG.wheels, left_axis=1, right_axis=0)
    world = EmulatedWorld(emulator_settings(dataclasses.replace(CONFIG, wheels=wheels)))
    configure(world)
    drive(world, 1, 0.4, 2.0)  # axis 1 is now the left wheel, sign +1
    drive(world, 0, -0.4, 2.0)
    world.advance_to(0.5)
    assert world.truth_pose().x_m > 0.1
    assert abs(world.truth_pose().theta_rad) < 1e-2


def run_scenario(config: Config) -> list[tuple[int, int]]:
    world = EmulatedWorld(emulator_settings(config))
    configure(world)
    readings = []
    for k, (left, right) in enumerate([(0.3, -0.5), (0.6, -0.2), (-0.2, 0.1), (0.0, 0.0)]):
        drive(world, 0, left, 2.0 if k == 0 else None)
        drive(world, 1, right, 2.0 if k == 0 else None)
        for _ in range(30):
            world.advance(13)
            readings.append((world.encoder_counts(0), world.encoder_counts(1)))
    return readings


@pytest.mark.slow  # five runs on the reference models (encoder noise)
def test_same_commands_give_bit_identical_encoder_readings() -> None:
    assert run_scenario(CONFIG) == run_scenario(CONFIG)
    noisy = dataclasses.replace(CONFIG, emulator=EmulatorConfig(encoder_noise_counts=1.5, seed=3))
    first = run_scenario(noisy)
    assert first == run_scenario(noisy)
    assert first != run_scenario(CONFIG)


def test_time_advances_in_whole_samples() -> None:
    world = EmulatedWorld(emulator_settings(CONFIG))
    assert world.sample_period_s == 256e-6
    assert world.advance_to(0.01) == 39  # 0.01 / 256 us = 39.06
    assert world.samples == 39
    assert world.time_s == pytest.approx(39 * 256e-6)
    assert world.advance_to(0.005) == 0
    world.advance(10)
    assert world.samples == 49


@pytest.mark.parametrize("bad", [-1.0, float("nan"), float("inf")])
def test_a_wheel_load_that_is_not_a_finite_torque_is_refused(bad: float) -> None:
    world = EmulatedWorld(emulator_settings(CONFIG))
    configure(world)
    drive(world, 0, 0.5, 2.0)
    world.advance_to(0.3)
    with pytest.raises(EmulatorValueError, match="wheel load of axis 0"):
        world.set_wheel_load(0, bad)
    world.advance_to(0.4)
    assert world.axes[0].speed_radps > 0.0
