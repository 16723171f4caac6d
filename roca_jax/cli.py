"""What the command lines (``train``, ``pretrain``) share."""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import os
import platform

import jax

#: The XLA flag that makes GPU programs deterministic: no atomics-based reductions or
#: scatters, and autotuning limited to deterministic kernels.
DETERMINISTIC_GPU_FLAG = "--xla_gpu_deterministic_ops=true"


def request_gpu_determinism(deterministic: bool = True) -> bool:
    """Ask XLA:GPU for programs that give the same numbers run after run (the same seed and
    config on the same card): appends :data:`DETERMINISTIC_GPU_FLAG` to ``XLA_FLAGS``.

    Without it, two pre-training runs of one config on one H200 ended far apart (FG-ARI 0.61
    and 0.55 after 20k steps, NOTES "Two more paper-size SLATE runs on the GPU"). XLA reads
    the flag when it starts its backends, at a process's first computation, so the command
    lines call this first thing. Returns whether the process's programs will be
    deterministic: False with ``deterministic=False``, when ``XLA_FLAGS`` already sets
    ``xla_gpu_deterministic_ops`` otherwise (the user's choice is kept), or when the backends
    were started before the call (``main`` called inside a process that had computed: tests).
    CPU programs are deterministic either way."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_gpu_deterministic_ops" in flags:
        return "xla_gpu_deterministic_ops=true" in flags.replace(" ", "")
    if not deterministic:
        return False
    from jax._src import xla_bridge  # no public way to ask whether backends started

    if xla_bridge.backends_are_initialized():
        return False
    os.environ["XLA_FLAGS"] = f"{flags} {DETERMINISTIC_GPU_FLAG}".strip()
    return True


def host_cpu(cpuinfo: str = "/proc/cpuinfo") -> str:
    """The host CPU's model name (the first ``model name`` line of ``cpuinfo``), else
    :func:`platform.processor`, else ``"unknown"``. Run folders record it: XLA compiles CPU
    programs for the host's instruction set, so the same seed and config give other numbers
    on another CPU model (NOTES "On another CPU")."""
    try:
        with open(cpuinfo) as f:
            for line in f:
                key, _, value = line.partition(":")
                if key.strip() == "model name" and value.strip():
                    return value.strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def finite_or_none(x):
    """``x`` with every non-finite float (NaN, infinite) in its dicts, lists and tuples made
    None, for strict JSON (``json.dump(..., allow_nan=False)``): Python's NaN token is not JSON,
    and null is what every reader takes for a number that could not be had."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: finite_or_none(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [finite_or_none(v) for v in x]
    return x


def read_run_config(run_dir: str) -> dict:
    """The JSON object in a run folder's ``config.json``, with its ``config`` entry (the
    saved training or SLATE config); the callers check first that the file exists, each with
    its own message. Raises ``ValueError`` naming the file when it is not such an object (a
    damaged or foreign file, perhaps from someone else's run)."""
    path = os.path.join(run_dir, "config.json")
    try:
        with open(path) as f:
            saved = json.load(f)
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{path} is not valid JSON ({err}); is it damaged?") from err
    if not isinstance(saved, dict) or not isinstance(saved.get("config"), dict):
        raise ValueError(f"{path} is not a run's config: it has no 'config' object")
    return saved


def add_nondeterministic_argument(parser, benchmark: bool = False) -> None:
    """``--nondeterministic``, the opt-out of :func:`request_gpu_determinism`, for a command
    line (``benchmark``: one that times programs rather than training)."""
    if benchmark:
        help_text = ("time XLA:GPU's faster nondeterministic kernels instead of the "
                     "deterministic programs the command lines run by default")
    else:
        help_text = ("let XLA:GPU pick faster kernels that are not deterministic (by default "
                     "GPU programs are: the same seed and config give the same numbers on "
                     "the same card)")
    parser.add_argument("--nondeterministic", action="store_true", help=help_text)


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


def parse_sweep(items: list[str], config_cls, parser_error) -> dict[str, list]:
    """``["lr_value=1e-4,3e-4"]`` -> ``{"lr_value": [1e-4, 3e-4]}``: repeated ``--sweep``
    over the numeric fields of the config class ``config_cls`` (``TrainConfig``,
    ``SlateConfig``), checked; ``parser_error(message)`` is called on bad input."""
    fields = {f.name: f for f in dataclasses.fields(config_cls)}
    sweepable = [n for n, f in fields.items() if f.metadata.get("pytree_node", True)]
    sweep = {}
    for item in items:
        field, sep, values = item.partition("=")
        if not sep or not values:
            parser_error(f"--sweep {item!r}: expected FIELD=V1,V2,...")
        if field not in fields:
            parser_error(f"--sweep {item!r}: unknown config field {field!r}; known: "
                         f"{', '.join(sorted(fields))}")
        if field not in sweepable:
            parser_error(f"--sweep {item!r}: {field} fixes shapes or loop lengths, so it "
                         "cannot vary inside one program; sweepable fields: "
                         + ", ".join(sweepable))
        parsed = [parse_value(v) for v in values.split(",")]
        bad = [v for v in parsed if not isinstance(v, int | float) or isinstance(v, bool)]
        if bad:
            parser_error(f"--sweep {item!r}: values {bad} are not numbers")
        if field in sweep:
            parser_error(f"--sweep names {field} twice")
        sweep[field] = parsed
    return sweep


def sweep_members(config, sweep: dict[str, list], num_seeds: int, first_seed: int):
    """Every (grid point, seed) pair: ``(configs, seeds, points)``, grid points outermost, so
    all points share the same seeds. ``config`` is any config with ``replace`` and
    ``validate``."""
    points = [dict(zip(sweep, values, strict=True))
              for values in itertools.product(*sweep.values())] or [{}]
    members = [(point, first_seed + s) for point in points for s in range(num_seeds)]
    configs = [config.replace(**point).validate() for point, _ in members]
    return configs, [seed for _, seed in members], [point for point, _ in members]


def claim_run_dir(run_dir: str, overwrite: bool, run_files: tuple[str, ...], error) -> None:
    """Check the folder a fresh run (no ``--resume``) will write into. One that already holds
    a run (its ``config.json`` or ``checkpoints/``) is refused through ``error``, naming the
    three ways on: ``--resume``, ``--overwrite``, another ``--run-dir``. Without the refusal
    the new run's files would mix with the old run's checkpoints, and a later ``--resume``
    could restore the old run's state under the new config. With ``overwrite`` the names in
    ``run_files`` (what a run writes) are removed from the folder, and nothing else."""
    import shutil

    if not any(os.path.exists(os.path.join(run_dir, name))
               for name in ("config.json", "checkpoints")):
        return
    if not overwrite:
        error(f"{run_dir} already holds a run; pass --resume to continue it, --overwrite to "
              "start afresh, or --run-dir for another folder")
    for name in run_files:
        path = os.path.join(run_dir, name)
        if os.path.isdir(path):
            shutil.rmtree(path)
        elif os.path.exists(path):
            os.remove(path)
