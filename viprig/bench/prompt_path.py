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
        out[name] = float(gen.loss(latents, t, prompt, anchors, pixels if gen.config.sketch_read else None))
    return out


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
