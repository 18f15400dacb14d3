"""Decoding of a `SkeletonGenerator`: grammar-constrained, seeded, one KV cache per layer, one mesh at a time.

`SkeletonGenerator.generate_tokens` and `generate` call `decode_tokens`; it lives apart so the model file
stays about the model. The loop keeps three things in step with the tokens: the grammar
(`viprig.tokenizer.GrammarState`), the anchors of a spatial model (`viprig.tokenizer.AnchorTracker`, projected
into the prompt view) and the adapters' view of them (the hook's ``at``), so every step reads what teacher
forcing trained on.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from ..errors import RigError
from ..skeleton import MAX_JOINTS
from ..tokenizer import NUM_BINS, AnchorTracker, SkeletonTokenizer
from .decode_options import DecodeOptions
from .sketch_guidance import SketchGuide
from .sketch_pointer import PointerState

MAX_BONE_TOKENS = 7  # BRANCH + 3 parent bins + 3 joint bins
Projector = Callable[[np.ndarray], np.ndarray]  # (N, 3) model-frame points -> (N, 3) (u, v, visible) in the view


@torch.no_grad()
def decode_tokens(
    model,
    shape_latents: torch.Tensor,
    prompt_tokens: torch.Tensor | None = None,
    options: DecodeOptions | None = None,
    *,
    project: Projector | None = None,
    prompt_image: torch.Tensor | None = None,
    guide: SketchGuide | None = None,
    pointer: PointerState | None = None,
    observe: Callable[[torch.Tensor, int], None] | None = None,
    offsets: list[float] | None = None,
) -> list[int]:
    """Decode one token sequence ``[BOS, …, EOS]`` of ``model`` (a `SkeletonGenerator`).

    See `SkeletonGenerator.generate` for the arguments; raises `RigError` for bad ones or when decoding
    cannot close the tree. ``observe(logits, token)``, when given, sees every step's logits of the network
    (before the pointer and the guide) and the token picked, before any state takes it (training rollouts).
    ``offsets``, when given, is filled with one `sub_bin_offset` per token (0 for BOS and non-coordinates),
    for `viprig.tokenizer.SkeletonTokenizer.decode`.
    """
    options = options if options is not None else DecodeOptions()
    greedy, temperature, top_k, top_p = options.greedy, options.temperature, options.top_k, options.top_p
    max_joints, use_cache = options.max_joints, options.use_cache
    if shape_latents.ndim == 2:
        shape_latents = shape_latents[None]
    if prompt_tokens is not None and prompt_tokens.ndim == 2:
        prompt_tokens = prompt_tokens[None]
    if shape_latents.shape[0] != 1 or (prompt_tokens is not None and prompt_tokens.shape[0] != 1):
        raise RigError("generate decodes one mesh at a time; pass a batch of size 1.")
    if not greedy and temperature <= 0:
        raise RigError(f"temperature must be positive for sampling; got {temperature}.")
    b = model.config.backbone
    max_joints = MAX_JOINTS if max_joints is None else int(max_joints)
    if not 1 <= max_joints <= MAX_JOINTS:
        raise RigError(f"max_joints must lie in [1, {MAX_JOINTS}]; got {max_joints}.")
    grammar = SkeletonTokenizer(max_joints).grammar()
    if b.vocab_size != len(grammar.mask()):
        raise RigError(f"The backbone's vocabulary ({b.vocab_size}) is not the tokenizer's ({len(grammar.mask())}).")
    gen = torch.Generator().manual_seed(int(options.seed))  # CPU: the same seed gives the same skeleton anywhere
    spatial = model.config.spatial and prompt_tokens is not None and len(model.adapters) > 0
    if spatial and project is None:
        raise RigError("A spatial skeleton generator needs the prompt view's projection (project=...).")
    if spatial and model.image_read is not None and prompt_image is None:
        raise RigError("A sketch-reading skeleton generator needs the prompt image (prompt_image=...).")
    image = None if prompt_image is None else (prompt_image if prompt_image.ndim == 4 else prompt_image[None])
    tracker, anchors = AnchorTracker(), []  # anchors: (u, v, visible) of each token so far

    def add_anchor(tok: int) -> torch.Tensor:
        p = tracker.step(tok)
        row = np.zeros(3, np.float32) if p is None else np.asarray(project(p[None]), np.float32).reshape(3)
        anchors.append(torch.from_numpy(row))
        return torch.stack(anchors[-1:] if use_cache else anchors)[None]  # (1, n, 3)

    z = None if prompt_tokens is None else model.encode_prompt(prompt_tokens)
    prefix = model._prefix(shape_latents, z)
    P = prefix.shape[1]
    hook = model._hook(z, cached=use_cache, image=None if image is None else image.to(prefix))
    caches = [{} for _ in model.backbone.blocks] if use_cache else None
    tokens = [b.bos_id]
    if offsets is not None:
        offsets.append(0.0)
    grammar.step(b.bos_id)
    if guide is not None:
        guide.step(b.bos_id)
    pointer = pointer if model.pointer is not None and pointer is not None and pointer.num_candidates else None
    if pointer is not None:
        pointer.step(b.bos_id)
    if spatial:
        hook.at(model._positions(P, add_anchor(b.bos_id).to(prefix)))
    x = torch.cat([prefix, model.backbone.embed_tokens(torch.tensor([tokens], device=prefix.device))], dim=1)
    h = model.backbone.run(x, caches=caches, hook=hook)[0, -1]  # (D,)
    seen: dict[tuple[int, int], list[int]] = {}  # (x, y) bins of complete joints → their z bins
    while True:
        mask = torch.from_numpy(grammar.mask().copy())
        if grammar.pending == 1:
            # The next token closes a joint. Two joints in one bin are one joint, and an AR model that
            # starts repeating itself would loop until max_tokens: never emit a joint twice.
            repeats = seen.get((tokens[-2], tokens[-1]))
            if repeats and mask[: b.pad_id].sum() > len(repeats):
                mask[repeats] = False
        if grammar.at_joint_boundary and len(tokens) + MAX_BONE_TOKENS + 1 > b.max_tokens:
            mask = torch.zeros_like(mask)  # another bone might not fit the position table: stop here
            mask[b.eos_id] = True
        if not mask.any():
            raise RigError(f"Skeleton decoding reached a state with no allowed token after {len(tokens)} tokens.")
        net = model.backbone.logits(h).float().cpu()  # (V,)
        logits = net if pointer is None else net + model.pointer.step_bias(net, pointer)
        if guide is not None:
            logits = logits + torch.from_numpy(guide.log_potential())
        tok = pick_token(logits, mask, greedy=greedy, temperature=temperature, top_k=top_k, top_p=top_p, gen=gen)
        if observe is not None:
            observe(net, tok)
        if offsets is not None:
            offsets.append(sub_bin_offset(logits, mask, tok))
        closes_joint = grammar.pending == 1
        grammar.step(tok)
        tokens.append(tok)
        if guide is not None:
            guide.step(tok)
        if pointer is not None:
            pointer.step(tok)
        if closes_joint:
            seen.setdefault((tokens[-3], tokens[-2]), []).append(tok)
        if tok == b.eos_id:
            return tokens
        if len(tokens) >= b.max_tokens:
            raise RigError(f"Skeleton decoding ran past max_tokens={b.max_tokens} without closing the tree.")
        if spatial:
            pos = add_anchor(tok).to(prefix)
            hook.at(pos if use_cache else model._positions(P, pos))
        if use_cache:
            h = model.backbone.run(model.backbone.embed_token(tok, len(tokens) - 1), caches=caches, hook=hook)[0, -1]
        else:  # recompute the whole sequence: the reference the KV cache must match
            x = torch.cat([prefix, model.backbone.embed_tokens(torch.tensor([tokens], device=prefix.device))], 1)
            h = model.backbone.run(x, hook=hook)[0, -1]


def pick_token(
    logits: torch.Tensor,  # (V,)
    mask: torch.Tensor,  # (V,) bool, True = allowed
    *,
    greedy: bool,
    temperature: float,
    top_k: int,
    top_p: float,
    gen: torch.Generator,
) -> int:
    logits = logits.masked_fill(~mask, float("-inf"))
    if greedy:
        return int(logits.argmax())
    logits = logits / temperature
    if top_k > 0:
        kth = torch.topk(logits, min(top_k, int(mask.sum()))).values[-1]
        logits = logits.masked_fill(logits < kth, float("-inf"))
    probs = torch.softmax(logits, dim=-1)
    if top_p < 1.0:
        sorted_p, order = probs.sort(descending=True)
        # drop a token when the mass before it already reaches top_p (the most likely one always stays)
        drop = (sorted_p.cumsum(0) - sorted_p) >= top_p
        probs = probs.scatter(0, order, sorted_p.masked_fill(drop, 0.0))
    return int(torch.multinomial(probs, 1, generator=gen))


def sub_bin_offset(logits: torch.Tensor, mask: torch.Tensor, token: int, *, radius: int = 2) -> float:
    """Where within its bin a coordinate ``token`` lies: the mean bin of the decoder's distribution near it.

    Tokens are whole bins, but the distribution they were picked from (network, pointer and guide, masked) says
    more: when the bins beside the chosen one carry mass on one side, the joint sits toward that side. Only
    the bins within ``radius`` count, so a second mode elsewhere does not drag the joint toward it. Nothing
    fed back to the decoder changes; `viprig.tokenizer.SkeletonTokenizer.decode` reads joints at bin + offset.

    Args:
        logits: (V,) the final logits of the step.
        mask: (V,) bool, the grammar's allowed tokens.
        token: the token picked.
        radius: half-width of the window, in bins.

    Returns:
        The offset in bins (within ±radius; 0 for a token that is not a coordinate bin).
    """
    if not 0 <= token < NUM_BINS:
        return 0.0
    lo, hi = max(token - radius, 0), min(token + radius, NUM_BINS - 1) + 1
    window = logits[lo:hi].double().masked_fill(~mask[lo:hi], float("-inf"))
    p = torch.softmax(window, dim=0)  # the softmax over the window alone: the same ratios as over the vocabulary
    return float((p * torch.arange(lo - token, hi - token, dtype=p.dtype)).sum())
