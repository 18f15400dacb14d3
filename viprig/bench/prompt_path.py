"""Does the learned stage-1 prompt path read the drawing? Teacher-forced counterfactuals (issue 18).

For each held-out character with two or more valid rigs, the target rig's tokens are scored (mean negative
log-likelihood per token, nats) under four inputs:

- **backbone**: the frozen backbone alone, no prompt;
- **matching**: the generator with the target rig's own skeletal prompt;
- **other variant**: the generator with another valid rig's prompt, same mesh and view;
- **blank**: the generator with the view's rendering and no strokes.

A prompt path that reads the strokes has ``other − matching`` well above 0 (the counterfactual gap); one that
only recognizes the mesh in the rendering has ``blank ≈ matching``; one that hurts new characters has
``blank > backbone``. Nothing here decodes: free-decoding prompt-following is in the ``skeleton`` section.
"""

from __future__ import annotations

import numpy as np
import torch
from PIL import Image
from tqdm import tqdm

from .cases import Case

INPUTS = ("backbone", "matching", "other variant", "blank")


@torch.inference_mode()
def case_nll(rigger, case: Case) -> dict[str, float]:
    """NLL per token of ``case.skeleton``'s tokens under the four inputs of the module docstring.

    Args:
        rigger: a `viprig.Rigger` with a `SkeletonGenerator` and the visual encoder.
        case: a case with ``len(case.variants) >= 2`` (its view is chosen here if not prepared).

    Returns:
        ``{input: nats per token}``.
    """
    from ..models.skeleton_backbone import next_token_loss
    from ..pipeline import _image_tensor, _shape_latents
    from ..prompts import skeleton_prompt
    from ..prompts.positions import anchor_positions
    from ..render import render_buffers
    from ..tokenizer import SkeletonTokenizer
    from ..view_select import select_view

    gen = rigger.skeleton_model
    view = case.view or select_view(case.mesh, case.skeleton)[0]
    buffers = render_buffers(case.mesh, view)
    other = (case.target + 1) % len(case.variants)  # deterministic: the next valid rig of the mesh
    images = {
        "matching": skeleton_prompt(case.mesh, case.skeleton, view, buffers=buffers),
        "other variant": skeleton_prompt(case.mesh, case.variants[other], view, buffers=buffers),
        "blank": Image.fromarray(buffers.color).convert("RGB"),
    }
    tokens = SkeletonTokenizer().encode(case.skeleton)
    t = torch.tensor(tokens, dtype=torch.long)[None]  # (1, T)
    latents = _shape_latents(gen.backbone, case.mesh)  # (1, L, Ds)
    pad = gen.config.backbone.pad_id
    out = {"backbone": float(next_token_loss(gen.backbone(latents, t[:, :-1]), t[:, 1:], pad))}
    anchors = torch.from_numpy(anchor_positions(view, tokens))[None] if gen.config.spatial else None  # (1, T, 3)
    for name, img in images.items():
        pixels = _image_tensor(img)  # (1, 3, H, W) as the pipeline feeds a drawing; every image is the view's size
        prompt = rigger.visual_encoder.encode(pixels)  # (1, M, C)
        pointer = None if name == "blank" else _pointer_inputs(gen, case.mesh, img, view, buffers, tokens)
        out[name] = float(gen.loss(latents, t, prompt, anchors, pixels if gen.config.sketch_read else None, pointer))
    return out


def _pointer_inputs(gen, mesh, image, view, buffers, tokens: list[int]) -> dict[str, torch.Tensor] | None:
    """A pointer model's inputs for a drawing (its joints lifted as the pipeline lifts them); None for others.

    A blank rendering has no drawn joints, so the pipeline gives the pointer nothing to read (it adds 0).
    """
    if gen.pointer is None:
        return None
    from ..models.sketch_pointer import PointerState, collate, sequence_inputs
    from ..sketch import lifted_drawing

    state = PointerState(*lifted_drawing(mesh, image, view, buffers=buffers))
    return collate([sequence_inputs(state, tokens)], len(tokens) - 1)


def evaluate(riggers: dict, cases: list[Case], desc: str) -> dict[str, dict]:
    """`case_nll` of every model on the cases with two or more variants.

    Returns:
        ``{model: {"nll": {input: mean}, "gap": mean(other − matching), "gap_se": its standard error,
        "won": share of cases where matching < other, "n": cases}}``.
    """
    cases = [c for c in cases if len(c.variants) >= 2]
    out = {}
    for name, r in riggers.items():
        rows = [case_nll(r, c) for c in tqdm(cases, desc=f"{desc}: {name}", leave=False)]
        gaps = np.array([x["other variant"] - x["matching"] for x in rows])
        out[name] = {
            "nll": {k: float(np.mean([x[k] for x in rows])) for k in INPUTS},
            "gap": float(gaps.mean()) if len(gaps) else float("nan"),
            "gap_se": float(gaps.std(ddof=1) / np.sqrt(len(gaps))) if len(gaps) > 1 else float("nan"),
            "won": float((gaps > 0).mean() * 100) if len(gaps) else float("nan"),
            "n": len(rows),
        }
    return out


def table(results: dict[str, dict]) -> dict:
    """One row per model: the four NLLs, the gap with its standard error, and the blank prompt's cost."""
    rows = [
        [m, *(r["nll"][k] for k in INPUTS), r["gap"], r["gap_se"], r["won"], r["nll"]["blank"] - r["nll"]["backbone"],
         r["n"]]
        for m, r in results.items()
    ]  # fmt: skip
    cols = ["model", *(f"NLL {k}" for k in INPUTS), "gap (other − matching)", "gap s.e.", "matching wins %",
            "blank − backbone", "n"]  # fmt: skip
    return {"columns": cols, "rows": rows}


# ------------------------------------------------------------------------------------------------- stage 2

SKIN_INPUTS = ("no prompt (backbone)", "matching", "other style")


def skinning_case_l1(rigger, character, variant: int = 0, style: int = 0) -> dict[str, float]:
    """L1 to one weight style of a SynthRig character under three rigidity prompts, the learned path alone.

    The stage-2 counterfactual: the prompt painted from the target style's own weights, the prompt painted from
    another style of the same rig (same mesh, skeleton and view), and no prompt (the backbone alone; the API refuses
    a painting with nothing painted). Call it with a rigger whose level matching is off, so no rule reads the paint.

    Args:
        rigger: a `viprig.Rigger` with a `SkinningPredictor` and the visual encoder.
        character: a `viprig.synth` character with ``num_styles >= 2``.
        variant, style: the rig variant (modulo the character's count) and the target style.

    Returns:
        ``{input: L1}``.
    """
    from .. import metrics
    from ..prompts import rigidity_prompt
    from ..view_select import select_view

    variant %= len(character.variants)
    sk, mesh = character.variants[variant], character.mesh
    target = character.skin(variant, style)
    other = character.skin(variant, (style + 1) % character.num_styles)
    view, _ = select_view(mesh, sk)
    preds = {
        "no prompt (backbone)": rigger.predict_skinning(mesh, sk),
        "matching": rigger.predict_skinning(mesh, sk, rigidity_prompt(mesh, target, view), view),
        "other style": rigger.predict_skinning(mesh, sk, rigidity_prompt(mesh, other, view), view),
    }
    return {k: float(metrics.skinning_prl(w, target)["l1"]) for k, w in preds.items()}


def skinning_table(rows: list[dict[str, float]]) -> dict:
    """Mean L1 under each input, and the gap (other style − matching) with its standard error."""
    gaps = np.array([r["other style"] - r["matching"] for r in rows])
    se = float(gaps.std(ddof=1) / np.sqrt(len(gaps))) if len(gaps) > 1 else float("nan")
    mean = [float(np.mean([r[k] for r in rows])) for k in SKIN_INPUTS]
    won = float((gaps > 0).mean() * 100) if len(gaps) else float("nan")
    cols = [*(f"L1 {k}" for k in SKIN_INPUTS), "gap (other − matching)", "gap s.e.", "matching wins %", "n"]
    return {"columns": ["model", *cols], "rows": [["ViP-Rig (shipped), no level match", *mean, float(gaps.mean()),
                                                   se, won, len(rows)]]}  # fmt: skip
