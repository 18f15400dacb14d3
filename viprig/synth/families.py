"""Family builders for legged characters: bipeds, robots, quadrupeds, dragons and (zero-shot) centaurs.

Each builder fills an `Anatomy` with chains, SDF primitives and accessories from a seeded generator.
Chain 0 is always the spine (the default root chain).
"""

from __future__ import annotations

import numpy as np

from . import parts
from .anatomy import Anatomy, Chain, frame
from .parts import FWD, UP


def _bend(d: np.ndarray, toward: np.ndarray, angle: float) -> np.ndarray:
    """Rotate unit vector ``d`` by ``angle`` towards ``toward`` (in their common plane)."""
    t = toward - (toward @ d) * d
    t /= max(np.linalg.norm(t), 1e-9)
    return (np.cos(angle) * d + np.sin(angle) * t).astype(np.float32)


def humanoid_upper(anat: Anatomy, rng: np.random.Generator, spine: int, organic: bool, chest_w: float) -> None:
    """Neck, head, arms and hands on top of chain ``spine`` (shared by bipeds, robots and centaurs)."""
    r0 = anat.min_radius
    top = anat.start(spine, 1.0)
    neck_len = rng.uniform(0.08, 0.18)
    neck = parts.smooth(
        anat, "neck", "neck", spine, 1.0, [top + [0, neck_len, 0.02]], [rng.uniform(1.2, 1.6) * r0] * 2, (1, 3)
    )
    parts.body(anat, neck, organic)
    head_r = rng.uniform(0.11, 0.16)
    hi = parts.head(anat, neck, [0, 1, rng.uniform(0.0, 0.15)], rng.uniform(1.6, 2.1) * head_r, head_r, rng, organic)
    if rng.random() < 0.35:
        parts.helmet(anat, hi, head_r)
    alpha = np.deg2rad(rng.uniform(25, 90))  # arm angle from hanging: A-pose .. T-pose
    beta = np.deg2rad(rng.uniform(0, 55))  # elbow bend, forwards
    ua, fa, hl = rng.uniform(0.26, 0.36), rng.uniform(0.24, 0.32), rng.uniform(0.1, 0.14)
    att = rng.uniform(0.86, 0.95)
    start = anat.start(spine, att)
    shoulder = start + np.array([chest_w, -0.02, 0], np.float32)
    d_up = np.array([np.sin(alpha), -np.cos(alpha), 0], np.float32)
    elbow = shoulder + ua * d_up
    d_fore = _bend(d_up, FWD, beta)
    wrist = elbow + fa * d_fore
    tip = wrist + hl * d_fore
    ru = rng.uniform(1.2, 1.6) * r0
    arms = parts.pair(
        anat, "arm", "arm", spine, att, [shoulder, elbow, wrist, tip], [ru, ru, 0.9 * ru, 0.8 * ru, r0], drop_first=True
    )
    n_fingers = int(rng.choice([0, 3, 4, 5]))
    for ai in arms:
        parts.body(anat, ai, organic)
        parts.hand(anat, ai, rng, n_fingers, organic)
    if rng.random() < 0.3:
        for ai in arms:
            parts.pad(anat, ai, float(anat.chains[ai].knot_t[1]), 1.5 * ru)
    if rng.random() < 0.3:
        parts.sword(anat, arms[1], rng.uniform(0.4, 0.7))
    if rng.random() < 0.3:
        parts.shield(anat, arms[0], rng.uniform(0.12, 0.2))


def biped(rng: np.random.Generator, family: str = "biped") -> Anatomy:
    """Humanoid standing on two legs; ``family="robot"`` builds it from rigid boxes with hard seams."""
    organic = family != "robot"
    anat = Anatomy(family, min_radius=0.045)
    leg, torso = rng.uniform(0.75, 1.0), rng.uniform(0.5, 0.7)
    w_hip, w_chest = rng.uniform(0.1, 0.15), rng.uniform(0.13, 0.2)
    depth = rng.uniform(0.09, 0.13)
    lean = rng.uniform(-0.06, 0.06)
    pelvis = np.array([0, leg, 0], np.float32)
    pts = [pelvis + [0, torso * f, lean * f + 0.02 * np.sin(np.pi * f)] for f in (0.0, 0.35, 0.7, 1.0)]
    spine = anat.add(Chain("spine", "spine", pts, [depth] * 4, smooth=True, segs=(2, 6)))
    parts.body(anat, spine, organic)
    sp = anat.chains[spine]
    parts.blob(anat, spine, sp.point_at(0.1)[0], [w_hip * 1.1, 0.13, depth * 1.1], organic=organic)
    parts.blob(anat, spine, sp.point_at(0.72)[0], [w_chest * 1.05, torso * 0.3, depth * 1.15], organic=organic)
    anat.front_attach = 0.9
    humanoid_upper(anat, rng, spine, organic, w_chest)
    _biped_legs(anat, rng, spine, organic, pelvis, w_hip)
    if organic and rng.random() < 0.25:
        parts.tail(anat, spine, 0.0, [0, -0.5, -1], rng.uniform(0.4, 0.8), 1.4 * anat.min_radius, rng)
    if rng.random() < 0.35:
        parts.plate(anat, spine, 0.7, [0, 0, depth * 1.05], [w_chest * 1.6, torso * 0.45, 0.03])
    if rng.random() < 0.2:
        parts.plate(anat, spine, 0.65, [0, 0, -depth * 1.2], [w_chest * 1.3, torso * 0.5, 0.12], direction=-FWD)
    if not organic and rng.random() < 0.6:
        head = next(i for i, c in enumerate(anat.chains) if c.name == "head")
        parts.horn(anat, head, 1.0, [0, 0.1, 0], 0.25, 0.015, UP)
    return anat


def _biped_legs(anat: Anatomy, rng, spine: int, organic: bool, pelvis: np.ndarray, w_hip: float) -> None:
    r0 = anat.min_radius
    gamma = np.deg2rad(rng.uniform(0, 12))  # leg spread
    kappa = np.deg2rad(rng.uniform(0, 35))  # knee bend
    hip = pelvis + np.array([0.8 * w_hip, -0.06, 0], np.float32)
    drop = float(hip[1]) - 0.1
    seg = drop / (2 * np.cos(kappa / 2) * np.cos(gamma))
    down = np.array([np.sin(gamma), -np.cos(gamma), 0], np.float32)
    knee = hip + seg * _bend(down, FWD, kappa / 2)
    ankle = knee + seg * _bend(down, -FWD, kappa / 2)
    ball = ankle + np.array([0, -0.05, 0.1], np.float32)
    toe = ball + np.array([0, 0, 0.07], np.float32)
    rt = rng.uniform(1.5, 2.0) * r0
    legs = parts.pair(
        anat,
        "leg",
        "leg",
        spine,
        0.0,
        [hip, knee, ankle, ball, toe],
        [rt, rt, 0.8 * rt, 0.65 * rt, r0 * 1.1, r0],
        drop_first=True,
        optional_knots=(4,),
    )
    for li in legs:
        parts.body(anat, li, organic)
        ch = anat.chains[li]
        parts.blob(anat, li, (ch.points[3] + ch.points[5]) / 2 + [0, -0.01, 0], [1.4 * r0, r0, 0.13], organic=organic)
    if rng.random() < 0.25:
        for li in legs:
            parts.pad(anat, li, float(anat.chains[li].knot_t[2]), 1.2 * rt)


def quadruped(rng: np.random.Generator, family: str = "quadruped") -> Anatomy:
    """Four-legged animal; ``dragon`` adds wings and horns; ``centaur`` replaces neck+head with a human torso."""
    anat = Anatomy(family, min_radius=0.045)
    r0 = anat.min_radius
    length, leg_h = rng.uniform(0.9, 1.3), rng.uniform(0.45, 0.75)
    rb = rng.uniform(0.14, 0.22)
    sag = rng.uniform(-0.05, 0.05)
    pts = [
        np.array([0, leg_h + rb * 0.4 + sag * np.sin(np.pi * f), length * (f - 0.5)], np.float32)
        for f in (0.0, 0.33, 0.66, 1.0)
    ]
    spine = anat.add(Chain("spine", "spine", pts, [rb * 0.8] * 4, smooth=True, segs=(2, 6)))
    parts.body(anat, spine, True)
    sp = anat.chains[spine]
    parts.blob(anat, spine, sp.point_at(0.5)[0], [rb, rb * 1.05, length * 0.55])
    parts.blob(anat, spine, sp.point_at(0.85)[0], [rb * 1.05, rb * 1.15, length * 0.2])
    anat.front_attach = 0.9
    for att, front in ((0.9, True), (0.08, False)):
        start = anat.start(spine, att)
        top = start + np.array([rb * 0.7, -rb * 0.6, 0], np.float32)
        drop = float(top[1]) - 0.07
        s = drop / 2.0
        kb = np.deg2rad(rng.uniform(5, 30)) * (1 if front else -1)
        knee = top + s * _bend(-UP, FWD, -kb)
        ankle = knee + s * _bend(-UP, FWD, kb)
        ball = ankle + np.array([0, -0.04, 0.06], np.float32)
        toe = ball + np.array([0, -0.01, 0.06], np.float32)
        rl = rng.uniform(1.4, 1.9) * r0
        name = "leg_front" if front else "leg_back"
        legs = parts.pair(
            anat,
            name,
            "leg",
            spine,
            att,
            [top, knee, ankle, ball, toe],
            [rl, rl * 1.2, rl, 0.8 * rl, r0, r0],
            drop_first=True,
            optional_knots=(4,),
        )
        for li in legs:
            parts.body(anat, li, True)
    tail_len = rng.uniform(0.3, 0.9) * (1.5 if family == "dragon" else 1.0)
    parts.tail(anat, spine, 0.0, [0, rng.uniform(-0.6, 0.4), -1], tail_len, rng.uniform(1.1, 1.7) * r0, rng)
    if family == "centaur":
        _centaur_torso(anat, rng, spine)
        return anat
    phi = np.deg2rad(rng.uniform(20, 70))
    neck_len = rng.uniform(0.25, 0.5)
    top = anat.start(spine, 1.0)
    d = np.array([0, np.sin(phi), np.cos(phi)], np.float32)
    neck_pts = [top + neck_len * 0.5 * d + [0, 0.02, 0], top + neck_len * d]
    neck = parts.smooth(anat, "neck", "neck", spine, 1.0, neck_pts, [rb * 0.6, rb * 0.5, rb * 0.45], (1, 4))
    parts.body(anat, neck, True)
    head_r = rng.uniform(0.09, 0.13)
    hd = _bend(FWD, -UP, np.deg2rad(rng.uniform(0, 40)))
    hi = parts.head(anat, neck, hd, rng.uniform(2.2, 3.0) * head_r, head_r, rng, True)
    if family == "dragon":
        _wings(anat, rng, spine, 0.78, rb, membrane=True)
        for sign in (1, -1):
            parts.horn(anat, hi, 0.45, [sign * 0.6 * head_r, 0.7 * head_r, 0], 0.2, 0.03, [sign * 0.3, 1, -0.6])
    if rng.random() < 0.3:
        parts.shell(anat, spine, [rb * 1.35, rb * 0.7, length * 0.5], rb * 0.55)
    elif rng.random() < 0.35:
        parts.plate(anat, spine, 0.5, [0, rb * 1.0, 0], [length * 0.3, rb * 1.6, 0.05], direction=UP)
    if rng.random() < 0.3:
        parts.ring(anat, neck, 0.4, rb * 0.62, 0.05)
    return anat


def _centaur_torso(anat: Anatomy, rng, spine: int) -> None:
    torso = rng.uniform(0.4, 0.55)
    top = anat.start(spine, 1.0)
    pts = [top + [0, torso * f, 0.05 * f] for f in (0.4, 0.75, 1.0)]
    depth = rng.uniform(0.08, 0.11)
    ti = parts.smooth(anat, "torso", "spine", spine, 1.0, pts, [depth * 1.2, depth, depth, depth], (2, 4))
    parts.body(anat, ti, True)
    w_chest = rng.uniform(0.12, 0.17)
    parts.blob(anat, ti, anat.chains[ti].point_at(0.72)[0], [w_chest, torso * 0.28, depth * 1.1])
    humanoid_upper(anat, rng, ti, True, w_chest)


def _wings(anat: Anatomy, rng, spine: int, att: float, rb: float, membrane: bool) -> list[int]:
    """Wing pair: a knotted arm-like chain plus thin blades (membrane or feathers) along forearm and hand."""
    r0 = anat.min_radius
    spread = rng.uniform(0.0, 1.0)  # 0 folded back along the body, 1 fully spread
    start = anat.start(spine, att)
    shoulder = start + np.array([rb * 0.8, rb * 0.5, 0], np.float32)
    out = np.array([1, 0.25, 0], np.float32)
    back = np.array([0.35, 0.1, -1], np.float32)
    d1 = spread * out + (1 - spread) * back
    d1 /= np.linalg.norm(d1)
    ua, fa, hl = (rng.uniform(0.22, 0.32) for _ in range(3))
    elbow = shoulder + ua * d1
    d2 = _bend(d1, -FWD, np.deg2rad(rng.uniform(10, 40)))
    wrist = elbow + fa * d2
    tip = wrist + hl * _bend(d2, FWD, np.deg2rad(rng.uniform(0, 30)))
    wings = parts.pair(
        anat,
        "wing",
        "wing",
        spine,
        att,
        [shoulder, elbow, wrist, tip],
        [1.5 * r0, 1.4 * r0, 1.1 * r0, r0, r0],
        drop_first=True,
    )
    chord = rng.uniform(0.15, 0.28) if membrane else rng.uniform(0.12, 0.2)
    for wi in wings:
        parts.body(anat, wi, True)
        ch = anat.chains[wi]
        for k in (2, 3):
            a, b = ch.points[k], ch.points[k + 1]
            d = b - a
            ln = float(np.linalg.norm(d))
            # blade's long axis along the bone, chord pointing backwards, thin vertically
            rot = frame(d, UP)
            anat.blob(
                wi,
                (a + b) / 2 + np.array([0, 0, -chord * 0.45], np.float32),
                [chord * 0.6, r0 * 0.9, ln * 0.55],
                rot,
                blend=0.03,
            )
    return wings
