"""The documents tell the truth: README.md, docs/architecture.md, docs/replay.md, docs/bringup.md,
docs/live.md.

Every `amr-hil ...` command line in them parses with the real parser, every `section.key` they
name is a config key, every repository path they name exists, and the tables of topics and exit
statuses match the code.
"""

from __future__ import annotations

import argparse
import dataclasses
import re
import shlex

import pytest
from helpers.paths import ROOT

from amr_hil.cli import COMMANDS, build_parser
from amr_hil.config import SECTIONS, Config, load_config
from amr_hil.log.topics import SCHEMAS, message_encoding, schema_name
from amr_hil.safety import StopReason

DOCS = (
    "README.md",
    "docs/architecture.md",
    "docs/replay.md",
    "docs/bringup.md",
    "docs/firmware.md",
    "docs/live.md",
    "docs/tuning.md",
    "docs/campaign.md",
    "docs/control.md",
)
OUTPUTS = ("logs/", "build/")
"""Paths the docs name as places a command writes to, not files of the repository."""


def _text(name: str) -> str:
    return (ROOT / name).read_text(encoding="utf-8")


def _command_lines() -> list[tuple[str, str]]:
    """(doc, command) for every `amr-hil ...` code span and every command in a sh block."""
    found = []
    for doc in DOCS:
        text = _text(doc)
        for span in re.findall(r"`(amr-hil [^`]+)`", text):
            found.append((doc, span))
        for block in re.findall(r"```sh\n(.*?)```", text, flags=re.S):
            for line in block.splitlines():
                line = line.split("#", 1)[0].strip()
                if line.startswith((".venv/bin/amr-hil ", "amr-hil ")):
                    found.append((doc, line.removeprefix(".venv/bin/")))
    return found


def _argv(command: str) -> list[str]:
    """The arguments of a documented command line: optional [...] parts kept, '...' dropped."""
    words = shlex.split(command.replace("[", " ").replace("]", " "))
    assert words[0] == "amr-hil"
    return [w.replace("<run>", "run") for w in words[1:] if w != "..."]


COMMAND_LINES = _command_lines()


def test_the_docs_show_every_subcommand() -> None:
    shown = {_argv(cmd)[0] for _, cmd in COMMAND_LINES}
    assert shown == set(COMMANDS)


@pytest.mark.parametrize(("doc", "command"), COMMAND_LINES)
def test_every_documented_command_line_parses(doc: str, command: str) -> None:
    argv = _argv(command)
    assert argv[0] in COMMANDS, f"{doc}: {command}: no such subcommand"
    if len(argv) == 1:
        return  # the bare name of a command in prose (`amr-hil replay` reads the log back)
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exit_:
        pytest.fail(f"{doc}: `{command}` does not parse (exit {exit_.code})")
    assert isinstance(args, argparse.Namespace)
    load_config(None, args.overrides)  # a --set names a real key with a valid value


def _config_keys() -> list[tuple[str, str, str]]:
    pattern = re.compile(rf"(?<![\w/.])({'|'.join(SECTIONS)})\.([a-z][a-z0-9_]*)\b(?![/.(])")
    found = []
    for doc in DOCS:
        prose = re.sub(r"```python\n.*?```", "", _text(doc), flags=re.S)  # `board.clock` there
        for section, key in pattern.findall(prose):
            if key not in ("py", "md", "toml", "mcap", "png"):
                found.append((doc, section, key))
    return found


CONFIG_KEYS = _config_keys()


def test_the_docs_name_config_keys() -> None:
    assert len(CONFIG_KEYS) > 10


@pytest.mark.parametrize(("doc", "section", "key"), CONFIG_KEYS)
def test_every_config_key_in_the_docs_exists(doc: str, section: str, key: str) -> None:
    fields = {f.name for f in dataclasses.fields(SECTIONS[section])}
    assert key in fields, f"{doc}: {section}.{key} is not a config key"


def _repo_paths() -> list[tuple[str, str]]:
    """Repository paths (from the root) and markdown link targets (from the doc's folder)."""
    tops = "amr_hil|drivers|firmware_sim|firmware|config|docs|bench|tests|logs|build"
    pattern = re.compile(rf"(?<![\w/.<-])((?:{tops})/[\w./-]*)")
    found = []
    for doc in DOCS:
        text = _text(doc)
        for target in re.findall(r"\]\(([^)#\s]+)\)", text):
            if "://" not in target:
                found.append((doc, str((ROOT / doc).parent.joinpath(target).relative_to(ROOT))))
        for path in pattern.findall(text):
            path = path.rstrip(".")
            if not path.startswith(OUTPUTS):
                found.append((doc, path))
    return sorted(set(found))


REPO_PATHS = _repo_paths()


def test_the_docs_name_paths() -> None:
    assert len(REPO_PATHS) > 10


@pytest.mark.parametrize(("doc", "path"), REPO_PATHS)
def test_every_path_in_the_docs_exists(doc: str, path: str) -> None:
    assert (ROOT / path).exists(), f"{doc}: {path} does not exist"


def test_every_file_in_the_architecture_tree_exists() -> None:
    block = re.search(r"```\n(firmware_sim/.*?)```", _text("docs/architecture.md"), flags=re.S)
    assert block is not None
    folder = None
    missing = []
    for line in block.group(1).splitlines():
        top = re.match(r"^(\w+)/\s", line)
        entry = re.match(r"^  (\S+\.py|\w+/)\s", line)
        if top:
            folder = top.group(1)
        elif entry:
            assert folder is not None
            if not (ROOT / folder / entry.group(1)).exists():
                missing.append(f"{folder}/{entry.group(1)}")
    assert not missing


def test_the_topic_table_matches_the_schemas() -> None:
    rows = re.findall(r"^\| (`/[^|]+) \| `([\w.]+)` \| (\w+) \|", _text("docs/replay.md"),
                      flags=re.M)  # fmt: skip
    documented = {}
    for topics, schema, encoding in rows:
        for topic in re.findall(r"`(/[\w/]+)`", topics):
            documented[topic] = (schema, encoding.lower())
    assert documented == {
        topic: (schema_name(topic), message_encoding(topic)) for topic in SCHEMAS
    }


def test_the_exit_status_table_matches_the_stop_reasons() -> None:
    text = _text("docs/bringup.md").split("## Exit status of `run` and `check`", 1)[1]
    statuses = {int(s) for row in re.findall(r"^\| ([\d, ]+) \|", text, flags=re.M)
                for s in row.split(",")}  # fmt: skip
    assert {reason.exit_status for reason in StopReason} | {2} == statuses
    assert StopReason.HANGUP.exit_status == 129
    assert StopReason.INTERRUPTED.exit_status == 130
    assert StopReason.TERMINATED.exit_status == 143


def test_the_defaults_the_docs_state() -> None:
    config = Config()
    assert config.board.watchdog_s == 0.2  # docs/bringup.md: "board.watchdog_s, 0.2 s"
    assert config.log.flush_period_s == 1.0  # docs/replay.md: "default 1 s"
    assert config.log.dir == "logs"  # README: `make run` leaves its log in logs/
    check = build_parser().parse_args(["check"])
    assert (check.speed, check.time_s) == (0.1, 1.0)  # docs/bringup.md: 0.1 m/s for 1 s
    compare = build_parser().parse_args(["compare", "a.mcap", "b.mcap"])
    assert compare.window == 0.5  # docs/replay.md: 0.5 s by default
    emulate = build_parser().parse_args(["emulate"])
    assert emulate.mode == "pty"


def test_make_run_and_make_test_do_what_the_readme_says() -> None:
    recipes: dict[str, list[str]] = {}
    target = None
    for line in _text("Makefile").splitlines():
        if line.startswith("\t") and target is not None:
            recipes[target].append(line.strip())
        else:
            match = re.match(r"^([\w$().\-/]+):", line)
            target = match.group(1) if match else None
            if target is not None:
                recipes[target] = []
    assert recipes["run"] == ["$(BIN)/amr-hil run"]
    assert recipes["test"] == ["$(BIN)/ruff check .", "$(BIN)/python -m pytest"]
    assert recipes["test-fast"] == [  # README: the tests but those marked realtime or slow
        "env -u PYTHONDONTWRITEBYTECODE $(BIN)/python -m pytest "
        '-m "not realtime and not slow" --hypothesis-profile=amr-hil-fast'
    ]
    # The C firmware's host library is built before the tests (README: make test).
    assert re.search(r"^test:.*\bfirmware-host\b", _text("Makefile"), flags=re.M)
    assert recipes["firmware-host"] == ["$(BIN)/python -m amr_hil_firmware_sim.c_firmware"]
    assert "pip install --quiet -e '.[test]'" in " ".join(recipes["$(BIN)/amr-hil"])


def test_every_emulator_plant_key_in_the_docs_exists() -> None:
    fields = {f.name for f in dataclasses.fields(SECTIONS["emulator"]().plant)}
    named = [
        (doc, key)
        for doc in DOCS
        for key in re.findall(r"emulator\.plant\.([a-z][a-z0-9_]*)", _text(doc))
    ]
    assert named
    assert [(doc, key) for doc, key in named if key not in fields] == []
