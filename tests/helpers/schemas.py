"""The topics' JSON Schemas checked with ``jsonschema`` (draft 2020-12), for test doubles."""

from __future__ import annotations

from collections.abc import Mapping
from functools import cache
from typing import Any

from jsonschema import Draft202012Validator

from amr_hil.log import topics


@cache
def _validator(topic: str) -> Draft202012Validator:
    schema = topics.SCHEMAS[topic]
    Draft202012Validator.check_schema(schema)
    return Draft202012Validator(schema)


def problems(topic: str, message: Mapping[str, Any]) -> list[str]:
    """What is wrong with ``message`` as a ``topic`` message, one line each; [] if valid."""
    if topic not in topics.SCHEMAS:
        return [f"unknown topic {topic!r}"]
    errors = _validator(topic).iter_errors(dict(message))
    return [f"{topic} {'.'.join(map(str, e.absolute_path))}: {e.message}" for e in errors]
