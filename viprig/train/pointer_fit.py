"""Fitting the sketch pointer on cached examples (`viprig.train.skeleton_pointer` makes them): the loss, batching,
the stop-odds augmentation and the optimizer loop, over only the pointer parameters left trainable."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from tqdm.auto import tqdm

from ..models.skeleton_backbone import next_token_loss
from ..models.skeleton_generator import SkeletonGenerator
from ..models.sketch_pointer import PHASE_BOUNDARY, PointerInputs, collate
from ..tokenizer import EOS, PAD


@dataclass
class Example:
    """One cached sequence: the frozen generator's logits, the tokens to predict and the pointer's inputs."""

    logp: torch.Tensor  # (T, V) float16 log-softmax of the frozen generator
    target: torch.Tensor  # (T,) next token (PAD-free)
    inputs: PointerInputs


def set_trainable(gen: SkeletonGenerator, trainable: str) -> None:
    """Freeze ``gen`` but the pointer parameters ``trainable`` names (`SkeletonPointerJob.trainable`)."""
    gen.requires_grad_(False)
    (gen.pointer.boundary if trainable == "boundary" else gen.pointer).requires_grad_(True)


def trainable_parameters(gen: SkeletonGenerator) -> list[torch.nn.Parameter]:
    """The pointer parameters `set_trainable` left trainable (all of them, or the boundary head's)."""
    return [q for q in gen.pointer_parameters() if q.requires_grad]


class PointerLoss(torch.nn.Module):
    """``(logp, target, **inputs) -> CE`` of the frozen generator's cached logits plus the pointer's bias."""

    def __init__(self, generator: SkeletonGenerator) -> None:
        super().__init__()
        self.generator = generator

    def forward(self, logp: torch.Tensor, target: torch.Tensor, **inputs: torch.Tensor) -> torch.Tensor:
        """``logp`` (B, T, V) cached log-softmax, ``target`` (B, T) next tokens (PAD ignored), `collate` inputs."""
        return next_token_loss(logp + self.generator.pointer(logp, inputs), target, PAD)


def batch_of(examples: list[Example]) -> dict[str, torch.Tensor]:
    """Examples padded to one (B, T) batch for `PointerLoss`."""
    T = max(len(e.target) for e in examples)
    logp = torch.zeros(len(examples), T, examples[0].logp.shape[-1])
    target = torch.full((len(examples), T), PAD, dtype=torch.long)
    for i, e in enumerate(examples):
        logp[i, : len(e.target)], target[i, : len(e.target)] = e.logp.float(), e.target
    return {"logp": logp, "target": target, **collate([e.inputs for e in examples], T)}


def shift_stop_odds(logp: torch.Tensor, phase: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
    """A generator whose stop prior is off by ``delta`` nats: log p(EOS) raised by ``delta`` at joint boundaries.

    Args:
        logp: (B, T, V) log-softmax of the generator.
        phase: (B, T) the pointer's phases (`collate`); only ``PHASE_BOUNDARY`` steps move.
        delta: (B,) one shift per sequence.

    Returns:
        (B, T, V) renormalized log-probabilities (unchanged off the boundaries).
    """
    shifted = logp.clone()
    shifted[..., EOS] += (phase == PHASE_BOUNDARY).to(logp.dtype) * delta[:, None].to(logp.dtype)
    return torch.log_softmax(shifted, dim=-1)


def fit_pointer(gen: SkeletonGenerator, examples: list[Example], *, steps: int, batch_size: int, lr: float,
                seed: int, first_rollout: int = 0, rollout_share: float = 0.0,
                eos_shift: float = 0.0) -> list[float]:  # fmt: skip
    """Adam on the pointer alone over ``examples``; returns the loss of every step.

    ``examples[first_rollout:]`` are rollouts; with a ``rollout_share`` that share of each batch is drawn from them.
    ``eos_shift``: `SkeletonPointerJob.eos_shift`.
    """
    loss_fn = PointerLoss(gen)
    opt = torch.optim.Adam(trainable_parameters(gen), lr=lr)
    rng = np.random.default_rng(seed)
    n, split = min(batch_size, len(examples)), first_rollout
    k = min(round(rollout_share * n), len(examples) - split) if 0 < split < len(examples) else 0
    losses = []
    for _ in tqdm(range(steps), desc="pointer", leave=False):
        if k:
            idx = np.concatenate([rng.choice(split, size=min(n - k, split), replace=False),
                                  split + rng.choice(len(examples) - split, size=k, replace=False)])  # fmt: skip
        else:
            idx = rng.choice(len(examples), size=n, replace=False)
        batch = batch_of([examples[i] for i in idx])
        if eos_shift:
            delta = torch.from_numpy(rng.uniform(-eos_shift, eos_shift, size=len(idx)))
            batch["logp"] = shift_stop_odds(batch["logp"], batch["phase"], delta)
        loss = loss_fn(**batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    return losses
