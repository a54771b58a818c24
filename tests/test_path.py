"""Path files: the paper's two paths, and every kind of bad input named by file and key."""

from __future__ import annotations

import math
from pathlib import Path as FilePath

import pytest
from helpers.paths import PATHS

from amr_hil.errors import ConfigError
from amr_hil.path import load_path, path_from_mapping

GOOD = """
[[motion]]
x = 0.0
y = 0.0
theta = 0.0
v = 0.0

[[motion]]
x = 1.0
y = 0.0
theta = 0.0
v = 0.5
eps = 0.01

[[motion]]
x = 2.0
y = 0.0
theta = 0.0
v = 0.0
eps = 0.01
"""


def test_paper_3_2_has_the_papers_motions() -> None:
    path = load_path(PATHS / "paper_3_2.toml")
    half_pi = math.pi / 2
    assert [(m.x_m, m.y_m, m.theta_rad) for m in path.motions] == [
        (0.9, 0.9, 0.5),
        (1.0, 1.0, half_pi),
        (1.0, 2.0, half_pi),
        (2.0, 3.0, 0.0),
        (4.0, 3.0, 0.0),
        (5.0, 2.0, -half_pi),
        (5.0, 1.0, -half_pi),
    ]
    assert [m.v_mps for m in path.motions] == [0, 0, 0.5, 0.5, 0.5, 0.5, 0]
    assert [m.eps_m for m in path.motions] == [0.0, 0.001, 0.01, 0.01, 0.01, 0.01, 0.01]
    # eq. (25): d = (sqrt(0.02), 1, sqrt(2), 2, sqrt(2), 1)
    expected = (math.sqrt(0.02), 1.0, math.sqrt(2), 2.0, math.sqrt(2), 1.0)
    assert path.distances() == pytest.approx(expected)


def test_paper_3_1_start_and_target() -> None:
    path = load_path(PATHS / "paper_3_1.toml")
    start = path.start_pose()
    assert (start.x_m, start.y_m, start.theta_rad) == (-0.866, 0.5, math.pi / 2)
    target = path.motions[1]
    assert (target.x_m, target.y_m, target.theta_rad, target.v_mps) == (0.0, 0.0, 0.0, 0.0)
    assert target.eps_m > 0


def test_to_dict_round_trips() -> None:
    path = load_path(PATHS / "paper_3_2.toml")
    again = path_from_mapping(path.to_dict(), "metadata")
    assert again.motions == path.motions


def _replace(text: str, old: str, new: str) -> str:
    assert old in text
    return text.replace(old, new, 1)


LAST_MOVING = GOOD[: GOOD.rindex("v = 0.0")] + "v = 0.1\neps = 0.01\n"
MOTION_2 = "x = 2.0\ny = 0.0"
BAD = {
    "missing key": (_replace(GOOD, "theta = 0.0\nv = 0.5", "v = 0.5"), "motion[1]", "'theta'"),
    "wrong type": (_replace(GOOD, "x = 1.0", 'x = "one"'), "motion[1].x", "number"),
    "bool is not a number": (_replace(GOOD, "x = 1.0", "x = true"), "motion[1].x", "number"),
    "nan": (_replace(GOOD, "x = 1.0", "x = nan"), "motion[1].x", "finite"),
    "inf": (_replace(GOOD, "v = 0.5", "v = inf"), "motion[1].v", "finite"),
    "eps zero": (_replace(GOOD, "eps = 0.01", "eps = 0.0"), "motion[1].eps", "greater than 0"),
    "eps negative": (_replace(GOOD, "eps = 0.01", "eps = -1"), "motion[1].eps", "greater"),
    "eps missing": (_replace(GOOD, "v = 0.5\neps = 0.01", "v = 0.5"), "motion[1]", "'eps'"),
    "eps on start": (_replace(GOOD, "v = 0.0", "v = 0.0\neps = 0.1"), "motion[0]", "'eps'"),
    "one motion": (GOOD.split("[[motion]]\nx = 1.0")[0], "motion", "at least two"),
    "no motions": ('description = "x"\n', "motion", "missing [[motion]]"),
    "single table": ("[motion]\nx = 0.0\n", "motion", "got a single [motion] table"),
    "not tables": ("motion = 5\n", "motion", "expected an array of [[motion]] tables, got 5"),
    "same point": (_replace(GOOD, MOTION_2, "x = 1.0\ny = 0.0"), "motion[2].x", "same point"),
    "unknown key": (_replace(GOOD, "v = 0.5", "v = 0.5\nvel = 1"), "motion[1]", "'vel'"),
    "unknown top key": ("speed = 1\n" + GOOD, "", "'speed'"),
    "negative v": (_replace(GOOD, "v = 0.5", "v = -0.5"), "motion[1].v", "at least 0"),
    "first v not 0": (_replace(GOOD, "v = 0.0", "v = 0.2"), "motion[0].v", "v = 0"),
    "last v not 0": (LAST_MOVING, "motion[2].v", "v = 0"),
    "not toml": ("[[motion]\n", "", "not valid TOML"),
}


@pytest.mark.parametrize("case", BAD, ids=list(BAD))
def test_bad_path_file_names_file_and_key(tmp_path: FilePath, case: str) -> None:
    text, key, words = BAD[case]
    file = tmp_path / "bad.toml"
    file.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_path(file)
    message = str(info.value)
    assert str(file) in message
    assert key in message
    assert words in message
    assert "\n" not in message


def test_missing_file_is_a_config_error(tmp_path: FilePath) -> None:
    with pytest.raises(ConfigError, match="no such file"):
        load_path(tmp_path / "nope.toml")


def test_good_file_loads(tmp_path: FilePath) -> None:
    file = tmp_path / "good.toml"
    file.write_text(GOOD)
    path = load_path(file)
    assert len(path.motions) == 3 and path.source == str(file)
    assert path.motions[0].eps_m == 0.0


def test_a_400_digit_integer_is_one_line_not_an_overflow(tmp_path: FilePath) -> None:
    file = tmp_path / "huge.toml"
    file.write_text(GOOD.replace("x = 1.0", "x = " + "9" * 400, 1))
    with pytest.raises(ConfigError, match=r"motion\[1\]\.x: must be finite") as info:
        load_path(file)
    assert str(file) in str(info.value) and "\n" not in str(info.value)
