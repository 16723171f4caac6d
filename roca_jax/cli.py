"""What the command lines (``train``, ``pretrain``) share."""

from __future__ import annotations

import json

import jax


def parse_value(text: str):
    """A JSON value (number, bool, list, quoted string) or else the text itself."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def parse_overrides(items: list[str], error) -> dict:
    """``["gamma=0.9", ...]`` from repeated ``--set`` -> ``{"gamma": 0.9, ...}``."""
    overrides = {}
    for item in items:
        if "=" not in item:
            error(f"--set {item!r}: expected FIELD=VALUE")
        field, value = item.split("=", 1)
        overrides[field] = parse_value(value)
    return overrides


def default_preset(preset: str | None) -> str:
    """``preset``, or ``quick`` on a CPU and ``paper`` on an accelerator (said aloud)."""
    if preset is None:
        preset = "quick" if jax.default_backend() == "cpu" else "paper"
        print(f"no --preset given: using '{preset}' on {jax.default_backend()}")
    return preset
