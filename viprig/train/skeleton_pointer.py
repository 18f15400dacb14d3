"""Stage-1 pointer training (``skeleton-pointer``): a frozen generator, a trainable `SketchPointer` (issue 18).

Two kinds of example, each a character's target rig with its skeletal prompt drawn, parsed and lifted as the
app does (`viprig.sketch.lifted_drawing`):

- **teacher forcing**: the target rig's tokens, the generator's logits on them and the pointer's inputs;
- **DAgger rollouts** (``rounds``): the current pointer decodes freely (no guide) and every state it visits is
  labelled by an expert that knows the answer: the generator's logits times a tight `SketchGuide` built from the
  *ground-truth* joints and bones. So the pointer learns to recover from its own mistakes (a model trained on
  clean prefixes only drifts and stops early, stage1-diagnosis.md), and, since the expert sees true depth and
  the pointer only the lift, what it learns is not the hand-made guide's rule.

The generator's frozen logits are cached (log-softmax, float16) with the inputs, so a step costs the pointer only.
Checkpoints after every phase; ``--resume`` continues from the last finished one.
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from ..errors import RigError
from ..models.decode_options import DecodeOptions
from ..models.skeleton_generator import SkeletonGenerator
from ..models.sketch_guidance import SketchGuide
from ..models.sketch_pointer import PointerInputs, PointerState
from ..tokenizer import EOS, GrammarState, SkeletonTokenizer
from .common import default_view, image_tensor, load_synth, real_example_count, sample_seed, train_rigs
from .loop import seed_everything_for_job
from .pointer_fit import Example, fit_pointer, set_trainable
from .skeleton import point_features, real_samples

TRAINABLE = ("pointer", "boundary")


@dataclass
class SkeletonPointerJob:
    """``python -m viprig.train skeleton-pointer``; the defaults train the first leg of the shipped pointer (its recipe
    file, ``configs/skeleton-pointer.json``); the second, ``configs/skeleton-pointer-boundary.json``, trains only its
    boundary head over the first leg's output (``trainable``, ``first_round``).

    More rounds, a looser expert along the view ray and 30 % partial drawings (a measured second leg) raised
    free-decoding prompt-following on validation characters but made the pointer over-generate (docs/RESULTS.md).

    Attributes:
        generator: folder of the trained generator the pointer rides on (frozen).
        visual: folder of the frozen visual encoder (the generator's image path reads it).
        data: SynthRig folder (characters the backbone never saw: its adapters' pool).
        split: data split.
        max_samples: samples used (0: all); one prompt each, drawn with the sample's own perturbation seed.
        out: output folder.
        hidden: the pointer's scorer width.
        steps: optimizer steps per phase (teacher forcing, then each round).
        batch_size: sequences per step.
        lr: Adam learning rate.
        rounds: DAgger rounds after teacher forcing.
        rollouts: samples decoded per round (the first ones, cycling through the pool round by round).
        expert_sigma: spread of the expert's ground-truth guide across the view, in bins.
        expert_sigma_depth: its spread along the view ray: the pointer only has the lift's depth, and an expert
            that cannot claim a joint a few bins deep asks for it again and teaches the pointer never to stop.
        partial_share: share of the samples whose prompt is drawn from part of the rig (the drop modes of
            `viprig.bench.partial`, cycling), the target staying the whole rig: completion is learned there.
        rollout_share: share of each batch drawn from the DAgger rollouts once there are some (0: uniform over
            all examples, as shipped; 0.5 made a third round over-generate, docs/RESULTS.md).
        expert_claim_bins: how far (in bins, across the view) a decoded joint may land from a true joint and still
            claim it for the expert (4.2: the guide's 6 σ, as shipped); a joint placed a little off that claims
            nothing is asked for again.
        expert_claim_depth: the depth spread (bins) that test uses (None: ``expert_sigma_depth``); a large one
            (100, as shipped) claims by the distance across the view alone, which is all the pointer can see.
        rollout_sharpness: the pointer sharpness the rollouts decode with (3, as shipped: the decoding sharpness),
            so DAgger visits the states a sharpened pointer reaches.
        expert_stop_ratio: None, or (1.25, as shipped) the expert asks for ``EOS`` at every joint boundary once the
            rollout has as many joints as the true rig and every drawn joint is covered (as the pointer sees it,
            `PointerState.uncovered`), and once it has ``expert_stop_ratio`` times as many whatever the coverage.
            Without it the expert stops only when every true joint is claimed, so a joint the pointer keeps placing
            a little off is asked for again and again, and the rollouts teach the pointer never to stop. Stopping
            at the true count with drawn joints left uncovered taught it to stop early (docs/RESULTS.md).
        trainable: ``"pointer"`` (every pointer parameter) or ``"boundary"`` (only its BRANCH/EOS head, `boundary`):
            with a generator that already carries a trained pointer, a later round can fix when it stops without
            moving where it copies.
        first_round: the DAgger round the job's first rollouts are (round r decodes ``pool[(r - 1) * rollouts:]``).
            Above 1 the job continues an earlier one whose ``generator`` already carries its pointer: the
            teacher-forcing phase alone is not repeated (its examples still join every fit).
        eos_shift: stop-odds augmentation (0: none). In every fitting step each sequence's cached generator log p(EOS)
            at the joint boundaries is shifted by one draw from U(-eos_shift, eos_shift) nats (`shift_stop_odds`), so
            the boundary head learns when to stop from the drawing and overrules a stop prior that is off: on real
            characters the generator, trained on SynthRig's 9+ joint rigs, puts EOS ~14 nats down after two joints.
        real_fraction: share of the samples that are augmented real-train rigs (``train`` split; 0: SynthRig only;
            < 1), spread evenly through the pool so that every round's rollouts take them in the same share. The
            frozen generator never saw a real rig, so they are fair data here.
        real_root: the real-rigs-train folder ("" = `viprig.real_rigs.REAL_TRAIN`).
        sharpness: the decoding sharpness the saved generator carries (`SkeletonGeneratorConfig.pointer_sharpness`;
            3, as shipped; None: the generator's own). Training never sees it; it is the value that
            `viprig.train.pointer_sharpness` would otherwise write afterwards.
        seed: seeds data order and prompts.
    """

    generator: str = "runs/skeleton-generator-fresh"
    visual: str = "assets/checkpoints/visual-encoder"
    data: str = "data/synthrig-fresh2"
    split: str = "train"
    max_samples: int = 600
    out: str = "runs/skeleton-pointer"
    hidden: int = 32
    steps: int = 400
    batch_size: int = 8
    lr: float = 3e-3
    rounds: int = 1
    rollouts: int = 150
    expert_sigma: float = 0.7
    expert_sigma_depth: float = 0.7
    partial_share: float = 0.0
    rollout_share: float = 0.0
    expert_claim_bins: float = 4.2
    expert_claim_depth: float | None = 100.0
    rollout_sharpness: float = 3.0
    expert_stop_ratio: float | None = 1.25
    trainable: str = "pointer"
    first_round: int = 1
    eos_shift: float = 0.0
    real_fraction: float = 0.0
    real_root: str = ""
    sharpness: float | None = 3.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.sharpness is not None and self.sharpness <= 0:
            raise RigError(f"sharpness must be positive; got {self.sharpness}")
        if self.trainable not in TRAINABLE:
            raise RigError(f"trainable must be one of {TRAINABLE}; got {self.trainable!r}")
        if self.eos_shift < 0:
            raise RigError(f"eos_shift is a spread in nats, not negative; got {self.eos_shift}")
        if not 0.0 <= self.real_fraction < 1.0:
            raise RigError(f"real_fraction is a share in [0, 1); got {self.real_fraction}")
        if self.first_round < 1:
            raise RigError(f"first_round counts DAgger rounds from 1; got {self.first_round}")


@dataclass
class _Prompted:
    """One sample with its drawing, ready to score or decode."""

    sample: object
    view: object
    latents: torch.Tensor  # (1, L, Ds)
    prompt: torch.Tensor  # (1, M, C)
    pixels: torch.Tensor  # (1, 3, H, W)
    state: PointerState  # never stepped: `fresh` copies it

    def fresh(self) -> PointerState:
        """A new state for one sequence of this drawing (the lift is done once, in `prompted`)."""
        return copy.deepcopy(self.state)


def build(job: SkeletonPointerJob) -> tuple[SkeletonGenerator, torch.nn.Module]:
    """The job's generator with its pointer (fresh, or the one ``job.generator`` carries), the visual encoder, and
    only the pointer parameters ``job.trainable`` names left trainable."""
    from ..hub import load_config, load_pretrained
    from ..models.skeleton_generator import SkeletonGeneratorConfig
    from ..models.visual_encoder import VisualEncoder

    base = load_config(SkeletonGeneratorConfig, job.generator)
    gen = SkeletonGenerator(SkeletonGeneratorConfig(**{**vars(base), "pointer": True, "pointer_hidden": job.hidden}))
    src = load_pretrained(SkeletonGenerator, job.generator)
    missing, unexpected = gen.load_state_dict(src.state_dict(), strict=False)
    if unexpected or any(not k.startswith("pointer.") for k in missing):
        raise RigError(f"{job.generator} does not match the pointer generator: {missing[:3]} {unexpected[:3]}")
    set_trainable(gen, job.trainable)
    return gen.eval(), load_pretrained(VisualEncoder, job.visual).requires_grad_(False).eval()


@torch.no_grad()
def prompted(samples: list, gen: SkeletonGenerator, visual, seed: int, partial_share: float = 0.0) -> list[_Prompted]:
    """Draw, parse and lift each sample's prompt; samples whose drawing cannot be read are skipped.

    A ``partial_share`` of them (chosen by a seeded draw per sample) are drawn from part of their rig.
    """
    from ..bench.partial import MODES, drawn_joints, drawn_part  # the drop modes are plain skeleton operations
    from ..prompts import skeleton_prompt
    from ..render import render_buffers
    from ..sketch import _as_sketch, lifted_drawing

    points = point_features(samples, gen.config.backbone.shape.num_points, seed)
    out = []
    for i, s in enumerate(tqdm(samples, desc="prompts", leave=False)):
        view = default_view(s)
        buffers = render_buffers(s.mesh, view)
        drawn = s.skeleton
        rng = np.random.default_rng([seed, i, 18])
        if rng.random() < partial_share:
            mode = list(MODES)[i % len(MODES)]
            drawn = drawn_part(s.skeleton, drawn_joints(s.skeleton, mode, [seed, i]))
        img = skeleton_prompt(s.mesh, drawn, view, sample_seed(seed, i), buffers=buffers)
        try:
            sketch = _as_sketch(img, view)
            state = PointerState(*lifted_drawing(s.mesh, sketch, buffers=buffers))
        except RigError:
            continue
        pixels = image_tensor(sketch.image)[None]
        out.append(
            _Prompted(s, view, gen.backbone.encode_shape(points[i : i + 1]), visual.encode(pixels), pixels, state)
        )
    return out


@torch.no_grad()
def teacher_example(p: _Prompted, gen: SkeletonGenerator) -> Example:
    """The target rig's tokens with the frozen generator's logits and the pointer's inputs."""
    from ..models.sketch_pointer import sequence_inputs
    from ..prompts.positions import anchor_positions

    tokens = SkeletonTokenizer().encode(p.sample.skeleton)
    t = torch.tensor(tokens)[None]
    anchors = torch.from_numpy(anchor_positions(p.view, tokens))[None, :-1] if gen.config.spatial else None
    logits = gen.forward(p.latents, t[:, :-1], p.prompt, anchors, p.pixels)[0]
    return Example(torch.log_softmax(logits, -1).half(), t[0, 1:], sequence_inputs(p.fresh(), tokens))


@torch.no_grad()
def rollout_example(p: _Prompted, gen: SkeletonGenerator, job: SkeletonPointerJob) -> Example | None:
    """The pointer decodes freely; each visited state is labelled by the ground-truth expert (module docstring),
    whose spreads and claim test are the ``expert_*`` fields of ``job``."""
    from ..prompts.positions import view_positions
    from ..sketch import view_rays

    sk = p.sample.skeleton
    edges = np.array([(j, int(q)) for j, q in enumerate(sk.parents) if q >= 0], np.int64).reshape(-1, 2)
    expert = SketchGuide(
        sk.joints, edges, view_rays(p.view, sk.joints), sigma_uv=job.expert_sigma, sigma_depth=job.expert_sigma_depth,
        claim_chi2=(job.expert_claim_bins / job.expert_sigma) ** 2, claim_sigma_depth=job.expert_claim_depth,
    )  # fmt: skip
    grammar, state = GrammarState(), p.fresh()  # the decoder steps the state; the observer reads it first
    expert.step(gen.config.backbone.bos_id)
    grammar.step(gen.config.backbone.bos_id)
    rows, logps, targets = [], [], []

    def observe(net: torch.Tensor, tok: int) -> None:
        mask = torch.from_numpy(grammar.mask().copy())
        best = int((net + torch.from_numpy(expert.log_potential())).masked_fill(~mask, float("-inf")).argmax())
        if job.expert_stop_ratio is not None and grammar.at_joint_boundary and mask[EOS]:
            n = len(state.joints)
            if n >= job.expert_stop_ratio * sk.num_joints or (n >= sk.num_joints and not state.uncovered.any()):
                best = EOS
        logps.append(torch.log_softmax(net, -1).half())
        targets.append(best)
        rows.append(state.inputs())
        expert.step(tok)
        grammar.step(tok)

    opts = DecodeOptions(max_joints=min(2 * sk.num_joints + 4, 128))
    try:
        gen.generate_tokens(
            p.latents, p.prompt, opts, project=partial(view_positions, p.view), prompt_image=p.pixels,
            pointer=state, observe=observe,
        )  # fmt: skip
    except RigError:
        pass  # a rollout that cannot close the tree still labels the states it visited
    if not rows:
        return None
    return Example(torch.stack(logps), torch.tensor(targets), PointerInputs.stack(rows))


def train_pointer(job: SkeletonPointerJob, samples: list, *, resume: bool = False) -> dict:
    """Teacher forcing, then ``job.rounds`` of DAgger; saves the generator with its pointer to ``job.out``.

    Args:
        job: the job config.
        samples: objects with ``.mesh`` and ``.skeleton`` (the target rig).
        resume: continue after the last phase ``job.out/checkpoint.pt`` finished (its rollouts are kept).

    Returns:
        ``{"out", "log"}``: one log row per phase (examples, first and last losses, seconds).
    """
    from ..hub import save_pretrained

    seed_everything_for_job(job.seed)
    out = Path(job.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    gen, visual = build(job)
    pool = prompted(samples, gen, visual, job.seed, job.partial_share)
    if not pool:
        raise RigError("No training sample has a drawing that can be read.")
    ckpt = out / "checkpoint.pt"
    start = 0 if job.first_round == 1 else 1  # a continued job does not repeat the teacher-forcing phase alone
    state = torch.load(ckpt, weights_only=False) if resume and ckpt.exists() else {"phase": start, "log": []}
    if "pointer" in state:
        gen.pointer.load_state_dict(state["pointer"])
    examples = [teacher_example(p, gen) for p in tqdm(pool, desc="teacher forcing", leave=False)]
    examples += state.get("rollouts", [])
    for phase in range(state["phase"], job.rounds + 1):
        if phase:  # DAgger: roll the current pointer out, label with the expert, aggregate
            first = (job.first_round + phase - 2) * job.rollouts
            chosen = [pool[(first + k) % len(pool)] for k in range(min(job.rollouts, len(pool)))]
            gen.pointer.sharpness = job.rollout_sharpness
            new = [rollout_example(p, gen, job) for p in tqdm(chosen, desc=f"rollouts {phase}")]
            gen.pointer.sharpness = gen.config.pointer_sharpness  # the saved model decodes as its config says
            state.setdefault("rollouts", []).extend(e for e in new if e is not None)
            examples += [e for e in new if e is not None]
        losses = fit_pointer(gen, examples, steps=job.steps, batch_size=job.batch_size, lr=job.lr,
                             seed=job.seed + phase, first_rollout=len(pool),
                             rollout_share=job.rollout_share, eos_shift=job.eos_shift)  # fmt: skip
        state["log"].append({"phase": phase, "examples": len(examples), "loss_first": losses[0],
                             "loss_last": float(np.mean(losses[-20:])), "s": time.perf_counter() - t0})  # fmt: skip
        state.update(phase=phase + 1, pointer=gen.pointer.state_dict())
        torch.save(state, ckpt)
        print(state["log"][-1], flush=True)
    what = "a learned sketch pointer" if job.trainable == "pointer" else "its sketch pointer's boundary head"
    rounds = f"DAgger rounds {job.first_round}-{job.first_round + job.rounds - 1}" if job.rounds else "no DAgger"
    card = {
        "summary": f"stage 1 generator from {job.generator} (frozen) + {what} trained {job.steps} steps per phase "
        f"({'teacher forcing, then ' if start == 0 else ''}{rounds} of {job.rollouts} rollouts) "
        f"on {len(pool)} prompted samples of {job.data}",
        "job": "SkeletonPointerJob", "data": f"{job.data} (split {job.split}, {len(pool)} samples)",
        "log": state["log"], "wall_time_s": round(time.perf_counter() - t0, 1),
    }  # fmt: skip
    if job.real_fraction:
        card["real rigs"] = (
            f"{job.real_fraction:g} of the samples are augmented rigs of the real-train train split "
            f"({job.real_root or 'viprig.real_rigs.REAL_TRAIN'})"
        )
    if job.sharpness is not None:
        gen.set_pointer_sharpness(job.sharpness)
        card["pointer sharpness"] = f"{job.sharpness:g}, set by the job (not chosen on val)"
    save_pretrained(gen, gen.config, out, card=card)
    return {"out": str(out), "log": state["log"]}


def spread(first: list, second: list) -> list:
    """``first`` and ``second`` merged in order, ``second``'s items evenly spaced among ``first``'s."""
    keyed = [((i + 0.5) / len(first), 0, x) for i, x in enumerate(first)]
    keyed += [((k + 0.5) / len(second), 1, x) for k, x in enumerate(second)]
    return [x for *_, x in sorted(keyed, key=lambda t: t[:2])]


def run(job: SkeletonPointerJob, *, resume: bool = False) -> dict:
    """The ``skeleton-pointer`` job: read ``job.data`` (and the real rigs ``job.real_fraction`` asks for) and train
    (see `train_pointer`)."""
    samples = load_synth(job.data, job.split, job.max_samples)
    n_real = real_example_count(len(samples), job.real_fraction)
    if n_real:
        samples = spread(samples, real_samples(train_rigs(job.real_root), n_real, job.seed, len(samples)))
    return train_pointer(job, samples, resume=resume)
