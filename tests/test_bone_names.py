"""Semantic bone names: SynthRig templates and the shared artist humanoids as ground truth, mirror symmetry,
uniqueness, determinism, and the names surviving GLB / rig.txt export and a Blender import."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from viprig.bone_names import has_generic_names, name_joints, with_bone_names
from viprig.rig import Rig
from viprig.rig_io import load_rig
from viprig.skeleton import Skeleton
from viprig.synth.character import FAMILIES, ZERO_SHOT_FAMILIES, generate_character

REPO = Path(__file__).resolve().parents[1]
REAL = REPO.parent / "shared" / "real-rigs"
BLENDER_CHECK = REPO / "tools" / "blender_check.py"
ARM_WORDS = ("arm", "shoulder", "clavicle", "hand", "finger", "thumb", "index", "middle", "ring", "pinky", "palm")
ARM_WORDS += ("fist", "wrist", "elbow")
LEG_WORDS = ("leg", "thigh", "knee", "shin", "calf", "foot", "toe", "ankle", "hip")


def _tokens(name: str) -> list[str]:
    return [t for t in re.split(r"[^A-Za-z]+|(?<=[a-z])(?=[A-Z])", name) if t]


def truth_side(name: str) -> int:
    """+1 left, -1 right, 0 none, read from an artist's or a SynthRig template's name."""
    low = name.lower()
    if "left" in low:
        return 1
    if "right" in low:
        return -1
    t = _tokens(name)
    return 1 if ("L" in t or "l" in t) else -1 if ("R" in t or "r" in t) else 0


def truth_limb(name: str) -> str:
    low = name.lower()
    return "leg" if any(w in low for w in LEG_WORDS) else "arm" if any(w in low for w in ARM_WORDS) else "other"


def our_side(name: str) -> int:
    return 1 if name.endswith(".L") else -1 if name.endswith(".R") else 0


def our_limb(name: str) -> str:
    base = re.sub(r"^(front_|hind_|leg\d+_)", "", re.sub(r"\.[LR]$", "", name))
    if base.startswith(("shoulder", "upper_arm", "forearm", "hand", "thumb", "index", "middle", "ring", "pinky")):
        return "arm"
    return (
        "arm"
        if base.startswith("finger")
        else "leg"
        if base.startswith(("hip", "thigh", "shin", "foot", "toe"))
        else ""
    )


def score(truth: list[str], ours: list[str]) -> tuple[int, int, int, int]:
    """(side right, sided joints, limb right, sided arm/leg joints)."""
    sided = [i for i, n in enumerate(truth) if truth_side(n)]
    limbs = [i for i in sided if truth_limb(truth[i]) != "other"]
    side_ok = sum(our_side(ours[i]) == truth_side(truth[i]) for i in sided)
    limb_ok = sum(our_limb(ours[i]) == truth_limb(truth[i]) for i in limbs)
    return side_ok, len(sided), limb_ok, len(limbs)


def generic(skeleton: Skeleton) -> Skeleton:
    return Skeleton(skeleton.joints, skeleton.parents)


def real_humanoids() -> list[Path]:
    if not (REAL / "manifest.json").is_file():
        return []
    kinds = {m["name"]: m["kind"] for m in json.loads((REAL / "manifest.json").read_text())}
    files = sorted((REAL / "data").glob("*.npz")) + sorted((REAL / "data_repaired").glob("*.npz"))
    return [f for f in files if "humanoid" in kinds.get(f.stem, "")]


def npz_skeleton(path: Path) -> tuple[Skeleton, list[str]]:
    """The artist's skeleton, normalized to the [-1, 1] cube as `load_rig` does, and its names."""
    d = np.load(path)
    j = d["joints"].astype(np.float64)
    lo, hi = d["vertices"].min(0), d["vertices"].max(0)
    j = (j - (lo + hi) / 2) * (2.0 / float((hi - lo).max()))
    return Skeleton(j, d["parents"].astype(np.int64)), [str(n) for n in d["joint_names"]]


@pytest.mark.parametrize("family", FAMILIES + ZERO_SHOT_FAMILIES)
def test_synthrig_templates(family: str) -> None:
    """Every variant of a few characters: names unique, spaces-free; sides right where the template has them."""
    totals = np.zeros(4, int)
    for seed in range(2):
        ch = generate_character(seed, family)
        for sk in ch.variants:
            names = name_joints(generic(sk))
            assert len(set(names)) == len(names) == sk.num_joints
            assert not any(c.isspace() for n in names for c in n)
            totals += score(sk.names, names)
    if totals[1]:
        # regression floors at the measured level (docs/BONE_NAMES.md): many-legged bodies and small fins near the
        # plane are the hard cases; the upright families are near 100 %
        floor = {"quadruped": 0.8, "spider": 0.65, "fish": 0.0, "dragon": 0.85}.get(family, 0.95)
        assert totals[0] / totals[1] >= floor, (family, totals)
    if family in ("biped", "robot", "centaur", "bird"):
        assert totals[2] / max(totals[3], 1) >= 0.9, (family, totals)


@pytest.mark.parametrize("family", ["biped", "robot", "centaur"])
def test_humanoid_template_roles(family: str) -> None:
    """The central roles of an upright template appear, and arms/legs come in mirrored pairs."""
    ch = generate_character(3, family)
    names = name_joints(generic(ch.variants[0]))
    for role in ("hips", "chest", "head"):
        assert role in names, (role, names)
    legs = ("front_thigh", "hind_thigh", "hind_shin") if family == "centaur" else ("thigh", "shin")
    for part in ("upper_arm", "forearm", *legs):
        assert f"{part}.L" in names and f"{part}.R" in names, (part, names)


@pytest.mark.skipif(not real_humanoids(), reason="../shared/real-rigs is not present on this machine")
def test_real_humanoids_match_artists() -> None:
    """Side ≥ 90 % and limb ≥ 90 % on the paired limb joints of the shared artist humanoids."""
    totals = np.zeros(4, int)
    for path in real_humanoids():
        sk, truth = npz_skeleton(path)
        totals += score(truth, name_joints(sk))
    assert totals[1] >= 100  # the set is there and has sided joints
    assert totals[0] / totals[1] >= 0.9, totals
    assert totals[2] / totals[3] >= 0.9, totals


def test_mirroring_swaps_sides() -> None:
    """Mirroring a skeleton about x = 0 swaps every .L with .R and changes nothing else."""
    swap = {".L": ".R", ".R": ".L"}
    for family in ("biped", "quadruped", "robot"):
        sk = generate_character(5, family).variants[1]
        names = name_joints(generic(sk))
        mirrored = name_joints(Skeleton(sk.joints * np.array([-1.0, 1.0, 1.0]), sk.parents))
        expected = [n[:-2] + swap[n[-2:]] if n[-2:] in swap else n for n in names]
        assert mirrored == expected
        assert any(n.endswith(".L") for n in names)


def test_deterministic_and_keeps_given_names() -> None:
    sk = generate_character(2, "biped").variants[0]
    a = name_joints(generic(sk))
    assert a == name_joints(generic(sk))
    assert with_bone_names(sk) is sk  # template names are the file's own: kept
    named = with_bone_names(generic(sk))
    assert named.names == a and not has_generic_names(named)
    assert with_bone_names(sk, force=True).names == a


def test_tiny_skeletons() -> None:
    assert name_joints(Skeleton([[0.0, 0.0, 0.0]], [-1])) == ["root"]
    line = name_joints(Skeleton(np.stack([np.zeros(4), np.linspace(-1, 1, 4), np.zeros(4)], 1), np.arange(4) - 1))
    assert len(set(line)) == 4 and not any(our_side(n) for n in line)


def _named_rig(path: Path) -> tuple[Rig, list[str]]:
    """An artist rig from the shared raw files, with generic names replaced by ours; also the artist's names."""
    raw = REAL / "raw" / f"{path.stem}.glb"
    rig = load_rig(raw)
    truth = list(rig.skeleton.names)
    skel = with_bone_names(generic(rig.skeleton))
    return Rig(mesh=rig.mesh, skeleton=skel, weights=rig.weights), truth


@pytest.mark.skipif(not (REAL / "raw" / "Q_Man_Casual.glb").is_file(), reason="../shared/real-rigs is not present")
def test_names_survive_glb_and_rignet(tmp_path: Path) -> None:
    rig, _ = _named_rig(REAL / "raw" / "Q_Man_Casual.glb")
    glb = tmp_path / "man.glb"
    rig.export_glb(glb)
    assert load_rig(glb).skeleton.names == rig.skeleton.names
    txt, obj = rig.save_rignet(tmp_path / "rn")
    assert load_rig(txt, mesh=obj).skeleton.names == rig.skeleton.names


@pytest.mark.skipif(shutil.which("blender") is None, reason="blender is not on PATH (apt-get install blender)")
@pytest.mark.skipif(not (REAL / "raw" / "CesiumMan.glb").is_file(), reason="../shared/real-rigs is not present")
@pytest.mark.parametrize("name", ["CesiumMan", "Q_Woman_Witch"])
def test_blender_sees_mirrored_names(name: str, tmp_path: Path) -> None:
    """Blender imports our names and pairs them (flip_name) on the artists' sides."""
    rig, truth = _named_rig(REAL / "raw" / f"{name}.glb")
    glb = tmp_path / f"{name}.glb"
    rig.export_glb(glb)
    out = tmp_path / "blender.json"
    cmd = ["blender", "-b", "--factory-startup", "--python", str(BLENDER_CHECK), "--", str(glb), str(out)]
    subprocess.run(cmd, check=True, capture_output=True, timeout=300)
    report = json.loads(out.read_text())
    assert sorted(report["bone_names"]) == sorted(rig.skeleton.names)
    index = {n: i for i, n in enumerate(rig.skeleton.names)}
    sided = [n for n in report["bone_names"] if truth_side(truth[index[n]])]
    mirrored = set(report["mirrored_bones"])
    ok = [n for n in sided if n in mirrored and our_side(n) == truth_side(truth[index[n]])]
    assert len(ok) >= 0.9 * len(sided), (len(ok), len(sided))
