"""config/default.toml mirrors the built-in defaults; --set and bad input through the CLI."""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from helpers.paths import PATH_3_1, PATH_3_2, ROOT

from amr_hil import cli
from amr_hil.config import (
    SECTIONS,
    BoardConfig,
    Config,
    LoopConfig,
    RobotConfig,
    WheelsConfig,
    check_run_timing,
    is_optional,
    load_config,
)
from amr_hil.errors import ConfigError
from amr_hil.settings import check_lm629_words

DEFAULT = ROOT / "config" / "default.toml"


def test_default_toml_equals_built_in_defaults() -> None:
    assert load_config(DEFAULT) == Config()


def _sections() -> list[tuple[str, type]]:
    """Every table of the config with its class, nested ones (``emulator.plant``) included."""
    found = []
    for name, cls in SECTIONS.items():
        found.append((name, cls))
        found += [
            (f"{name}.{f.name}", f.metadata["section"])
            for f in dataclasses.fields(cls)
            if "section" in f.metadata
        ]
    return found


def _table(data: dict[str, Any], dotted: str) -> dict[str, Any]:
    for part in dotted.split("."):
        data = data[part]
    return data


def _commented_keys(dotted: str) -> dict[str, Any]:
    """``# key = value`` lines under ``[dotted]`` in default.toml, parsed as TOML."""
    text = DEFAULT.read_text()
    body = text.split(f"[{dotted}]\n", 1)[1].split("\n[", 1)[0]
    found = {}
    for line in body.splitlines():
        match = re.fullmatch(r"# ([a-z_]+) = (\S+)( +#.*)?", line)
        if match:
            found[match[1]] = tomllib.loads(f"v = {match[2]}")["v"]
    return found


def test_default_toml_lists_every_key_of_every_section() -> None:
    # Equality above would also hold for a file missing keys; this checks it documents them all:
    # each key that has a default as a value, each key that may be left out (None: it follows
    # another key) as a commented-out line with a valid example value.
    data = tomllib.loads(DEFAULT.read_text())
    assert list(data) == list(SECTIONS)
    for name, cls in _sections():
        fields = dataclasses.fields(cls)
        optional = {f.name for f in fields if is_optional(f)}
        assert set(_table(data, name)) == {f.name for f in fields} - optional, name
        commented = _commented_keys(name)
        assert set(commented) == optional, name
        for key, value in commented.items():
            load_config(None, [f"{name}.{key}={value!r}".replace("'", "")])


def test_paper_gains_and_geometry_are_the_defaults() -> None:
    config = Config()
    assert (config.controller.gamma, config.controller.delta) == (1.35, 4.60)
    assert config.robot.half_track == 0.22
    assert config.loop.rate_hz == 100.0


def test_set_overrides_in_order() -> None:
    config = load_config(DEFAULT, ["controller.gamma=2", "controller.gamma=2.5", "loop.rate_hz=50"])
    assert config.controller.gamma == 2.5 and config.loop.rate_hz == 50.0


@pytest.mark.parametrize(
    ("override", "words"),
    [
        ("controller.gamma", "expected section.key=value"),
        ("gamma=1", "expected section.key=value"),
        ("controller.gamma=", "expected section.key=value"),
        ("controller.gama=1", "unknown key 'controller.gama'"),
        ("control.gamma=1", "unknown section 'control'"),
        ("controller.gamma=nan", "must be finite"),
        ("controller.gamma=-1", "greater than 0"),
        ("loop.rate_hz=fast", "expected a number"),
        ("limits.mode=fast", "must be one of 'lookahead', 'scale'"),
        ("limits.accel_headroom=1", "less than 1"),
    ],
)
def test_bad_set_is_one_line_and_exit_2(
    capsys: pytest.CaptureFixture[str], override: str, words: str
) -> None:
    with pytest.raises(ConfigError):
        load_config(None, [override])
    code = cli.main(["sim", "--path", str(PATH_3_1), "--set", override])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("amr-hil sim: error: ")
    assert words in err and "Traceback" not in err


def test_bad_config_file_names_file_and_key(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    file = tmp_path / "bad.toml"
    file.write_text("[controller]\ndelta = inf\n")
    code = cli.main(["sim", "--path", str(PATH_3_1), "--config", str(file)])
    err = capsys.readouterr().err
    assert code == 2
    assert str(file) in err and "controller.delta" in err and "finite" in err


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ("[[motion]]\nx = 0.0\ny = 0.0\ntheta = 0.0\nv = 0.0\n", "motion"),
        (PATH_3_1.read_text().replace("eps = 0.001", "eps = 0"), "motion[1].eps"),
        (PATH_3_1.read_text().replace("y = 0.5", "y = nan"), "motion[0].y"),
    ],
)
def test_bad_path_file_through_the_cli(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, key: str
) -> None:
    file = tmp_path / "bad_path.toml"
    file.write_text(text)
    code = cli.main(["sim", "--path", str(file)])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and str(file) in err and key in err


def test_default_toml_values_have_the_defaults_types() -> None:
    # 1 == 1.0 and True == 1, so equality alone would pass `gamma = 1` or `seed = false`.
    data = tomllib.loads(DEFAULT.read_text())
    for name, cls in _sections():
        for f in dataclasses.fields(cls):
            if is_optional(f):
                value = _commented_keys(name)[f.name]
                assert type(value) is f.metadata["type"], f"{name}.{f.name}"
            elif "section" not in f.metadata:
                assert type(_table(data, name)[f.name]) is type(f.default), f"{name}.{f.name}"


@pytest.mark.parametrize(
    ("override", "words"),
    [
        # OverflowError in python-can's recv(timeout) / time.sleep / select, not a message
        ("board.reply_timeout_s=1e300", "at most 65"),
        ("loop.rate_hz=1e-300", "at least 0.0153846"),
        # SET_WATCHDOG is in whole ms: 0.1 ms was silently raised to 1 ms
        ("board.watchdog_s=0.0001", "at least 0.001"),
        # OverflowError from termios in pyserial on a pty or tty
        ("board.baudrate=3000000000", "at most 1.2e+07"),
        # -6 and -8 parts: 6 and 8 MHz maximum (DS p1)
        ("lm629.clock_hz=1e300", "at most 8e+06"),
        # numpy's normal() draws inf: int(inf) in the emulator
        ("emulator.encoder_noise_counts=1e308", "at most 1e+06"),
    ],
)
def test_huge_or_tiny_values_that_fail_later_are_refused(override: str, words: str) -> None:
    with pytest.raises(ConfigError, match=re.escape(words)):
        load_config(None, [override])


def test_set_of_a_string_key_keeps_the_text() -> None:
    assert load_config(None, ["log.dir=2024"]).log.dir == "2024"
    assert load_config(None, ["log.dir=true"]).log.dir == "true"
    assert load_config(None, ["log.dir=a=b"]).log.dir == "a=b"
    assert load_config(None, ['log.dir="x y"']).log.dir == "x y"


def test_set_allows_spaces_around_the_dot_as_toml_does() -> None:
    assert load_config(None, [" controller . gamma = 2"]).controller.gamma == 2.0


def test_a_cross_field_error_from_set_names_the_set() -> None:
    with pytest.raises(ConfigError, match=r"--set 'wheels.left_axis=1'.*same board axis"):
        load_config(None, ["wheels.left_axis=1"])


@pytest.mark.parametrize(
    ("overrides", "key"),
    [
        (["limits.wheel_speed_max=5000"], "limits.wheel_speed_max"),  # word 5.3e9 > 0x3FFFFFFF
        (["encoder.lines=1000000", "motor.gear_ratio=1000"], "limits.wheel_speed_max"),
        (["limits.wheel_speed_max=1e-7"], "limits.wheel_speed_max"),  # word 0.1: never moves
        (["limits.wheel_accel_max=0.001"], "limits.wheel_accel_max"),  # word 0.27, loaded as 1
        (["limits.wheel_accel_max=1e7"], "limits.wheel_accel_max"),  # word 2.7e9
        # lookahead loads 0.75 x 0.0019 = 0.00143 m/s^2 into the chips: word 0.39, loaded as 1
        (["limits.wheel_accel_max=0.0019"], "limits.accel_headroom"),
    ],
)
def test_limits_that_are_no_lm629_word_are_refused_for_a_board(
    overrides: list[str], key: str
) -> None:
    config = load_config(None, overrides)  # fine for the kinematic sim
    with pytest.raises(ConfigError, match=key) as caught:
        check_lm629_words(config, "cfg.toml")
    assert str(caught.value).startswith("cfg.toml: ") and "\n" not in str(caught.value)


def test_the_defaults_are_lm629_words() -> None:
    check_lm629_words(Config())
    check_lm629_words(load_config(None, ["limits.wheel_accel_max=0.0019", "limits.mode=scale"]))
    check_lm629_words(
        load_config(None, ["limits.wheel_accel_max=0.0026"])  # 0.75 x word 0.71 = 0.53 -> 1
    )


@pytest.mark.parametrize(
    ("build", "words"),
    [
        (lambda: BoardConfig(baudrate=0), "board.baudrate: must be greater than 0"),
        (lambda: WheelsConfig(left_sign=2), "wheels.left_sign: must be one of 1, -1"),
        (lambda: RobotConfig(half_track=math.nan), "robot.half_track: must be finite"),
        (lambda: LoopConfig(rate_hz=True), "loop.rate_hz: expected a number"),
    ],
)
def test_sections_built_in_python_are_checked_too(build: Callable[[], object], words: str) -> None:
    # A BoardConfig(baudrate=0) was a ZeroDivisionError in LockstepBoard, not a message.
    with pytest.raises(ConfigError, match=re.escape(words)):
        build()
    assert isinstance(RobotConfig(half_track=1).half_track, float)


def test_an_integer_too_large_for_a_float_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    huge = "1" + "0" * 400  # TOML integers are unbounded in tomllib; float() overflowed
    with pytest.raises(ConfigError, match=r"controller\.gamma.*finite"):
        load_config(None, [f"controller.gamma={huge}"])
    file = tmp_path / "huge.toml"
    file.write_text(f"[limits]\nv_max = {huge}\n")
    code = cli.main(["sim", "--path", str(PATH_3_1), "--config", str(file)])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "limits.v_max" in err and str(file) in err


@pytest.mark.parametrize(
    ("make", "words"),
    [
        (lambda d: d, "is a directory"),
        (lambda d: d / "missing.toml", "no such file"),
        (lambda d: _write(d / "bin.toml", b"\x00\xff\xfe\x01"), "not valid TOML"),
        (
            lambda d: _write(d / "latin1.toml", '[log]\ndir = "caf\xe9"\n'.encode("latin-1")),
            "not valid TOML",
        ),
        (lambda d: _write(d / "file", b"") / "under_a_file.toml", "cannot be read"),
        (lambda d: _write(d / "table.toml", b"[limits]\nv_max = {a = 1}\n"), "limits.v_max"),
        (lambda d: _write(d / "array.toml", b"[[limits]]\nv_max = 1.0\n"), "must be a table"),
        (lambda d: _write(d / "top.toml", b"gamma = 1.0\n"), "unknown section 'gamma'"),
    ],
)
def test_a_bad_config_file_is_one_line_naming_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], make: Callable[[Path], Path], words: str
) -> None:
    file = make(tmp_path)
    code = cli.main(["sim", "--path", str(PATH_3_1), "--config", str(file)])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "Traceback" not in err
    assert str(file) in err and words in err


def _write(file: Path, data: bytes) -> Path:
    file.write_bytes(data)
    return file


def test_plant_keys_override_the_emulated_world_only() -> None:
    config = load_config(
        None,
        [
            "emulator.plant.wheel_radius_left=0.0502",
            "emulator.plant.half_track=0.2244",
            "emulator.plant.torque_constant=0.075",
            "emulator.plant.encoder_lines=512",
            "emulator.plant.floor_load=0.01",
            "robot.wheel_radius_right=0.0499",
        ],
    )
    from amr_hil.settings import board_settings, emulator_settings

    world = emulator_settings(config)
    assert world.plant.wheel_radius_left_m == 0.0502
    assert world.plant.wheel_radius_right_m == 0.0499  # not given: the host's right radius
    assert world.plant.half_track_m == 0.2244
    assert world.motor.torque_constant == 0.075
    assert world.motor.back_emf_constant == 0.06  # not given: motor.back_emf_constant
    assert (world.encoder_lines, world.wheel_load_nm) == (512, 0.01)
    host = board_settings(config)
    assert host.units.wheel_radius_m == 0.05 and host.units.encoder_lines == 500
    assert host.units_right is not None and host.units_right.wheel_radius_m == 0.0499


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("[emulator.plant]\nhalf_trak = 0.2\n", "unknown key 'emulator.plant.half_trak'"),
        ("[emulator.plant]\nhalf_track = -0.2\n", "emulator.plant.half_track: must be greater"),
        ("[emulator]\nplant = 3\n", "'emulator.plant' must be a table"),
        ("[robot]\nwheel_radius_left = 'big'\n", "robot.wheel_radius_left: expected a number"),
    ],
)
def test_a_bad_plant_or_radius_key_is_one_line_naming_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, words: str
) -> None:
    file = tmp_path / "bad.toml"
    file.write_text(text)
    assert cli.main(["sim", "--path", str(PATH_3_1), "--config", str(file)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and words in err and str(file) in err
# -- issue 12, item 8: bad input that was a traceback, a hang or a silent acceptance ----------


def _one_line_error(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    code = cli.main(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    return err


@pytest.mark.parametrize(
    ("device", "said"),
    [
        ("/dev/zero", "is not a regular file"),  # was read until memory ran out
        ("/dev/urandom", "is not a regular file"),
        ("fifo", "is not a regular file"),  # hung in open()
    ],
)
def test_a_device_or_fifo_as_config_is_refused_at_once(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], device: str, said: str
) -> None:
    import os

    if device == "fifo":
        device = str(tmp_path / "config.fifo")
        os.mkfifo(device)
    elif not Path(device).exists():
        pytest.skip(f"needs {device}")
    err = _one_line_error(["sim", "--path", str(PATH_3_2), "--config", device], capsys)
    assert device in err and said in err


def test_a_config_too_large_to_be_one_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    file = tmp_path / "huge.toml"
    file.write_text("# padding\n" * 200_000)  # 2 MB of comments
    err = _one_line_error(["sim", "--path", str(PATH_3_2), "--config", str(file)], capsys)
    assert "larger than 1024 KiB" in err


@pytest.mark.parametrize("what", ["--config", "--path"])
def test_a_byte_order_mark_and_deep_nesting_are_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], what: str
) -> None:
    bom = tmp_path / "bom.toml"
    bom.write_bytes(b"\xef\xbb\xbf" + PATH_3_2.read_bytes())
    deep = tmp_path / "deep.toml"
    deep.write_text("a = " + "{b = " * 1000 + "1" + "}" * 1000 + "\n")  # was a RecursionError
    for file, said in ((bom, "byte-order mark"), (deep, "nested too deep")):
        argv = ["sim", "--path", str(PATH_3_2 if what == "--config" else file)]
        if what == "--config":
            argv += ["--config", str(file)]
        err = _one_line_error(argv, capsys)
        assert str(file) in err and said in err


def test_a_set_with_a_line_break_is_refused_not_cut(capsys: pytest.CaptureFixture[str]) -> None:
    # It read loop.rate_hz = 50 and dropped the rest of the line silently.
    with pytest.raises(ConfigError, match="contains a line break"):
        load_config(None, ["loop.rate_hz=50\ncontroller.gamma=2"])
    err = _one_line_error(["sim", "--path", str(PATH_3_2), "--set", "loop.rate_hz=5\r"], capsys)
    assert "contains a line break" in err


@pytest.mark.parametrize(
    ("override", "words"),
    [
        ("lm629.clock_hz=1e-300", "at least 100000"),  # OverflowError in the unit conversions
        ("motor.armature_inductance=1e-300", "at least 1e-06"),  # NaN to integer in the motor
        ("board.watchdog_s=0.0015", "whole multiple of 0.001"),  # was accepted, set as 2 ms
    ],
)
def test_values_the_board_or_the_models_cannot_take_are_refused(override: str, words: str) -> None:
    with pytest.raises(ConfigError, match=re.escape(words)) as caught:
        load_config(None, [override])
    assert "\n" not in str(caught.value)


@pytest.mark.parametrize(
    ("overrides", "words"),
    [
        # Accepted before, then a watchdog fault once the wheels moved.
        (["loop.rate_hz=4"], "loop.rate_hz = 4 Hz is a 0.25 s period, too slow"),
        (["board.link_loss_s=0.2"], "board.link_loss_s = 0.2 s must be less than"),
        (["board.watchdog_decel=1"], "board.watchdog_decel = 1 m/s^2 is below the 1.5 m/s^2"),
    ],
)
def test_a_board_run_refuses_timing_that_does_not_fit_the_watchdog(
    overrides: list[str], words: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = load_config(None, overrides)  # fine for the sim and the emulator
    with pytest.raises(ConfigError, match=re.escape(words)):
        check_run_timing(config)
    sets = [part for text in overrides for part in ("--set", text)]
    log = tmp_path / "never.mcap"
    err = _one_line_error(["run", "--lockstep", "--log", str(log), *sets], capsys)
    assert words in err and not log.exists()  # refused before anything was opened
    check_run_timing(Config())
