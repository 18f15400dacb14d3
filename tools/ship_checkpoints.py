"""Copy trained models from run folders into ``assets/checkpoints/`` with a complete model card.

    python tools/ship_checkpoints.py NAME=RUN_DIR ... --summary NAME="one line" --limitations NAME="text" \
        [--pipeline KEY=VALUE ...]

``NAME=assets/checkpoints/NAME`` rewrites the card of weights already shipped (new benchmark numbers).

Every call also writes ``assets/checkpoints/pipeline.json``, the `viprig.pipeline.PipelineConfig` the
shipped weights are used with (sketch guidance, level matching, pruning…; inference options, which no
training recipe sets): the file already there (or the defaults, which are the shipped settings), with
each ``--pipeline key=value`` applied (values parse as JSON, e.g. ``--pipeline level_match=false``).

Only ``config.json`` and ``model.safetensors`` are copied; the card (kept in config.json under
``card`` and rendered to README.md) gains a summary, where the weights came from, the benchmark numbers
from ``docs/results.json`` when present, and the limitations, which must be stated honestly.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from viprig.hub import config_to_dict, load_config_file, render_card, save_config_file  # noqa: E402
from viprig.pipeline import PIPELINE_CONFIG, PipelineConfig  # noqa: E402
from viprig.train.loop import job_config  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def ship_pipeline_config(checkpoints: Path, overrides: list[str]) -> PipelineConfig:
    """Write ``checkpoints/pipeline.json``: the one there (or the defaults) with ``overrides`` applied.

    Args:
        checkpoints: the checkpoints folder.
        overrides: ``key=value`` strings naming `PipelineConfig` fields.

    Returns:
        The config written.
    """
    path = checkpoints / PIPELINE_CONFIG
    shipped = config_to_dict(load_config_file(PipelineConfig, path)) if path.is_file() else None
    config = job_config(PipelineConfig, shipped, overrides)  # the same key=value rules as training's --set
    save_config_file(config, path)
    return config


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("models", nargs="+", help="NAME=RUN_DIR pairs (NAME: visual-encoder, skeleton-generator, ...)")
    p.add_argument("--summary", action="append", default=[], help="NAME=one-line summary")
    p.add_argument("--limitations", action="append", default=[], help="NAME=limitations text")
    p.add_argument("--results", action="append", default=[], help="NAME=section:table:row-prefix to quote")
    p.add_argument("--pipeline", action="append", default=[], metavar="KEY=VALUE",
                   help="a PipelineConfig field for assets/checkpoints/pipeline.json, e.g. guide_eps=1e-5")  # fmt: skip
    args = p.parse_args()
    summaries = dict(s.split("=", 1) for s in args.summary)
    limits = dict(s.split("=", 1) for s in args.limitations)
    results = json.loads((ROOT / "docs/results.json").read_text()) if (ROOT / "docs/results.json").exists() else {}
    quotes: dict[str, list[str]] = {}
    for q in args.results:
        name, spec = q.split("=", 1)
        quotes.setdefault(name, []).append(spec)
    for pair in args.models:
        name, run = pair.split("=", 1)
        src, dst = Path(run), ROOT / "assets/checkpoints" / name
        dst.mkdir(parents=True, exist_ok=True)
        recard = src.resolve() == dst.resolve()  # only the card changes: its run folder may be gone
        if not recard:
            shutil.copy2(src / "model.safetensors", dst / "model.safetensors")
        meta = json.loads((src / "config.json").read_text())
        card = dict(meta.get("card") or {})
        card = {"summary": card.get("summary", name), **card}
        card["summary"] = summaries.get(name, card["summary"])
        if not recard:
            card["trained_from"] = str(run)
        bench = {}
        for spec in quotes.get(name, []):
            section, table, prefix = spec.split(":", 2)
            for t_name, t in results.get(section, {}).get("tables", {}).items():
                if table not in t_name:
                    continue
                for row in t["rows"]:
                    if str(row[0]).startswith(prefix):
                        cells = ", ".join(
                            f"{c} {v:.3g}" for c, v in zip(t["columns"][1:], row[1:]) if isinstance(v, float)
                        )
                        bench[f"{t_name} — {row[0]}"] = cells
        if bench:
            card["benchmark (docs/RESULTS.md)"] = bench
        if name in limits:
            card["limitations"] = limits[name]
        meta["card"] = card
        (dst / "config.json").write_text(json.dumps(meta, indent=2) + "\n")
        (dst / "README.md").write_text(render_card(f"ViP-Rig {meta['kind']}", card))
        print(f"shipped {name} from {run} ({(dst / 'model.safetensors').stat().st_size / 1e6:.1f} MB)")
    config = ship_pipeline_config(ROOT / "assets/checkpoints", args.pipeline)
    print(f"wrote assets/checkpoints/{PIPELINE_CONFIG}: {config}")


if __name__ == "__main__":
    main()
