"""A command's config overlay (``identify``, ``calibrate``, ``tune``): to a file or stdout."""

from __future__ import annotations

from pathlib import Path

from amr_hil.errors import AmrHilError


def emit_overlay(text: str, out: Path | None) -> None:
    """A command's config overlay: written to ``out`` (said on stdout), else printed."""
    if out is None:
        print(text, end="")
        return
    try:
        out.write_text(text)
    except OSError as err:
        raise AmrHilError(f"--out {out}: cannot be written ({err.strerror})") from None
    print(f"overlay written to {out}")
