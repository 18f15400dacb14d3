"""Recipes as files: ``configs/NAME.json`` names a job and holds its fields; this module loads and runs them.

A recipe is a plain JSON object: ``"job"`` (one of `viprig.train.JOBS`), ``"about"`` (one line: what it
reproduces) and the job dataclass's own fields, nested sections (``model``, ``train``) included. It is
loaded strictly (`viprig.train.loop.check_fields`): an unknown or retired key is an error. A job's
defaults are its shipped recipe, so a recipe that names every field reproduces its run even after the
defaults change.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from . import JOBS
from .loop import job_config, read_recipe

CONFIGS = Path(__file__).resolve().parents[2] / "configs"  # the repository's recipe files


@dataclass(frozen=True)
class JobKind:
    """One training job: its config dataclass and ``run(config, resume=...) -> summary``."""

    name: str
    config: type
    run: Callable[..., dict]


def job_kinds() -> dict[str, JobKind]:
    """Every job by name (the job modules are imported here, not when `viprig.train` is)."""
    from . import skeleton, skeleton_adapters, skeleton_pointer, skinning, skinning_adapters, visual

    kinds = [
        JobKind("visual-encoder", visual.VisualEncoderJob, visual.run),
        JobKind("skeleton-backbone", skeleton.SkeletonBackboneJob, skeleton.run),
        JobKind("skeleton-adapters", skeleton.SkeletonAdaptersJob, skeleton_adapters.run),
        JobKind("skinning-backbone", skinning.SkinningBackboneJob, skinning.run),
        JobKind("skinning-adapters", skinning.SkinningAdaptersJob, skinning_adapters.run),
        JobKind("skeleton-pointer", skeleton_pointer.SkeletonPointerJob, skeleton_pointer.run),
    ]
    assert tuple(k.name for k in kinds) == JOBS, "viprig.train.JOBS and the job kinds disagree"
    return {k.name: k for k in kinds}


def load_job(
    config: str | os.PathLike | None = None,
    overrides: Sequence[str] = (),
    *,
    job: str | None = None,
    data: str | None = None,
    out: str | None = None,
) -> tuple[JobKind, Any]:
    """The job a recipe (and the command line) asks for, and its config.

    Args:
        config: a recipe file, or None for the job's defaults (its shipped recipe).
        overrides: ``--set key=value`` strings, applied after the recipe.
        job: the job name; may be left out when the recipe names it, and must agree with it when both do.
        data: replaces the recipe's ``data``.
        out: replaces the recipe's ``out``.

    Returns:
        ``(kind, config)``.

    Raises:
        RigError: for no job, an unknown job, a job that disagrees with the recipe's, or an unknown field.
    """
    from ..errors import RigError

    recipe = read_recipe(config) if config is not None else {}
    named = recipe.get("job")
    if job is not None and named is not None and job != named:
        raise RigError(f"{config} is a {named!r} recipe, not {job!r}.")
    name = job or named
    if name is None:
        raise RigError("Name the job (python -m viprig.train JOB) or give a recipe that does (its 'job' key).")
    kinds = job_kinds()
    if name not in kinds:
        raise RigError(f"Unknown job {name!r}; choose one of {sorted(kinds)}.")
    kind = kinds[name]
    return kind, job_config(kind.config, recipe if config is not None else None, overrides, data=data, out=out)


def recipe_files(root: str | os.PathLike = CONFIGS) -> list[Path]:
    """The recipe files under ``root`` (default: the repository's ``configs/``), sorted by name."""
    return sorted(Path(root).glob("*.json"))
