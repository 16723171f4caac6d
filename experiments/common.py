"""What every benchmark and experiment script shares."""

from __future__ import annotations

import json
import math
import re


def write_result(result: dict, path: str | None) -> dict:
    """Write ``result`` as indented JSON to ``path`` (when given) and say so. The host's CPU
    model is added as ``host_cpu`` (XLA compiles CPU programs for it, so a CPU timing or
    number holds for that model only)."""
    from roca_jax.cli import finite_or_none, host_cpu

    result = {**result, "host_cpu": result.get("host_cpu", host_cpu())}
    if path:
        with open(path, "w") as f:
            # Strict JSON: a number that could not be had (NaN, infinite) is written as null,
            # which every JSON reader takes, where Python's NaN token is not JSON.
            json.dump(finite_or_none(result), f, indent=2, allow_nan=False)
        print(f"wrote {path}")
    return result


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


def matmul_flops(fn, *args, while_trips: int | None = None) -> float:
    """Floating-point operations of the matrix products and convolutions in one call of
    ``fn(*args)``, counted from its jaxpr: ``2 x (output elements) x (reduction length)``
    for each ``dot_general`` and ``conv_general_dilated``, a ``scan`` body times its length,
    the costlier branch of a ``cond``. Everything else (elementwise work, reductions) is left
    out. A ``while_loop``'s trip count is not in the jaxpr: its body counts ``while_trips``
    times (1 is XLA's own convention), and without ``while_trips`` it is refused. The
    jaxpr is counted as traced: a product whose result nothing uses still counts, where XLA
    would drop it.

    This is the count to hold a timing against the card's matmul rate. XLA's own counts are
    not: the GPU backend gives none for a lowered program, and the compiled program's count
    leaves out the products it hands to cuBLAS and cuDNN as custom calls (session 31: 14
    GFLOP for the paper-size update, whose products alone are hundreds). The jaxpr is the
    same on every backend, so the count made on a CPU holds for the GPU's program too."""
    return sum(matmul_flops_by_scope(fn, *args, while_trips=while_trips).values())


def matmul_flops_by_scope(fn, *args, while_trips: int | None = None) -> dict[str, float]:
    """:func:`matmul_flops`, split by where each product was traced: the module path of its
    name stack (``encoder/cnn/conv_3``, ``decoder/block_0/ffn_in``; flax modules name their
    scopes), with ``" (backward)"`` appended for the products of a gradient (JAX's
    ``transpose`` of the forward pass), costliest first. The values sum to
    :func:`matmul_flops`."""
    import jax

    counts: dict[str, float] = {}
    _count_products(jax.make_jaxpr(fn)(*args).jaxpr, while_trips, 1.0, counts)
    return dict(sorted(counts.items(), key=lambda kv: -kv[1]))


def _scope(eqn) -> str:
    """``transpose(jvp(Slate))/encoder/cnn/conv_3`` -> ``encoder/cnn/conv_3 (backward)``: the
    name stack without its transform-wrapped parts (those holding a parenthesis), marked
    backward when one of them is a ``transpose``."""
    stack = str(eqn.source_info.name_stack)
    parts = stack.split("/")
    backward = any(p.startswith("transpose(") for p in parts)
    path = "/".join(p for p in parts if "(" not in p) or "(top level)"
    return path + (" (backward)" if backward else "")


def _product_flops(eqn) -> float:
    if eqn.primitive.name == "dot_general":
        (lhs_contract, _), _ = eqn.params["dimension_numbers"]
        lhs = eqn.invars[0].aval.shape
        reduction = math.prod(lhs[d] for d in lhs_contract)
        return 2.0 * math.prod(eqn.outvars[0].aval.shape) * reduction
    # Each output element of a convolution sums over the kernel's input features and window:
    # the kernel's size over its output features (also for grouped convolutions, whose kernel
    # holds the features of one group, and for the weight gradient's batch-grouped form).
    rhs = eqn.invars[1].aval.shape
    out_features = rhs[eqn.params["dimension_numbers"].rhs_spec[0]]
    return 2.0 * math.prod(eqn.outvars[0].aval.shape) * math.prod(rhs) / out_features


def _count_products(jaxpr, while_trips: int | None, times: float,
                    counts: dict[str, float]) -> None:
    for eqn in jaxpr.eqns:
        name = eqn.primitive.name
        if name in ("dot_general", "conv_general_dilated"):
            key = _scope(eqn)
            counts[key] = counts.get(key, 0.0) + times * _product_flops(eqn)
        elif name == "while" and while_trips is None:
            raise ValueError("matmul_flops cannot count a while_loop: its jaxpr has no trip "
                             "count (pass while_trips, or write the loop as lax.scan or a "
                             "fori_loop with static bounds)")
        elif name == "cond":
            branches = []
            for b in eqn.params["branches"]:
                branch: dict[str, float] = {}
                _count_products(b.jaxpr, while_trips, times, branch)
                branches.append(branch)
            for key, value in max(branches, key=lambda c: sum(c.values())).items():
                counts[key] = counts.get(key, 0.0) + value
        else:
            trips = {"scan": eqn.params.get("length"), "while": while_trips}.get(name, 1)
            for sub in _sub_jaxprs(eqn.params):
                _count_products(sub, while_trips, times * trips, counts)


def _sub_jaxprs(params: dict):
    """The jaxprs an equation carries in its parameters (a ``pjit``'s, a ``scan``'s body, a
    custom derivative's function), found by type so that no private JAX helper is needed."""
    from jax.extend.core import ClosedJaxpr, Jaxpr

    for value in params.values():
        for v in value if isinstance(value, (tuple, list)) else (value,):
            if isinstance(v, ClosedJaxpr):
                yield v.jaxpr
            elif isinstance(v, Jaxpr):
                yield v


#: Instructions of a compiled program that launch no kernel of their own: structure, and
#: operations on buffers' names rather than their contents.
_NO_KERNEL = {"parameter", "constant", "get-tuple-element", "tuple", "bitcast", "while",
              "conditional", "call", "after-all", "partition-id", "replica-id",
              "opt-barrier", "add-dependency"}
_HEADER = re.compile(r"^(ENTRY )?%?([\w.\-]+) .*\{\s*$")
_OPCODE = re.compile(r"=\s.*?([a-z][a-z0-9\-]*)\(")
_CONTROL = re.compile(r"\b(?:body|condition|true_computation|false_computation)=%?([\w.\-]+)")
_BRANCHES = re.compile(r"branch_computations=\{([^}]*)\}")


def kernel_ops(hlo_text: str) -> dict[str, int]:
    """Instructions of a compiled XLA program (``compiled.as_text()``) that run as kernels,
    by opcode: those of the entry computation and of the computations it reaches through
    control flow (a ``while``'s body and condition, a ``conditional``'s branches, a ``call``),
    each counted once however often a loop runs it, except structural ones
    (:data:`_NO_KERNEL`). What a ``fusion`` or a reduction calls is the kernel's inside and is
    not counted. On a GPU each counted instruction is about one kernel launch (a ``fusion``, a
    cuBLAS or cuDNN ``custom-call``, a ``copy``), so ``total`` against a call's time says
    how long the kernels are on average."""
    computations: dict[str, list[str]] = {}
    entry, current = None, None
    for line in hlo_text.splitlines():
        if current is None:
            m = _HEADER.match(line)
            if m and not line.startswith(("HloModule", " ")):
                current = m.group(2)
                computations[current] = []
                if m.group(1):
                    entry = current
        elif line.startswith("}"):
            current = None
        else:
            computations[current].append(line)
    if entry is None:
        raise ValueError("no ENTRY computation in the HLO text")
    counts: dict[str, int] = {}
    seen, todo = set(), [entry]
    while todo:
        name = todo.pop()
        if name in seen or name not in computations:
            continue
        seen.add(name)
        for line in computations[name]:
            m = _OPCODE.search(line)
            if not m:
                continue
            op = m.group(1)
            todo += _CONTROL.findall(line)
            for group in _BRANCHES.findall(line):
                todo += [b.strip().lstrip("%") for b in group.split(",") if b.strip()]
            if op == "call":
                todo += re.findall(r"to_apply=%?([\w.\-]+)", line)
            if op not in _NO_KERNEL:
                counts[op] = counts.get(op, 0) + 1
    return dict(sorted(counts.items(), key=lambda kv: -kv[1])) | {"total": sum(counts.values())}


def slate_run_parser(description: str, min_frames: int = 1):
    """The arguments of a diagnostic over SLATE run folders and their held-out frames:
    ``--run-dirs`` (default: the Navigation5x5 paper checkpoint), ``--frames``, ``--data-root``
    and ``--out``. Returns ``(parser, parse)``; ``parse(argv)`` checks ``--frames`` against
    ``min_frames``."""
    import argparse
    import os

    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--run-dirs", nargs="+", default=None,
                        help="SLATE run folders (default: the Navigation5x5 paper checkpoint)")
    parser.add_argument("--frames", type=int, default=256,
                        help="held-out frames (a set of this size, collected when absent)")
    parser.add_argument("--data-root", default=os.path.join("data", "slate"))
    parser.add_argument("--out", default=None)

    def parse(argv):
        args = parser.parse_args(argv)
        if args.frames < min_frames:
            parser.error(f"--frames={args.frames} must be at least {min_frames}")
        return args

    return parser, parse


def slate_runs_with_masks(parser, args):
    """For each of ``args.run_dirs`` (or the Navigation5x5 paper checkpoint): ``(run_dir,
    config, params, frames, masks)`` with the first ``args.frames`` held-out frames and their
    object-id masks (numpy; collected when absent). A task whose frames have no masks stops
    ``parser`` with an error naming the run."""
    import dataclasses

    import numpy as np

    from roca_jax.pretrain import find_checkpoint, load_params, load_val_frames

    for run_dir in args.run_dirs or [find_checkpoint("navigation5x5", "paper")]:
        config, params = load_params(run_dir)
        config = dataclasses.replace(config, val_frames=args.frames)
        data = load_val_frames(config, args.data_root)
        if data.masks is None:
            parser.error(f"{run_dir}: the held-out frames of {config.task} have no "
                         "object-id masks")
        yield run_dir, config, params, np.asarray(data.frames), np.asarray(data.masks)


def masks_at_resolution(masks, resolution: int):
    """Object ids ``masks [N, H, W]`` taken to ``[N, resolution, resolution]`` by nearest
    neighbour (numpy): the ids of an encoder's pixel grid."""
    import numpy as np

    masks = np.asarray(masks)
    rows = (np.arange(resolution) * masks.shape[1]) // resolution
    cols = (np.arange(resolution) * masks.shape[2]) // resolution
    return masks[:, rows][:, :, cols]
