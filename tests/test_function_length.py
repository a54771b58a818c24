"""No function or method in the packages is over 80 lines (issue 14), with one exception.

A function's length is its ``def`` line to its last line (``ast``'s ``lineno`` to
``end_lineno``: docstring and comments count, decorators do not); nested functions and methods
are measured on their own and count in their parent too.
"""

from __future__ import annotations

import ast
import functools
from collections.abc import Iterator

from helpers.paths import ROOT

FOLDERS = ("amr_hil", "drivers", "firmware_sim")
MAX_LINES = 80
EXEMPT = {("firmware_sim/chip.py", "Lm629Chip.sample")}
"""The chip model's sample step (issue 14: its trajectory and filter steps are inlined by hand,
for speed)."""


def _functions(tree: ast.AST, prefix: str = "") -> Iterator[tuple[str, int]]:
    """(qualified name, length in lines) of every function and method under ``tree``."""
    for node in ast.iter_child_nodes(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            name = f"{prefix}{node.name}"
            if not isinstance(node, ast.ClassDef):
                yield name, (node.end_lineno or node.lineno) - node.lineno + 1
            yield from _functions(node, f"{name}.")
        else:
            yield from _functions(node, prefix)


@functools.cache
def _measured() -> dict[tuple[str, str], int]:
    lengths: dict[tuple[str, str], int] = {}
    for folder in FOLDERS:
        for file in sorted((ROOT / folder).rglob("*.py")):
            where = file.relative_to(ROOT).as_posix()
            for name, lines in _functions(ast.parse(file.read_text(encoding="utf-8"))):
                lengths[(where, name)] = lines
    return lengths


def test_no_function_is_over_80_lines() -> None:
    too_long = sorted(
        f"{where} {name}: {lines} lines"
        for (where, name), lines in _measured().items()
        if lines > MAX_LINES and (where, name) not in EXEMPT
    )
    assert not too_long, f"over {MAX_LINES} lines (split them into steps): {too_long}"


def test_the_exemption_names_a_function_that_exists() -> None:
    lengths = _measured()
    assert not EXEMPT - set(lengths), sorted(EXEMPT - set(lengths))


def test_the_measure_counts_def_to_last_line() -> None:
    source = (
        "class A:\n    @staticmethod\n    def f():\n        def g():\n            pass\n\n"
        "        return g\n"
    )
    assert dict(_functions(ast.parse(source))) == {"A.f": 5, "A.f.g": 2}
