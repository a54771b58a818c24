# Two-command start: `make run` drives the robot on the emulated board, `make test` installs and tests.
# `make firmware-host` builds the C board firmware (firmware/) as the emulator's host library.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: run test test-fast lint install clean firmware firmware-host

$(BIN)/amr-hil: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'
	touch $@

install: $(BIN)/amr-hil

run: install
	$(BIN)/amr-hil run

# gcc builds firmware/core + firmware/ports/host into build/firmware-host/ (emulator.firmware = "c").
firmware-host: install
	$(BIN)/python -m amr_hil_firmware_sim.c_firmware

test: install firmware-host
	$(BIN)/ruff check .
	$(BIN)/python -m pytest

# The inner loop: everything but the real-time (subprocess, pty) and slow tests, with fewer
# hypothesis examples per property (profile amr-hil-fast, tests/conftest.py).
# The inner loop: bytecode is cached (an environment with PYTHONDONTWRITEBYTECODE=1 recompiles
# the tests and the package on every run, 2-3 s of collection).
test-fast: install firmware-host
	env -u PYTHONDONTWRITEBYTECODE $(BIN)/python -m pytest -m "not realtime and not slow" --hypothesis-profile=amr-hil-fast

# The ATmega2560 board firmware (firmware/ports/avr, docs/firmware.md): avr-gcc -Os, fails past
# 16 KB of flash or 1 KB of static RAM; needs the Debian packages gcc-avr and avr-libc.
firmware:
	$(MAKE) -C firmware/ports/avr

clean:
	rm -rf $(VENV) build *.egg-info
