"""Write ``experiments/results/INDEX.md``: one row per result in ``experiments/results/``, so
that the next person finds a run, a benchmark or a figure without reading 4,000 lines of notes:

    python -m experiments.results_index            # (re)write INDEX.md
    python -m experiments.results_index --check    # exit 1 if an entry is missing from it

A row gives the entry's path, its device (``record.json``, ``config.json``, ``card*.txt`` or a
JSON file's own ``device``), its date and issue where recorded, what it is (``record.json``'s
``what``; otherwise read from the run's or SLATE's config), its last headline number (greedy
success, or return where a task has no success, as mean over seeds; held-out FG-ARI for a SLATE
run) and the section of ``NOTES.md`` that first names it. The folders inside a folder (the runs
of a group such as ``object_reaching_pixels_paper_1M/``) get a row each, one level down.

Nothing here is hand-kept: the index is rebuilt from the files. ``--check`` (run by the tests)
fails when a result was added without rebuilding it, naming the entries it lacks.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys

from experiments.compare_runs import summarise

RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")
#: Files of ``experiments/results/`` that are not results.
NOT_RESULTS = {"NOTES.md", "DEVICE_LOG.md", "INDEX.md"}
#: Folders inside a run folder that are parts of it, not results (and mostly not committed).
RUN_PARTS = {"policy", "checkpoints", "tb"}


def _load_json(path: str):
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, ValueError):
        return None


def short_device(text: str | None) -> str:
    """'NVIDIA H100 80GB HBM3 (81559 MiB ...)' -> 'H100' (every card named, for runs merged
    from several); any CPU wording -> 'CPU'."""
    if not text:
        return "-"
    t = str(text)
    cards = [card for card in ("A100", "H100", "H200") if card in t]
    if cards:
        return ", ".join(cards)
    if "cpu" in t.lower():
        return "CPU"
    return t.split("(")[0].strip()[:24] or "-"


def _card_device(folder: str) -> str | None:
    """The GPU named by a ``card*.txt`` that ``gpu_call.sh`` returned with the run."""
    for name in sorted(os.listdir(folder)):
        if name.startswith("card") and name.endswith(".txt"):
            with open(os.path.join(folder, name)) as f:
                for line in f:
                    if "NVIDIA" in line:
                        return line
    return None


def _one_line(text, limit: int = 150) -> str:
    """The first sentence of ``text`` (cut at a '. ' or '; ' outside parentheses), at most
    ``limit`` characters, safe in a table cell."""
    t = " ".join(str(text).split()).replace("|", "/")
    depth = 0
    for i, ch in enumerate(t[:limit]):
        depth += {"(": 1, ")": -1}.get(ch, 0)
        if depth == 0 and ch in ".;" and t[i + 1 : i + 2] == " ":
            word = t[:i].rsplit(" ", 1)[-1]
            if ch == ";" or ("." not in word and len(word) > 1):  # not "e.g.", "i.e.", "A."
                t = t[:i]
                break
    return t if len(t) <= limit else t[: limit - 3].rstrip() + "..."


def _describe_config(cfg: dict) -> str:
    """What a ``config.json`` of ``roca_jax.train`` or ``roca_jax.pretrain`` says the run was."""
    inner = cfg.get("config", {})
    if "resolution" in inner:  # SLATE pre-training
        steps = inner.get("steps")
        return (
            f"SLATE pre-training, {inner.get('task')}, {cfg.get('preset', '?')} preset, "
            f"{inner.get('num_slots')} slots x {inner.get('slot_size')}, "
            f"{inner.get('resolution')} px" + (f", {steps:,} steps" if steps else "")
        )
    algo = inner.get("algo", "roca")
    seeds = cfg.get("seeds", 1)
    first = cfg.get("first_seed", 0)
    seed_text = f"seed {first}" if seeds == 1 else f"{seeds} seeds from {first}"
    if cfg.get("seed_list"):
        seed_text = "seeds " + ", ".join(str(s) for s in cfg["seed_list"]) + " (merged)"
    steps = inner.get("total_steps")
    return (
        f"{algo}, {inner.get('task')}, obs {inner.get('obs_mode', '?')}, {seed_text}"
        + (f", {steps:,} steps" if steps else "")
        + (f", gamma {inner['gamma']}" if inner.get("gamma", 0.99) != 0.99 else "")
    )


def headline(folder: str) -> str:
    """The last evaluation's headline number of a run folder's ``metrics.jsonl``."""
    path = os.path.join(folder, "metrics.jsonl")
    if not os.path.exists(path):
        return "-"
    try:
        with open(path) as f:
            rows = [json.loads(line) for line in f if line.strip()]
    except ValueError:
        return "unreadable metrics"
    ari = [r for r in rows if "fg_ari" in r]
    if ari:
        return f"FG-ARI {ari[-1]['fg_ari']:.3f} at {ari[-1].get('step', '?'):,}"
    evals = [r for r in rows if "eval_return" in r and "env_steps" in r]
    if not evals:
        return "-"
    key = "eval_success" if all("eval_success" in r for r in evals) else "eval_return"
    final = summarise(evals, key)
    name = "success" if key == "eval_success" else "return"
    seeds = final["seeds"]
    return (f"{name} {final['final_mean']:.3f} at {int(final['final_step']):,} "
            f"({seeds} seed{'s' if seeds > 1 else ''})")


def notes_sections(notes: str) -> list[tuple[str, str]]:
    """``(heading, text)`` of every ``##``/``###`` section of NOTES.md, in order."""
    found = list(re.finditer(r"^(##|###) (.+)$", notes, re.M))
    ends = [m.start() for m in found[1:]] + [len(notes)]
    return [
        (m.group(2).strip(), notes[m.start() : end]) for m, end in zip(found, ends, strict=True)
    ]


def first_section(sections: list[tuple[str, str]], entry: str) -> str:
    """The heading of the first NOTES section that names ``entry``: by its path, or, for a
    folder inside another, by its own name in backticks in a section that names the other."""
    name = entry.rstrip("/")
    for heading, text in sections:
        if entry.endswith("/"):
            found = name + "/" in text or f"`{name}`" in text
            if not found and "/" in name:
                group, base = name.split("/", 1)
                found = group + "/" in text and f"`{base}/" in text
        else:
            found = name in text
        if found:
            return _one_line(heading, 90)
    return "-"


def describe(root: str, entry: str) -> dict:
    """One row of the index for ``entry`` (relative to ``root``)."""
    path = os.path.join(root, entry)
    row = {"entry": entry, "device": "-", "date": "-", "issue": "-", "what": "-", "last": "-"}
    if os.path.isdir(path):
        record = _load_json(os.path.join(path, "record.json")) or {}
        config = _load_json(os.path.join(path, "config.json")) or {}
        comparison = _load_json(os.path.join(path, "comparison.json"))
        row["device"] = short_device(
            record.get("device")
            or config.get("device")
            or " ".join(map(str, config.get("devices") or []))
            or _card_device(path)
        )
        row["date"] = str(record.get("date", "-"))[:10]
        row["issue"] = str(record.get("issue", "-"))
        if record.get("what"):
            row["what"] = _one_line(record["what"])
        elif config:
            row["what"] = _describe_config(config)
        elif isinstance(comparison, dict):
            md = os.path.join(path, "comparison.md")
            title = open(md).readline().strip() if os.path.exists(md) else ""
            runs = comparison.get("runs") or []
            row["what"] = _one_line(
                f"{comparison.get('metric', '?')} of {len(runs)} runs (`compare_runs`)"
                + (f": {title}" if title else "")
            )
        elif os.path.exists(os.path.join(path, "comparison.png")):
            row["what"] = "comparison figure"
        row["last"] = headline(path)
    else:
        data = _load_json(path) if entry.endswith(".json") else None
        if isinstance(data, dict):
            row["device"] = short_device(data.get("device") or data.get("platform"))
            row["date"] = str(data.get("date", "-"))[:10]
            row["issue"] = str(data.get("issue", "-"))
            what = (
                data.get("what") or data.get("benchmark") or data.get("command") or data.get("note")
            )
            row["what"] = _one_line(what) if what else "-"
        else:
            row["what"] = {".png": "figure", ".txt": "text output", ".md": "notes"}.get(
                os.path.splitext(entry)[1], "file"
            )
    return row


def entries(root: str) -> list[str]:
    """Every result under ``root``: its files and folders, and the folders one level down (the
    runs of a grouping folder, the arms of a run folder's experiment), but not a run's own
    ``policy/``, ``checkpoints/`` or ``tb/``."""
    out = []
    for name in sorted(os.listdir(root)):
        if name in NOT_RESULTS or name.startswith("."):
            continue
        path = os.path.join(root, name)
        if not os.path.isdir(path):
            out.append(name)
            continue
        out.append(name + "/")
        for sub in sorted(os.listdir(path)):
            if sub not in RUN_PARTS and os.path.isdir(os.path.join(path, sub)):
                out.append(f"{name}/{sub}/")
    return out


def build(root: str = RESULTS) -> str:
    """The text of INDEX.md for the results under ``root``."""
    notes_path = os.path.join(root, "NOTES.md")
    notes = open(notes_path).read() if os.path.exists(notes_path) else ""
    sections = notes_sections(notes)
    lines = [
        "# Index of the results",
        "",
        "Written by `python -m experiments.results_index` from the files themselves; rebuild it",
        "after adding a result (the tests check that every entry is listed). Device, date and",
        "issue come from each entry's `record.json`, `config.json`, returned `card*.txt` or its",
        "own JSON; *last* is the final evaluation (greedy success, or return where the task has",
        "no success, mean over seeds; held-out FG-ARI for SLATE); *NOTES* is the first section",
        "of `NOTES.md` that names the entry, where its reading is.",
        "",
        "| entry | device | date | issue | what | last | NOTES |",
        "|---|---|---|---|---|---|---|",
    ]
    for entry in entries(root):
        row = describe(root, entry)
        lines.append(
            f"| `{entry}` | {row['device']} | {row['date']} | {row['issue']} | {row['what']} "
            f"| {row['last']} | {first_section(sections, entry)} |"
        )
    return "\n".join(lines) + "\n"


def missing(root: str = RESULTS) -> list[str]:
    """The entries under ``root`` that its INDEX.md does not list."""
    path = os.path.join(root, "INDEX.md")
    text = open(path).read() if os.path.exists(path) else ""
    listed = {line.split("`")[1] for line in text.splitlines() if line.startswith("| `")}
    return [entry for entry in entries(root) if entry not in listed]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--root", default=RESULTS, help="the results folder (default: %(default)s)")
    p.add_argument("--check", action="store_true", help="only say which entries INDEX.md lacks")
    args = p.parse_args(argv)
    if not os.path.isdir(args.root):
        p.error(f"--root {args.root!r} is not a folder")
    if args.check:
        lacking = missing(args.root)
        if lacking:
            print(
                f"INDEX.md lacks {len(lacking)} entr{'y' if len(lacking) == 1 else 'ies'}: "
                + ", ".join(lacking)
                + "; rebuild it with python -m experiments.results_index",
                file=sys.stderr,
            )
            return 1
        print("INDEX.md lists every entry")
        return 0
    text = build(args.root)
    with open(os.path.join(args.root, "INDEX.md"), "w") as f:
        f.write(text)
    print(f"wrote {os.path.join(args.root, 'INDEX.md')} ({text.count(chr(10) + '| `')} entries)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
