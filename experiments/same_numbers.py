"""Whether two training runs logged the same numbers: the determinism check between runs.

    python -m experiments.same_numbers RUN_A RUN_B [--chunks N] [--ignore FIELD ...]
        [--shared-fields] [--out FILE.json]

It reads both runs' ``metrics.jsonl`` (``roca_jax.train`` run folders, or the folders
``experiments/results/`` keeps of them) and compares, for every evaluation (``chunk``) up to
``--chunks`` (default: every one both runs reached) and every seed, each logged number for
exact equality. It prints how many rows and fields agree and the first differences, writes
that as JSON with ``--out``, and exits with 1 when anything differs, 0 when everything is the
same, 2 when there is nothing to compare and 3 when the runs' saved configs (``config.json``:
the training config, the seeds) differ, which makes equal numbers no requirement. The same
config and seed on the same kind of card must give the same numbers (the project's
determinism rule); two runs made on different machines of one kind also test that their
compilations chose the same kernels.

A field one run logs and the other does not counts as a difference, unless
``--shared-fields``: then only the fields both rows have are compared, and the others are
listed (``fields_in_one_run``). That is the check of a committed run against a rerun by newer
code that logs more (new evaluation metrics leave the old ones' numbers as they were).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys


def read_rows(run_dir: str) -> dict[tuple, dict]:
    """``(chunk, seed, n) -> row`` of ``run_dir/metrics.jsonl``: ``n`` numbers the rows of one
    evaluation and seed in the order they were written, which is a sweep's grid points."""
    path = os.path.join(run_dir, "metrics.jsonl")
    if not os.path.exists(path):
        raise FileNotFoundError(f"{run_dir!r} has no metrics.jsonl")
    rows = {}
    with open(path) as f:
        for number, line in enumerate(f, 1):
            if not line.strip():
                continue
            try:
                row = json.loads(line)
            except json.JSONDecodeError as err:
                raise ValueError(f"{path} line {number} is not JSON ({err})") from err
            n = 0
            while (row.get("chunk"), row.get("seed"), n) in rows:
                n += 1
            rows[(row.get("chunk"), row.get("seed"), n)] = row
    return rows


def config_differences(run_a: str, run_b: str) -> dict:
    """``field -> (a's value, b's value)`` where the two runs' saved training configs differ
    (``config.json``'s ``config``, seeds and first seed); empty when either has none."""
    saved = []
    for run in (run_a, run_b):
        path = os.path.join(run, "config.json")
        if not os.path.exists(path):
            return {}
        with open(path) as f:
            try:
                data = json.load(f)
            except json.JSONDecodeError as err:
                raise ValueError(f"{path} is not valid JSON ({err})") from err
        saved.append({**data.get("config", {}), "seeds": data.get("seeds"),
                      "first_seed": data.get("first_seed")})
    a, b = saved
    return {k: (a.get(k), b.get(k)) for k in sorted(a.keys() | b.keys()) if a.get(k) != b.get(k)}


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def compare(a: dict, b: dict, chunks: int | None = None, ignore=(),
            shared_fields: bool = False) -> dict:
    """Field-by-field comparison of the rows both runs have (up to evaluation ``chunks``);
    with ``shared_fields``, of the fields both rows have."""
    keys = sorted(k for k in a.keys() & b.keys() if chunks is None or k[0] <= chunks)
    differences, fields, one_sided = [], 0, set()
    for key in keys:
        names = a[key].keys() | b[key].keys()
        if shared_fields:
            one_sided |= names - (a[key].keys() & b[key].keys())
            names = a[key].keys() & b[key].keys()
        for name in sorted(names):
            if name in ignore:
                continue
            fields += 1
            x, y = a[key].get(name), b[key].get(name)
            if not _same(x, y):
                differences.append({"chunk": key[0], "seed": key[1], "field": name,
                                    "a": x, "b": y})
    return {"rows": len(keys), "fields": fields, "different": len(differences),
            "only_in_a": len([k for k in a if k not in b and (chunks is None or k[0] <= chunks)]),
            "only_in_b": len([k for k in b if k not in a and (chunks is None or k[0] <= chunks)]),
            "fields_in_one_run": sorted(one_sided), "differences": differences}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_a")
    parser.add_argument("run_b")
    parser.add_argument("--chunks", type=int, default=None,
                        help="compare evaluations 1..N only (default: all both runs have)")
    parser.add_argument("--ignore", nargs="*", default=[], metavar="FIELD")
    parser.add_argument("--shared-fields", action="store_true",
                        help="compare only the fields both runs log (newer code may log more)")
    parser.add_argument("--show", type=int, default=10, help="differences printed")
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    if args.chunks is not None and args.chunks < 1:
        parser.error(f"--chunks={args.chunks} must be at least 1")
    try:
        result = compare(read_rows(args.run_a), read_rows(args.run_b), args.chunks,
                         set(args.ignore), args.shared_fields)
        configs = config_differences(args.run_a, args.run_b)
    except (FileNotFoundError, ValueError) as err:
        parser.error(str(err))
    result.update(run_a=args.run_a, run_b=args.run_b, chunks=args.chunks,
                  config_differences={k: list(v) for k, v in configs.items()})
    if configs:
        # Different settings may rightly give different numbers: no determinism verdict.
        print("the runs' configs differ, so their numbers need not agree: " + ", ".join(
            f"{k} {a!r} against {b!r}" for k, (a, b) in configs.items()))
        verdict = 3
    elif result["rows"] == 0:
        print(f"no evaluation is in both {args.run_a} and {args.run_b}"
              + (f" up to {args.chunks}" if args.chunks else ""))
        verdict = 2
    elif result["different"] == 0:
        print(f"the same numbers: {result['rows']} rows, {result['fields']} fields"
              + (f" (logged by one run only: {', '.join(result['fields_in_one_run'])})"
                 if result["fields_in_one_run"] else ""))
        verdict = 0
    else:
        print(f"different: {result['different']} of {result['fields']} fields in "
              f"{result['rows']} rows")
        for d in result["differences"][:args.show]:
            print(f"  evaluation {d['chunk']}, seed {d['seed']}, {d['field']}: {d['a']!r} "
                  f"against {d['b']!r}")
        verdict = 1
    if args.out:
        with open(args.out, "w") as f:
            json.dump({**result, "verdict": ["same", "different", "nothing to compare",
                                             "configs differ"][verdict]}, f, indent=2)
    return verdict


if __name__ == "__main__":
    sys.exit(main())
