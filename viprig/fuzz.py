"""Fixed-budget fuzzing of every entry point: bad input must give `RigError`, never another exception.

    python -m viprig.fuzz --budget 2000 --seed 0 [--json report.json]

Inputs are drawn from one seeded generator per target, so a (budget, seed) pair always tries the same
inputs. Targets and what they feed:

- ``mesh_file``: mutated / truncated / random-byte / wrong-extension files in every mesh format
  (GLB, glTF, OBJ, PLY ascii+binary, STL ascii+binary, OFF, skinned GLB) of manifold, multi-body,
  inside-out, non-manifold and degenerate meshes → `load_mesh`, then buffers + export + `load_rig` on success;
- ``rig_file``: mutated skinned GLBs and RigNet ``rig.txt`` + ``.obj`` pairs → `load_rig`;
- ``skeleton``: random joint arrays (0…300 joints, NaN/inf, wrong shapes, cycles, several roots) →
  `Skeleton`, tokenizer round trip, `skeleton_cd`, `skeleton_prompt`;
- ``weights``: random weight matrices (wrong shape, NaN, negative, rows not summing to 1) → `Rig`,
  `rigidity_prompt`, `skinning_prl`, `export_glb`;
- ``drawing``: random drawings (sizes, PIL modes, dtypes, palette / unknown / off-canvas strokes,
  ImageEditor dicts) → both drawing readers, `lift_rigidity`, `parse_sketch` + `lift_sketch`;
- ``cli``: ``python -m viprig render`` (in-process) on mutated files and bad options.

A *crash* is any exception other than `RigError` (argparse's exit for bad options counts as refused).
Files left in the run's temp dir (the library's ``tempfile`` dir is pointed there too) are counted.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import logging
import resource
import signal
import sys
import tempfile
import time
import traceback
import warnings
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import RigError
from .fuzz_inputs import (
    MESH_FORMATS,
    base_meshes,
    encode_mesh,
    extension_of,
    mutate,
    random_drawing,
    random_skeleton_arrays,
    random_tokens,
    random_weights,
    small_rig,
)

TARGETS = {"mesh_file": 0.35, "rig_file": 0.1, "skeleton": 0.15, "weights": 0.12, "drawing": 0.23, "cli": 0.05}
INPUT_TIME_LIMIT = 20.0  # seconds; an input running longer counts as a hang (a crash)


class _Hang(Exception):
    """Raised by the per-input alarm."""


@dataclass
class FuzzReport:
    """Counts of one fuzz run; ``crashes`` holds up to 20 examples with their tracebacks' last lines."""

    budget: int
    seed: int
    tried: Counter = field(default_factory=Counter)
    accepted: Counter = field(default_factory=Counter)
    rig_errors: Counter = field(default_factory=Counter)
    crash_counts: Counter = field(default_factory=Counter)
    crashes: list[dict] = field(default_factory=list)
    messages: Counter = field(default_factory=Counter)
    files_left: int = 0
    seconds: float = 0.0
    slowest_input_s: float = 0.0
    peak_rss_mb: float = 0.0

    @property
    def total_crashes(self) -> int:
        return sum(self.crash_counts.values())

    def as_dict(self) -> dict:
        return {
            "budget": self.budget,
            "seed": self.seed,
            "tried": dict(self.tried),
            "accepted": dict(self.accepted),
            "rig_errors": dict(self.rig_errors),
            "crashes": dict(self.crash_counts),
            "crash_examples": self.crashes,
            "distinct_messages": len(self.messages),
            "top_messages": self.messages.most_common(25),
            "files_left": self.files_left,
            "seconds": round(self.seconds, 1),
            "slowest_input_s": round(self.slowest_input_s, 2),
            "peak_rss_mb": round(self.peak_rss_mb, 1),
        }

    def table(self) -> str:
        rows = [f"{'target':<10} {'tried':>7} {'accepted':>9} {'RigError':>9} {'crashes':>8}"]
        for t in TARGETS:
            rows.append(
                f"{t:<10} {self.tried[t]:>7} {self.accepted[t]:>9} {self.rig_errors[t]:>9} {self.crash_counts[t]:>8}"
            )
        rows.append(
            f"{'total':<10} {sum(self.tried.values()):>7} {sum(self.accepted.values()):>9} "
            f"{sum(self.rig_errors.values()):>9} {self.total_crashes:>8}"
        )
        rows.append(
            f"files left behind: {self.files_left}; distinct RigError messages: {len(self.messages)}; "
            f"time {self.seconds:.1f} s (slowest input {self.slowest_input_s:.2f} s); "
            f"peak RSS {self.peak_rss_mb:.0f} MB"
        )
        return "\n".join(rows)


# --------------------------------------------------------------------------------------------- targets
class Fuzzer:
    """Runs the targets; each ``t_*`` method tries one input and returns a description of it."""

    def __init__(self, work: Path, seed: int) -> None:
        from .mesh import prepare_mesh
        from .render import render_buffers
        from .view import View

        self.work = work
        self.meshes = base_meshes()
        self.seeds = {(m, f): encode_mesh(mesh, f, work) for m, mesh in self.meshes.items() for f in MESH_FORMATS}
        rig = small_rig(self.meshes["sphere"], joints=4)
        self.rignet = [Path(p).read_bytes() for p in rig.save_rignet(work / "seed_rn", name="m")]
        for p in (work / "seed_rn").iterdir():
            p.unlink()
        (work / "seed_rn").rmdir()
        self.mesh = prepare_mesh(self.meshes["sphere"])
        self.view = View.canonical("front", size=64)
        self.buffers = render_buffers(self.mesh, self.view)  # the one OpenGL render; prompts reuse it
        self.rig = rig

    # Each target returns a short description; an accepted input simply returns.
    def t_mesh_file(self, rng: np.random.Generator) -> str:
        from .export import export_glb
        from .mesh import MESH_EXTENSIONS, load_mesh
        from .render import render_buffers
        from .rig import Rig
        from .rig_io import load_rig
        from .skeleton import Skeleton

        name, fmt = str(rng.choice(list(self.meshes))), str(rng.choice(MESH_FORMATS))
        data, how = mutate(self.seeds[name, fmt], rng)
        ext = extension_of(fmt)
        if rng.random() < 0.1:
            ext = str(rng.choice([*MESH_EXTENSIONS, ".fbx", ".txt", ""]))
        path = self.work / f"input{ext}"
        path.write_bytes(data)
        desc = self.desc = f"{name}.{fmt} {how} as '{ext}'"
        mesh = load_mesh(path)
        assert np.isfinite(mesh.vertices).all() and np.abs(mesh.vertices).max() <= 1.0 + 1e-4, "not normalized"
        if rng.random() < 0.3:  # downstream: buffers, a one-joint rig, export and read back
            render_buffers(mesh, self.view, color=False)
            rig = Rig(mesh=mesh, skeleton=Skeleton([[0, 0, 0]], [-1]), weights=np.ones((len(mesh.vertices), 1)))
            load_rig(export_glb(rig, self.work / "out.glb"))
        return desc

    def t_rig_file(self, rng: np.random.Generator) -> str:
        from .rig_io import load_rig

        if rng.random() < 0.5:
            data, how = mutate(self.seeds[str(rng.choice(list(self.meshes))), "skinned_glb"], rng)
            path = self.work / "rig.glb"
            path.write_bytes(data)
            self.desc = f"skinned glb {how}"
            load_rig(path)
            return self.desc
        k = int(rng.integers(0, 2))
        files = list(self.rignet)
        files[k], how = mutate(files[k], rng)
        (self.work / "m_rig.txt").write_bytes(files[0])
        (self.work / "m.obj").write_bytes(files[1])
        self.desc = f"rignet {'rig.txt' if k == 0 else 'obj'} {how}"
        load_rig(self.work / "m_rig.txt")
        return self.desc

    def t_skeleton(self, rng: np.random.Generator) -> str:
        from .metrics import skeleton_cd
        from .prompts import skeleton_prompt
        from .skeleton import Skeleton
        from .tokenizer import SkeletonTokenizer

        joints, parents, names, self.desc = random_skeleton_arrays(rng)
        sk = Skeleton(joints, parents, names)
        skeleton_cd(sk, sk)
        skeleton_prompt(self.mesh, sk, self.view, perturb=int(rng.integers(0, 1000)), buffers=self.buffers)
        tok = SkeletonTokenizer()
        tokens, how = random_tokens(rng, tok.encode(sk))
        self.desc += f", tokens {how}"
        tok.decode(tokens)
        return self.desc

    def t_weights(self, rng: np.random.Generator) -> str:
        from .export import export_glb
        from .metrics import skinning_prl
        from .prompts import rigidity_prompt
        from .rig import Rig

        w, self.desc = random_weights(rng, self.mesh.vertices, self.rig.skeleton.joints)
        rigidity_prompt(self.mesh, w, self.view, perturb=int(rng.integers(0, 1000)), buffers=self.buffers)
        skinning_prl(w, self.rig.weights)
        rig = Rig(mesh=self.mesh, skeleton=self.rig.skeleton, weights=w)
        export_glb(rig, self.work / "w.glb", animation=bool(rng.random() < 0.5))
        return self.desc

    def t_drawing(self, rng: np.random.Generator) -> str:
        from .prompts import lift_rigidity, read_rigidity_drawing, read_skeleton_drawing
        from .sketch import lift_sketch, parse_sketch

        img, desc = random_drawing(rng)
        if rng.random() < 0.25:  # the ImageEditor's dict form, with some parts missing or mismatched
            bg, _ = random_drawing(rng)
            pick = rng.random(3) < 0.7
            img = {"background": bg if pick[0] else None, "layers": [img] if pick[1] else [],
                   "composite": img if pick[2] else None}  # fmt: skip
            desc = f"dict({desc}, parts {pick.astype(int).tolist()})"
        reader = [read_skeleton_drawing, read_rigidity_drawing, lift_rigidity, parse_sketch][int(rng.integers(0, 4))]
        desc = self.desc = f"{reader.__name__}: {desc}"
        if reader is lift_rigidity:
            reader(img, self.mesh, self.view)
        elif reader is parse_sketch:
            uv, edges = parse_sketch(img)
            lift_sketch(self.mesh, self.view, uv, edges)
        else:
            reader(img, size=int(rng.choice([16, 64, 224])))
        return desc

    def t_cli(self, rng: np.random.Generator) -> str:
        from .__main__ import main

        name, fmt = str(rng.choice(list(self.meshes))), str(rng.choice(MESH_FORMATS))
        data, how = mutate(self.seeds[name, fmt], rng)
        path = self.work / f"cli{extension_of(fmt)}"
        path.write_bytes(data)
        argv = [["render", str(path), "-o", str(self.work / "cli.png")],
                ["render", str(path), "-o", str(self.work / "cli.png"), "--view", str(rng.choice(["front", "nope"]))],
                ["rig", str(path), "-o", str(self.work / "cli.fbx")],
                ["rig", str(path), "--skeleton-prompt", str(path), "-o", str(self.work / "cli.glb")],
                ["frobnicate", str(path)]][int(rng.integers(0, 5))]  # fmt: skip
        self.desc = f"cli {argv[0]} on {name}.{fmt} {how}"
        with contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
            try:
                status = main(argv)
            except SystemExit as exc:  # argparse's answer to bad options: a usage message, exit 2
                status = exc.code
        if status not in (0, 2):
            raise AssertionError(f"exit status {status}")
        if status == 2:
            raise RigError("refused with exit status 2")
        return self.desc


# ----------------------------------------------------------------------------------------------- driver
def _alarm(_signum, _frame):
    raise _Hang(f"input ran longer than {INPUT_TIME_LIMIT:.0f} s")


def run_fuzz(budget: int, seed: int = 0, work_dir: str | Path | None = None, log: Callable = print) -> FuzzReport:
    """Try ``budget`` inputs spread over `TARGETS`, deterministically for ``seed``.

    Returns:
        A `FuzzReport`; ``total_crashes`` and ``files_left`` must be 0.
    """
    report = FuzzReport(budget=budget, seed=seed)
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="viprig-fuzz-", dir=work_dir) as tmp:
        work = Path(tmp) / "inputs"
        libtmp = Path(tmp) / "tempfile"
        work.mkdir()
        libtmp.mkdir()
        old_tempdir, tempfile.tempdir = tempfile.tempdir, str(libtmp)  # library temp files land where we count
        use_alarm = hasattr(signal, "setitimer") and _is_main_thread()
        old_handler = signal.signal(signal.SIGALRM, _alarm) if use_alarm else None
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                logging.getLogger("trimesh").setLevel(logging.CRITICAL)  # it logs tracebacks for every bad file
                fuzzer = Fuzzer(work, seed)
                counts = _split(budget)
                for k, target in enumerate(TARGETS):
                    rng = np.random.default_rng([seed, k])
                    step = getattr(fuzzer, f"t_{target}")
                    for i in range(counts[target]):
                        _one(report, target, step, rng, use_alarm)
                        for p in work.iterdir():  # our own inputs and outputs; anything else is a leak
                            p.unlink() if p.is_file() else _rmtree(p)
                        if i and i % 500 == 0:
                            log(f"  {target}: {i}/{counts[target]}")
        finally:
            if use_alarm:
                signal.setitimer(signal.ITIMER_REAL, 0)
                signal.signal(signal.SIGALRM, old_handler)
            tempfile.tempdir = old_tempdir
        report.files_left = sum(1 for p in Path(tmp).rglob("*") if p.is_file())
    report.seconds = time.perf_counter() - start
    report.peak_rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return report


def _one(report: FuzzReport, target: str, step: Callable, rng: np.random.Generator, use_alarm: bool) -> None:
    report.tried[target] += 1
    t0 = time.perf_counter()
    if use_alarm:
        signal.setitimer(signal.ITIMER_REAL, INPUT_TIME_LIMIT)
    owner = step.__self__
    owner.desc = "?"
    try:
        step(rng)
        report.accepted[target] += 1
    except RigError as exc:
        report.rig_errors[target] += 1
        report.messages[_template(str(exc))] += 1
    except Exception as exc:  # the point of fuzzing: anything else is a bug
        report.crash_counts[target] += 1
        if len(report.crashes) < 20:
            tb = traceback.extract_tb(exc.__traceback__)[-1]
            report.crashes.append(
                {
                    "target": target,
                    "input": owner.desc,
                    "error": f"{type(exc).__name__}: {exc}"[:300],
                    "at": f"{Path(tb.filename).name}:{tb.lineno} ({tb.name})",
                }
            )
    finally:
        if use_alarm:
            signal.setitimer(signal.ITIMER_REAL, 0)
        report.slowest_input_s = max(report.slowest_input_s, time.perf_counter() - t0)


def _template(message: str) -> str:
    """A message with numbers and quoted names blanked, so counts group by kind of error."""
    import re

    return re.sub(r"'[^']*'", "'…'", re.sub(r"-?\d[\d,.e+-]*", "N", message))[:160]


def _split(budget: int) -> dict[str, int]:
    counts = {t: int(budget * w) for t, w in TARGETS.items()}
    counts["mesh_file"] += budget - sum(counts.values())
    return counts


def _rmtree(path: Path) -> None:
    import shutil

    shutil.rmtree(path, ignore_errors=True)


def _is_main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


def main(argv: list[str] | None = None) -> int:
    """Command line; exit status 1 when anything crashed or a file was left behind."""
    ap = argparse.ArgumentParser(prog="python -m viprig.fuzz", description=__doc__.splitlines()[0])
    ap.add_argument("--budget", type=int, default=1000, help="number of inputs to try (default 1000)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the input generator (default 0)")
    ap.add_argument("--json", type=Path, default=None, help="also write the report as JSON here")
    args = ap.parse_args(argv)
    report = run_fuzz(args.budget, args.seed, log=lambda m: print(m, file=sys.stderr))
    print(report.table())
    for c in report.crashes:
        print(f"CRASH [{c['target']}] {c['input']}: {c['error']} at {c['at']}")
    if args.json:
        args.json.write_text(json.dumps(report.as_dict(), indent=1))
    return int(bool(report.total_crashes or report.files_left))


if __name__ == "__main__":
    sys.exit(main())
