"""The paper's published numbers (Tables 1–4 of vip-rig.tex), for reference beside ours.

They are the authors' results on *their* data (Articulation-XL2.0 and ModelsResource) with full-size
pretrained backbones; ours are on SynthRig and the real rigs in ``../shared/real-rigs`` with small CPU
models. The two are not comparable number for number — only the direction of each comparison is.
"""

from __future__ import annotations

from .report import record

_SKEL = ["method", "Art J2J %", "Art J2B %", "Art B2B %", "MR J2J %", "MR J2B %", "MR B2B %"]
_SKIN = ["method", "Art P %", "Art R %", "Art L1", "MR P %", "MR R %", "MR L1"]
# the full ViP-Rig model: its row in the comparison tables is the "Full" row of the ablations
_OURS_SKEL = [2.442, 1.825, 1.558, 3.281, 2.312, 1.916]
_OURS_SKIN = [88.3, 76.6, 0.309, 80.9, 81.9, 0.421]

TABLES = {
    "Table 1 — skeleton generation (paper; Art = Articulation-XL2.0, MR = ModelsResource)": {
        "columns": _SKEL,
        "rows": [
            ["RigNet", 7.587, 6.347, 6.366, 6.375, 5.115, 5.245],
            ["Magic-hier", 3.435, 2.757, 2.393, 4.119, 3.155, 2.780],
            ["UniRig", 3.232, 2.540, 2.124, 3.797, 2.888, 2.437],
            ["Magic-spatial", 3.041, 2.479, 2.099, 3.920, 3.138, 2.712],
            ["Puppeteer", 2.926, 2.193, 1.841, 3.760, 2.745, 2.189],
            ["ViP-Rig", *_OURS_SKEL],
        ],
    },
    "Table 2 — skinning (paper)": {
        "columns": _SKIN,
        "rows": [
            ["GVB", 72.9, 65.5, 0.745, 69.3, 79.2, 0.687],
            ["RigNet", 73.7, 66.1, 0.729, 65.7, 80.2, 0.707],
            ["MagicArti.", 74.6, 71.3, 0.451, 68.1, 80.7, 0.642],
            ["UniRig", 78.7, 52.9, 0.790, 72.3, 68.6, 0.703],
            ["Puppeteer", 87.6, 74.0, 0.335, 79.7, 81.6, 0.443],
            ["ViP-Rig", *_OURS_SKIN],
        ],
    },
    "Table 3 — skeleton fusion ablation (paper)": {
        "columns": ["variant"] + _SKEL[1:],
        "rows": [
            ["Prefix", 3.521, 2.813, 2.596, 3.825, 3.020, 2.571],
            ["CA-4", 3.017, 2.154, 1.901, 3.541, 2.601, 2.112],
            ["CA-2", 2.653, 1.915, 1.672, 3.401, 2.392, 2.053],
            ["Full", *_OURS_SKEL],
        ],
    },
    "Table 4 — skinning injection ablation (paper)": {
        "columns": ["variant"] + _SKIN[1:],
        "rows": [
            ["Explicit", 86.1, 76.0, 0.331, 79.4, 81.6, 0.439],
            ["w/o point", 86.9, 75.8, 0.323, 80.0, 81.5, 0.435],
            ["w/o joint", 87.5, 76.1, 0.314, 80.3, 81.4, 0.430],
            ["Full", *_OURS_SKIN],
        ],
    },
}


def run_paper(args) -> None:
    """Record the published tables as the ``paper`` section, clearly labelled as theirs."""
    record("paper", TABLES, notes=[__doc__.strip().replace("\n", " ")])
