"""The shipped pipeline gives the rigs it was recorded giving (issue 17: a refactor changes no output).

`tests/golden/pipeline.npz` was written by `tools/golden.py`: auto rig, guided / free / sampled / lifted
skeletons and plain / painted weights on three example meshes, first at commit 36fe70f (before the refactor),
then again each time shipped weights changed on purpose: the geometric-prior skinning predictor (issue 19), the
stage-1 adapters trained on fresh characters and the sketch pointer over them (issue 18). Re-record
(``python tools/golden.py tests/golden/pipeline.npz``) only then.
Skeletons must match exactly (joint positions are dequantized token bins, so any changed token shows);
weights within float rounding (1e-5: the same ops may group differently across thread counts).
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

import viprig

REPO = Path(__file__).resolve().parents[1]
GOLDEN = REPO / "tests" / "golden" / "pipeline.npz"
WEIGHT_ATOL = 1e-5


def _golden_module():
    spec = importlib.util.spec_from_file_location("golden", REPO / "tools" / "golden.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


GOLDEN_TOOL = _golden_module()


@pytest.fixture(scope="module")
def rigger():
    return viprig.load()


@pytest.mark.parametrize("name", GOLDEN_TOOL.EXAMPLES)
def test_pipeline_outputs_match_the_recorded_ones(rigger, name):
    want = np.load(GOLDEN)
    got = GOLDEN_TOOL.cases(rigger, name)
    keys = sorted(k.split("/", 1)[1] for k in want.files if k.startswith(f"{name}/"))
    assert sorted(got) == keys
    for key in keys:
        ref = want[f"{name}/{key}"]
        if key.endswith(".weights"):
            assert got[key].shape == ref.shape, key
            np.testing.assert_allclose(got[key], ref, atol=WEIGHT_ATOL, rtol=0, err_msg=key)
        else:
            np.testing.assert_array_equal(got[key], ref, err_msg=key)


def test_generated_skeletons_come_with_mirrored_bone_names(rigger):
    rig = viprig.load_rig(REPO / "assets" / "examples" / "CesiumMan.glb")
    view = rigger.select_view(rig.mesh)
    names = rigger.generate_skeleton(rig.mesh, viprig.skeleton_prompt(rig.mesh, rig.skeleton, view), view).names
    assert len(set(names)) == len(names)
    left = {n[:-2] for n in names if n.endswith(".L")}
    right = {n[:-2] for n in names if n.endswith(".R")}
    assert left and left == right, names  # every sided bone has its mirror, as Blender's Symmetrize needs
