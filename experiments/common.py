"""What every benchmark and experiment script shares."""

from __future__ import annotations

import json


def write_result(result: dict, path: str | None) -> dict:
    """Write ``result`` as indented JSON to ``path`` (when given) and say so."""
    if path:
        with open(path, "w") as f:
            json.dump(result, f, indent=2)
        print(f"wrote {path}")
    return result
