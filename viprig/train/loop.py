"""The training loop every job shares: AdamW + OneCycle, resumable checkpoints, progress and a JSONL log.

One script runs on one CPU or under ``torchrun`` (PyTorch DDP: gloo on CPU, NCCL on GPU). The data
order is a pure function of ``(seed, step, rank)``, so a resumed run sees exactly the batches an
uninterrupted one would. Files in ``out/``:

- ``checkpoint.pt``: model + optimizer + scheduler + step + RNG states (rank 0, atomic replace);
- ``log.jsonl``: one line per ``log_every`` steps: step, loss (mean over ranks), lr, seconds;
- the job's final model (``config.json`` + ``model.safetensors`` + ``README.md``, via `viprig.hub`).
"""

from __future__ import annotations

import json
import os
import platform
import random
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch import nn
from torch.nn.parallel import DistributedDataParallel

CHECKPOINT = "checkpoint.pt"
LOG = "log.jsonl"


@dataclass
class TrainConfig:
    """Optimization settings shared by all jobs.

    Attributes:
        steps: optimizer steps in total (the OneCycle schedule spans them).
        batch_size: examples per process per step.
        lr: peak learning rate.
        weight_decay: AdamW decay on matrices (not on norms, biases, gates, embeddings of size 1).
        betas: AdamW betas.
        pct_start: fraction of steps spent warming up.
        grad_clip: max gradient norm (0: off).
        seed: seeds the data order and initialization.
        log_every: steps between log lines.
        ckpt_every: steps between checkpoints (the last step always writes one).
        amp: ``"auto"`` (bf16 autocast on CUDA that supports it), ``"bf16"`` (also on CPU) or ``"off"``.
        progress: show a tqdm bar on rank 0.
        stop_at: pause after this step with a checkpoint (0: run to ``steps``); continue with ``--resume``.
    """

    steps: int = 2000
    batch_size: int = 8
    lr: float = 3e-4
    weight_decay: float = 0.01
    betas: tuple[float, float] = field(default=(0.9, 0.95))
    pct_start: float = 0.05
    grad_clip: float = 1.0
    seed: int = 0
    log_every: int = 10
    ckpt_every: int = 250
    amp: str = "auto"
    progress: bool = True
    stop_at: int = 0


@dataclass
class Dist:
    """Where this process sits: rank, world size, device."""

    rank: int = 0
    world: int = 1
    device: torch.device = field(default_factory=lambda: torch.device("cpu"))

    @property
    def main(self) -> bool:
        return self.rank == 0


def init_distributed() -> Dist:
    """Join the process group when started by ``torchrun`` (``WORLD_SIZE`` > 1); otherwise one process."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    cuda = torch.cuda.is_available()
    device = torch.device(f"cuda:{local}") if cuda else torch.device("cpu")
    if cuda:
        torch.cuda.set_device(device)
    if world > 1 and not dist.is_initialized():
        dist.init_process_group(backend="nccl" if cuda else "gloo")
    rank = dist.get_rank() if dist.is_initialized() else 0
    return Dist(rank=rank, world=world, device=device)


def barrier(d: Dist) -> None:
    if d.world > 1:
        dist.barrier()


def batch_indices(n: int, step: int, *, rank: int, world: int, batch_size: int, seed: int) -> list[int]:
    """Example indices of one rank's batch at ``step``: epochs of seeded permutations, cut into global batches."""
    per_step = world * batch_size
    start = step * per_step + rank * batch_size
    out = []
    for pos in range(start, start + batch_size):
        epoch, k = divmod(pos, n)
        out.append(int(_permutation(n, seed, epoch)[k]))
    return out


_PERMS: dict[tuple[int, int, int], np.ndarray] = {}


def _permutation(n: int, seed: int, epoch: int) -> np.ndarray:
    key = (n, seed, epoch)
    if key not in _PERMS:
        if len(_PERMS) > 8:
            _PERMS.clear()
        _PERMS[key] = np.random.default_rng([seed, epoch]).permutation(n)
    return _PERMS[key]


def param_groups(params: Sequence[nn.Parameter], weight_decay: float) -> list[dict]:
    """AdamW groups: decay matrices and embeddings, not vectors or scalars (norms, biases, gates)."""
    decay = [p for p in params if p.ndim >= 2]
    rest = [p for p in params if p.ndim < 2]
    return [{"params": decay, "weight_decay": weight_decay}, {"params": rest, "weight_decay": 0.0}]


def make_scheduler(opt: torch.optim.Optimizer, cfg: TrainConfig) -> torch.optim.lr_scheduler.LRScheduler:
    """OneCycle over ``cfg.steps``, with at least two warm-up steps; constant LR for runs too short for it."""
    if cfg.steps < 4:
        return torch.optim.lr_scheduler.LambdaLR(opt, lambda _: 1.0)
    # OneCycle divides by its warm-up length, which rounds to zero for short smoke runs
    pct = min(0.5, max(cfg.pct_start, 2.0 / cfg.steps))
    return torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=cfg.lr, total_steps=cfg.steps, pct_start=pct)


def _autocast(cfg: TrainConfig, device: torch.device):
    use = cfg.amp == "bf16" or (cfg.amp == "auto" and device.type == "cuda" and torch.cuda.is_bf16_supported())
    return torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=use)


def hardware() -> str:
    """One line for the model card."""
    if torch.cuda.is_available():
        return f"{torch.cuda.get_device_name()} x{max(1, int(os.environ.get('WORLD_SIZE', '1')))}"
    return f"CPU {platform.processor() or platform.machine()}, {torch.get_num_threads()} threads"


def fit(
    module: nn.Module,
    params: Sequence[nn.Parameter],
    make_batch: Callable[[list[int]], dict[str, torch.Tensor]],
    num_examples: int,
    cfg: TrainConfig,
    out: str | os.PathLike,
    *,
    d: Dist,
    resume: bool = False,
    job: dict | None = None,
) -> dict[str, Any]:
    """Optimize ``module(**batch) -> loss`` over ``params``.

    Args:
        module: returns a scalar loss from a batch; its frozen parts must have ``requires_grad=False``.
        params: the parameters to optimize (only these enter AdamW).
        make_batch: example indices → batch of tensors (on CPU; moved to the device here).
        num_examples: dataset size.
        cfg: optimization settings.
        out: output folder (checkpoint and log live here).
        d: from `init_distributed`.
        resume: continue from ``out/checkpoint.pt`` when it exists.
        job: the job's config as a dict, stored in the checkpoint for reference.

    Returns:
        ``{"steps", "final_loss", "wall_s", "s_per_step", "world"}``.
    """
    out = Path(out)
    if d.main:
        out.mkdir(parents=True, exist_ok=True)
    params = list(params)
    module.to(d.device)
    model = module
    if d.world > 1:
        model = DistributedDataParallel(module, device_ids=[d.device.index] if d.device.type == "cuda" else None)
    opt = torch.optim.AdamW(param_groups(params, cfg.weight_decay), lr=cfg.lr, betas=tuple(cfg.betas))
    sched = make_scheduler(opt, cfg)
    step, elapsed = 0, 0.0
    ckpt_path = out / CHECKPOINT
    if resume and ckpt_path.is_file():
        ckpt = torch.load(ckpt_path, map_location=d.device, weights_only=False)
        module.load_state_dict(ckpt["model"])
        opt.load_state_dict(ckpt["optimizer"])
        sched.load_state_dict(ckpt["scheduler"])
        step, elapsed = int(ckpt["step"]), float(ckpt.get("elapsed", 0.0))
        _set_rng(ckpt["rng"])
    elif d.main and (out / LOG).exists():
        (out / LOG).unlink()  # a fresh run starts a fresh log
    barrier(d)

    bar = None
    if cfg.progress and d.main:
        from tqdm.auto import tqdm

        bar = tqdm(total=cfg.steps, initial=step, desc="train", dynamic_ncols=True)
    module.train()
    loss_val, t0, t_step = float("nan"), time.perf_counter() - elapsed, time.perf_counter()
    first_step = step
    last = min(cfg.steps, cfg.stop_at) if cfg.stop_at > 0 else cfg.steps
    while step < last:
        idx = batch_indices(num_examples, step, rank=d.rank, world=d.world, batch_size=cfg.batch_size, seed=cfg.seed)
        batch = {k: v.to(d.device, non_blocking=True) for k, v in make_batch(idx).items()}
        with _autocast(cfg, d.device):
            loss = model(**batch)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
        opt.step()
        sched.step()
        step += 1
        if step % cfg.log_every == 0 or step == cfg.steps:
            lv = loss.detach().float()
            if d.world > 1:
                dist.all_reduce(lv)
                lv /= d.world
            loss_val = float(lv)
            now = time.perf_counter()
            if d.main:
                rec = {"step": step, "loss": loss_val, "lr": sched.get_last_lr()[0], "elapsed_s": now - t0}
                rec["s_per_step"] = (now - t_step) / max(1, step - first_step)
                with open(out / LOG, "a") as f:
                    f.write(json.dumps(rec) + "\n")
        if bar is not None:
            bar.update(1)
            if not np.isnan(loss_val):
                bar.set_postfix(loss=f"{loss_val:.4f}")
        if step % cfg.ckpt_every == 0 or step == last:
            if d.main:
                _save_checkpoint(ckpt_path, module, opt, sched, step, time.perf_counter() - t0, job)
            barrier(d)
    if bar is not None:
        bar.close()
    wall = time.perf_counter() - t0
    done = max(1, step - first_step)
    return {
        "steps": step,
        "final_loss": loss_val,
        "wall_s": wall,
        "s_per_step": (time.perf_counter() - t_step) / done,
        "world": d.world,
    }


def _rng_state() -> dict:
    return {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()}


def _set_rng(state: dict) -> None:
    torch.set_rng_state(state["torch"].cpu())
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])


def _save_checkpoint(path: Path, module, opt, sched, step: int, elapsed: float, job: dict | None) -> None:
    ckpt = {
        "model": module.state_dict(),
        "optimizer": opt.state_dict(),
        "scheduler": sched.state_dict(),
        "step": step,
        "elapsed": elapsed,
        "rng": _rng_state(),
        "job": job,
    }
    tmp = path.with_suffix(".tmp")
    torch.save(ckpt, tmp)
    os.replace(tmp, path)  # an interrupted save never corrupts the last good checkpoint


def seed_everything_for_job(seed: int) -> None:
    """Seed the process RNGs once at job start (jobs, not models, own global seeding)."""
    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    random.seed(seed)


RECIPE_KEYS = ("job", "about")  # a recipe file's own keys: the job it runs and one line on what it reproduces


def read_recipe(path: str | os.PathLike) -> dict:
    """A recipe file (``configs/NAME.json``): a JSON object of job fields plus `RECIPE_KEYS`.

    Raises:
        RigError: when the file cannot be read or is not a JSON object.
    """
    from ..hub import read_json_object

    return read_json_object(path, "a recipe")


def check_fields(cls: type, data: dict, where: str = "") -> None:
    """Refuse any key of ``data`` (nested sections included) that is not a field of the dataclass ``cls``.

    Stricter than loading a saved model config: a retired field (a config's ``RETIRED``, such as an
    inference option now in `viprig.pipeline.PipelineConfig`) is an error here, because a recipe that sets
    it expects it to change the training.

    Raises:
        RigError: naming the first unknown or retired key.
    """
    import dataclasses
    import typing

    from ..errors import RigError

    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    for key, value in data.items():
        path = f"{where}{key}"
        if key in getattr(cls, "RETIRED", {}):
            raise RigError(
                f"{path}: {cls.__name__}.{key} is retired (an inference option now in viprig.pipeline.PipelineConfig, "
                "or a variant no longer built); remove it from the recipe."
            )
        if key not in names:
            raise RigError(f"{path}: {cls.__name__} has no field {key!r}; known: {sorted(names)}.")
        if dataclasses.is_dataclass(hints[key]) and isinstance(value, dict):
            check_fields(hints[key], value, f"{path}.")


def job_config(cls: type, config: str | os.PathLike | dict | None, overrides: Sequence[str] = (), **fields: Any):
    """Build a job's dataclass config: defaults ← recipe ← ``--set key=value`` ← explicit fields.

    Args:
        cls: the job's config dataclass.
        config: a recipe file (or its parsed dict) of (possibly nested) fields, or None; its `RECIPE_KEYS`
            are skipped (`viprig.train.recipes.load_job` checks ``job``), any other key must be a field.
        overrides: ``"train.steps=20"``-style strings; values parse as JSON, else as plain strings.
        **fields: top-level fields from dedicated flags (``data=...``); None values are skipped.

    Returns:
        The config instance.

    Raises:
        RigError: for an unknown or retired field, in the recipe or in an override.
    """
    from ..errors import RigError
    from ..hub import config_from_dict, config_to_dict

    data = config_to_dict(cls())
    if config is not None:
        recipe = dict(config) if isinstance(config, dict) else read_recipe(config)
        recipe = {k: v for k, v in recipe.items() if k not in RECIPE_KEYS}
        check_fields(cls, recipe)
        _merge(data, recipe)
    for item in overrides:
        key, sep, raw = item.partition("=")
        if not sep:
            raise RigError(f"--set expects key=value, got {item!r}.")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        node = data
        *parents, leaf = key.strip().split(".")
        for p in parents:
            if not isinstance(node.get(p), dict):
                raise RigError(f"--set {key}: {p!r} is not a section of the {cls.__name__} config.")
            node = node[p]
        if leaf not in node:
            raise RigError(f"--set {key}: no field {leaf!r}; known: {sorted(node)}.")
        node[leaf] = value
    for k, v in fields.items():
        if v is not None:
            data[k] = v
    return config_from_dict(cls, data)


def _merge(base: dict, new: dict) -> None:
    for k, v in new.items():
        if isinstance(v, dict) and isinstance(base.get(k), dict):
            _merge(base[k], v)
        else:
            base[k] = v
