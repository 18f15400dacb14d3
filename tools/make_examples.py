"""Write the SynthRig example characters of the app into assets/examples (rigged GLBs, deterministic).

    python tools/make_examples.py

Each file is a test-split character with its first rig variant and rigidity style, so the app shows
a skeleton, heat maps and a rigidity field for it before any model has run.
"""

import os
import sys
from pathlib import Path

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from anywhere without installing

from viprig import Rig  # noqa: E402
from viprig.synth import generate_character, split_seeds  # noqa: E402

OUT = Path(__file__).resolve().parents[1] / "assets" / "examples"
# (file stem, family, index into the test split): families whose silhouettes differ the most.
EXAMPLES = [("synth_biped", "biped", 0), ("synth_quadruped", "quadruped", 1), ("synth_spider", "spider", 2)]


def main() -> None:
    """Generate and export every example."""
    OUT.mkdir(parents=True, exist_ok=True)
    seeds = split_seeds("test", max(i for *_, i in EXAMPLES) + 1)
    for stem, family, index in EXAMPLES:
        character = generate_character(seeds[index], family)
        rig = Rig(mesh=character.mesh, skeleton=character.variants[0], weights=character.skin(0, 0))
        path = rig.export_glb(OUT / f"{stem}.glb")
        print(f"{path}: {len(rig.mesh.faces)} faces, {rig.skeleton.num_joints} joints ({character.variant_names[0]})")


if __name__ == "__main__":
    main()
