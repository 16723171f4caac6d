"""What a device call would send: the working tree's tracked and untracked-not-ignored files
plus the carried paths, against the device tool's 64 MiB limit (a call over it is refused,
after the machine may already have cost its start).

    python -m experiments.travel_size [CARRY ...]      # e.g. .whl .whl_mujoco

Prints the total and the largest folders, and exits 1 when the total is over the limit.
"""

from __future__ import annotations

import argparse
import collections
import os
import subprocess
import sys

LIMIT_BYTES = 64 * 2**20


def _git_files(root: str) -> list[str]:
    out = subprocess.run(
        ["git", "-C", root, "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        check=True, capture_output=True).stdout
    return sorted({p for p in out.decode().split("\0") if p})


def _walk(root: str, path: str) -> list[str]:
    full = os.path.join(root, path)
    if os.path.isfile(full):
        return [path]
    files = []
    for d, _, names in os.walk(full):
        files += [os.path.relpath(os.path.join(d, n), root) for n in names]
    return files


def travel_bytes(root: str, carry: list[str]) -> dict:
    """``{"total": bytes, "by_folder": {top-level folder: bytes}, "missing": [carry paths
    that do not exist]}`` for the repository at ``root``."""
    files = set(_git_files(root))
    missing = [c for c in carry if not os.path.exists(os.path.join(root, c))]
    for c in carry:
        if c not in missing:
            files |= set(_walk(root, c))
    by_folder = collections.Counter()
    total = 0
    for f in files:
        full = os.path.join(root, f)
        if not os.path.isfile(full) or os.path.islink(full):
            continue  # a deleted tracked file does not travel; a link travels as a link
        size = os.path.getsize(full)
        total += size
        parts = f.split(os.sep)
        by_folder[os.sep.join(parts[:2]) if len(parts) > 2 else parts[0]] += size
    return {"total": total, "by_folder": dict(by_folder), "missing": missing}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("carry", nargs="*", help="paths the call would carry")
    parser.add_argument("--root", default=".")
    args = parser.parse_args(argv)
    out = travel_bytes(args.root, args.carry)
    if out["missing"]:
        parser.error(f"carry paths not found: {out['missing']}")
    for folder, size in sorted(out["by_folder"].items(), key=lambda kv: -kv[1])[:8]:
        print(f"  {size / 2**20:7.1f} MiB  {folder}")
    ok = out["total"] <= LIMIT_BYTES
    print(f"{out['total'] / 2**20:.1f} MiB would travel (limit {LIMIT_BYTES / 2**20:.0f} MiB)"
          f"{'' if ok else ': OVER THE LIMIT, the call would be refused'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
