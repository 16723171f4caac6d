"""What every benchmark and experiment script shares."""

from __future__ import annotations

import json
import math


def write_result(result: dict, path: str | None) -> dict:
    """Write ``result`` as indented JSON to ``path`` (when given) and say so. The host's CPU
    model is added as ``host_cpu`` (XLA compiles CPU programs for it, so a CPU timing or
    number holds for that model only)."""
    from roca_jax.cli import host_cpu

    result = {**result, "host_cpu": result.get("host_cpu", host_cpu())}
    if path:
        with open(path, "w") as f:
            # Strict JSON: a number that could not be had (NaN, infinite) is written as null,
            # which every JSON reader takes, where Python's NaN token is not JSON.
            json.dump(_finite_or_none(result), f, indent=2, allow_nan=False)
        print(f"wrote {path}")
    return result


def _finite_or_none(x):
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _finite_or_none(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite_or_none(v) for v in x]
    return x


def cost_counts(cost) -> tuple[float, float]:
    """``(FLOP, bytes accessed)`` from a jitted program's ``cost_analysis()`` (a dict, a list
    of one dict, or None where the backend gives no count); NaN for a count that is missing."""
    cost = (cost[0] if isinstance(cost, list) else cost) or {}
    return (float(cost.get("flops", float("nan"))),
            float(cost.get("bytes accessed", float("nan"))))


def time_call(fn, *args, repeats: int) -> tuple[float, float]:
    """``(seconds of the first call, compile included; median seconds of ``repeats`` more)``,
    each call waited for with ``jax.block_until_ready``."""
    import statistics
    import time

    import jax

    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return first, statistics.median(times)
