"""Record the shipped pipeline's outputs on the example meshes, for the refactor-equivalence test.

    python tools/golden.py tests/golden/pipeline.npz

Only the public API is called (DESIGN §2), so the same script runs on the code before and after a
refactor; `tests/test_golden.py` recomputes every case and compares. Each case is a skeleton
(joints, parents) or a weight matrix, keyed ``<mesh>/<case>``.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import numpy as np

import viprig

REPO = Path(__file__).resolve().parents[1]
EXAMPLES = ("synth_biped", "CesiumMan", "Fox_Khronos")  # a SynthRig character and two artist rigs


def cases(rigger: viprig.Rigger, name: str) -> dict[str, np.ndarray]:
    """Every recorded output for one example mesh.

    Args:
        rigger: the loaded pipeline.
        name: an example under ``assets/examples`` (a rigged GLB: its rig gives the prompts).

    Returns:
        ``{case: array}``: skeletons as ``<case>.joints`` / ``<case>.parents``, weights as ``<case>.weights``.
    """
    rig = viprig.load_rig(REPO / "assets" / "examples" / f"{name}.glb")
    mesh, gt = rig.mesh, rig.skeleton
    view = rigger.select_view(mesh)
    sketch = viprig.skeleton_prompt(mesh, gt, view)
    paint = viprig.rigidity_prompt(mesh, rig.weights, view)
    out: dict[str, np.ndarray] = {}
    skeletons = {
        "auto": rigger.generate_skeleton(mesh, view=view, seed=0),
        "guided": rigger.generate_skeleton(mesh, prompt=sketch, view=view, seed=0),
        "free": rigger.generate_skeleton(mesh, prompt=sketch, view=view, seed=0, guidance=False),
        "sampled": rigger.generate_skeleton(mesh, prompt=sketch, view=view, seed=3, temperature=0.8, top_p=0.9),
        "lift": rigger.generate_skeleton(mesh, prompt=sketch, view=view, method="lift"),
    }
    for key, skel in skeletons.items():
        out[f"{key}.joints"], out[f"{key}.parents"] = skel.joints, skel.parents
    out["skin_plain.weights"] = rigger.predict_skinning(mesh, gt, view=view)
    out["skin_painted.weights"] = rigger.predict_skinning(mesh, gt, prompt=paint, view=view)
    return out


def record(path: str | os.PathLike) -> None:
    """Write every example's cases to one ``.npz`` at ``path``."""
    rigger = viprig.load()
    arrays = {f"{name}/{k}": v for name in EXAMPLES for k, v in cases(rigger, name).items()}
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **arrays)
    print(f"{len(arrays)} arrays from {viprig.__file__} -> {path}")


if __name__ == "__main__":
    record(sys.argv[1] if len(sys.argv) > 1 else REPO / "tests" / "golden" / "pipeline.npz")
