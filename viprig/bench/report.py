"""Benchmark bookkeeping: each section's numbers go to ``docs/results.json`` with the command, commit and
machine that produced them; ``docs/RESULTS.md`` is regenerated from that JSON so sections run at
different times combine into one report.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import platform
import shlex
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

DOCS = Path(__file__).resolve().parents[2] / "docs"
# RESULTS.md's order; "skeleton ablations" keeps an earlier run whose ablation weights were not kept, the "fresh
# recipe" ones the same variants retrained on characters the backbone never saw (issue 18, item 6)
SECTIONS = (
    "skeleton",
    "skeleton, full protocol",
    "skeleton, real rigs",
    "skeleton, prompt path",
    "skeleton ablations",
    "skeleton ablations, fresh recipe",
    "skeleton ablations, fresh recipe: prompt path",
    "skeleton, partial drawings",
    "skinning",
    "skinning, real rigs",
    "skinning, prompt path",
    "controllability",
    "speed",
    "data",
    "prompts",
    "app",
    "paper",
)


def machine() -> str:
    """CPU model, core count and torch version: what a number was measured on."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import torch

    return f"{cpu}, {os.cpu_count()} cores, torch {torch.__version__}, {torch.get_num_threads()} threads"


def commit() -> str:
    """The git commit of the working tree (with ``+dirty`` when there are uncommitted changes)."""
    root = Path(__file__).resolve().parents[2]
    try:
        sha = subprocess.check_output(["git", "rev-parse", "--short", "HEAD"], cwd=root, text=True).strip()
        dirty = subprocess.run(["git", "diff", "--quiet", "HEAD"], cwd=root).returncode != 0
        return sha + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _plain(x):
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_plain(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, float) and not np.isfinite(x):
        return None
    return x


def record(section: str, tables: dict, *, notes: list[str] | None = None, docs: Path = DOCS) -> dict:
    """Store one section's results and rewrite RESULTS.md.

    Args:
        section: e.g. ``"skeleton"``; replaces an earlier entry of that name.
        tables: ``{table_title: {"columns": [...], "rows": [[...], ...]}}``.
        notes: free-text lines printed under the section (what was tried, caveats).
        docs: output folder.

    Returns:
        The stored entry.
    """
    docs.mkdir(parents=True, exist_ok=True)
    entry = {
        "command": "python -m viprig.bench " + shlex.join(sys.argv[1:]),
        "commit": commit(),
        "machine": machine(),
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "tables": _plain(tables),
        "notes": notes or [],
    }
    with _stored(docs) as data:
        data[section] = entry
    return entry


@contextlib.contextmanager
def _stored(docs: Path) -> Iterator[dict]:
    """The results store to change in place; written back, with RESULTS.md, when the block ends.

    Sections may be benchmarked by parallel processes: the read-modify-write holds an exclusive lock.
    """
    path = docs / "results.json"
    with open(docs / ".results.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        data = json.loads(path.read_text()) if path.exists() else {}
        yield data
        path.write_text(json.dumps(data, indent=1) + "\n")
        (docs / "RESULTS.md").write_text(render_markdown(data))


def record_rows(section: str, tables: dict, *, docs: Path = DOCS) -> dict:
    """Re-measure some rows of a stored section: replace (or add) those rows, keep the rest as they were.

    The section keeps the command, commit and date of the run that measured its other rows; a note says
    which rows came from this run, with its command, commit, date and machine.

    Args:
        section: an existing section, e.g. ``"skeleton"``.
        tables: ``{table_title: {"columns": [...], "rows": [[...], ...]}}`` of the re-measured rows only.
        docs: output folder.

    Returns:
        The stored entry.
    """
    with _stored(docs) as data:
        if section not in data:
            raise SystemExit(f"no section {section!r} in {docs / 'results.json'} to re-measure; run it whole first")
        entry = data[section]
        names = []
        for title, t in _plain(tables).items():
            old = entry["tables"].setdefault(title, {"columns": t["columns"], "rows": []})
            if old["columns"] != t["columns"]:
                raise SystemExit(f"table {title!r} has other columns than the stored one; run the section whole")
            key = 2 if t["columns"][:1] == ["kind"] else 1  # a per-kind table's row is (kind, method)
            for row in t["rows"]:
                at = [i for i, r in enumerate(old["rows"]) if r[:key] == row[:key]]
                if at:
                    old["rows"][at[0]] = row
                else:
                    old["rows"].append(row)
                names.append(row[key - 1])
        when = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
        rows = ", ".join(f"'{n}'" for n in dict.fromkeys(names))
        entry["notes"].append(
            f"Rows {rows} re-measured by `python -m viprig.bench {shlex.join(sys.argv[1:])}` — commit `{commit()}`,"
            f" {when}, {machine()}."
        )
    return entry


def _cell(v) -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        if v != 0 and (abs(v) < 1e-3 or abs(v) >= 1e5):
            return f"{v:.3g}"
        return f"{v:.3f}" if abs(v) < 10 else f"{v:.1f}"
    return str(v)


def render_markdown(data: dict) -> str:
    """The whole RESULTS.md from the JSON store (sections in a fixed order, unknown ones last)."""
    order = SECTIONS
    out = [
        "# ViP-Rig results",
        "",
        "Generated by `python -m viprig.bench`; every section names the command, commit and machine that",
        "produced it. Raw numbers: `docs/results.json`.",
        "",
    ]
    intro = DOCS / "RESULTS_intro.md"
    if intro.exists():
        out += [intro.read_text().strip(), ""]
    for name in sorted(data, key=lambda s: (order.index(s) if s in order else len(order), s)):
        e = data[name]
        out += [f"## {name}", "", f"`{e['command']}` — commit `{e['commit']}`, {e['date']}, {e['machine']}", ""]
        for title, t in e["tables"].items():
            out += [f"### {title}", "", "| " + " | ".join(t["columns"]) + " |"]
            out += ["|" + "---|" * len(t["columns"])]
            out += ["| " + " | ".join(_cell(v) for v in row) + " |" for row in t["rows"]]
            out += [""]
        for n in e["notes"]:
            out += [f"- {n}"]
        if e["notes"]:
            out += [""]
    return "\n".join(out)
