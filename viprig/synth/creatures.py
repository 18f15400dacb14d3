"""Family builders for birds, snakes, spiders/multi-limb, fish and (zero-shot) octopi."""

from __future__ import annotations

import numpy as np

from . import parts
from .anatomy import Anatomy, Chain, frame, mirror
from .families import _wings
from .parts import FWD, UP
from .sdf import Primitive


def bird(rng: np.random.Generator) -> Anatomy:
    """Winged biped: tilted body, S-shaped neck, small head with a beak, feathered wings, toed feet."""
    anat = Anatomy("bird", min_radius=0.04)
    r0 = anat.min_radius
    leg_h = rng.uniform(0.35, 0.6)
    rb = rng.uniform(0.16, 0.24)
    tilt = rng.uniform(0.1, 0.5)
    pelvis = np.array([0, leg_h + 0.1, -0.12], np.float32)
    chest = pelvis + np.array([0, 0.3 * np.sin(tilt) + 0.1, 0.3 * np.cos(tilt)], np.float32)
    spine = anat.add(
        Chain("spine", "spine", [pelvis, (pelvis + chest) / 2, chest], [rb * 0.7] * 3, smooth=True, segs=(1, 3))
    )
    anat.tube(spine)
    d = chest - pelvis
    anat.blob(spine, (pelvis + chest) / 2, [rb, rb * 1.05, 0.5 * float(np.linalg.norm(d)) + rb * 0.5], frame(d, UP))
    anat.front_attach = 0.8
    nl = rng.uniform(0.2, 0.45)
    neck_pts = [chest + [0, nl * 0.5, nl * 0.15], chest + [0, nl, 0.0], chest + [0, nl * 1.1, nl * 0.2]]
    neck = parts.smooth(anat, "neck", "neck", spine, 1.0, neck_pts, [rb * 0.45, 1.3 * r0, 1.2 * r0, 1.2 * r0], (2, 5))
    anat.tube(neck)
    head_r = rng.uniform(0.07, 0.1)
    hi = parts.head(anat, neck, [0, 0.3, 1], 2.0 * head_r, head_r, rng, True)
    hc = anat.chains[hi]
    beak = rng.uniform(1.0, 2.2) * head_r
    anat.prims.append(
        Primitive("cone", hi, hc.point_at(0.6)[0], hc.point_at(0.6)[0] + beak * FWD, 0.9 * head_r, r0, blend=0.02)
    )
    _wings(anat, rng, spine, 0.8, rb, membrane=False)
    start = anat.start(spine, 0.15)
    hip = start + np.array([rb * 0.5, -rb * 0.5, 0], np.float32)
    knee = hip + np.array([0.02, -0.45 * leg_h, 0.08], np.float32)
    ankle = knee + np.array([0, -0.45 * leg_h, -0.06], np.float32)
    foot = np.array([ankle[0], 0.05, ankle[2] + 0.05], np.float32)
    legs = parts.pair(
        anat, "leg", "leg", spine, 0.15, [hip, knee, ankle, foot], [1.4 * r0, 1.3 * r0, r0, r0, r0], drop_first=True
    )
    for li in legs:
        anat.tube(li)
        ch = anat.chains[li]
        f = ch.points[-1]
        for k, ang in enumerate((-0.6, 0.0, 0.6, np.pi)):
            dirn = np.array([np.sin(ang), 0, np.cos(ang)], np.float32)
            tl = 0.1 if ang < 3 else 0.06
            ti = anat.add(
                Chain(
                    f"toe_{ch.name[-1]}_{k}",
                    "digit",
                    [f, f + tl * dirn + [0, -0.01, 0]],
                    [r0, r0],
                    li,
                    1.0,
                    optional=True,
                )
            )
            anat.tube(ti)
    tl = parts.smooth(
        anat,
        "tail",
        "tail",
        spine,
        0.0,
        [pelvis + [0, 0.02, -0.15], pelvis + [0, 0.04, -0.3]],
        [rb * 0.5, 1.2 * r0, r0],
        (1, 3),
    )
    anat.tube(tl)
    anat.blob(tl, pelvis + [0, 0.04, -0.3], [rng.uniform(0.08, 0.15), r0, 0.12], blend=0.03)
    if rng.random() < 0.3:
        parts.ring(anat, legs[0], float(anat.chains[legs[0]].knot_t[2]), 1.5 * r0, 0.04)
    if rng.random() < 0.2:
        parts.helmet(anat, hi, head_r)
    return anat


def snake(rng: np.random.Generator) -> Anatomy:
    """Long sinuous body on the ground (optionally a raised front) with a tapering tail."""
    anat = Anatomy("snake", min_radius=0.045)
    r0 = anat.min_radius
    length = rng.uniform(2.0, 3.0)
    r = rng.uniform(0.08, 0.13)
    amp, waves, phase = rng.uniform(0.1, 0.35), rng.uniform(0.6, 1.6), rng.uniform(0, 2 * np.pi)
    raise_front = rng.random() < 0.4
    n = 12
    pts = []
    for k in range(n):
        f = 1.0 - k / (n - 1)  # spine runs from the tail end (t = 0) to the neck (t = 1); f = 0 at the neck
        z = length * (0.5 - f)
        y = r + (0.35 * (1 - f / 0.25) ** 2 if raise_front and f < 0.25 else 0.0)
        pts.append([amp * np.sin(2 * np.pi * waves * f + phase), y, z])
    spine = anat.add(Chain("spine", "spine", pts, np.linspace(0.8 * r, r, n), smooth=True, segs=(4, 12)))
    anat.tube(spine)
    anat.front_attach = 1.0
    front = np.asarray(pts[-1], np.float32)
    head_r = r * rng.uniform(1.1, 1.5)
    hd = front - np.asarray(pts[-2], np.float32)
    hd[1] = 0
    hd /= np.linalg.norm(hd)
    hi = parts.smooth(anat, "head", "head", spine, 1.0, [front + 2.2 * head_r * hd], [0.7 * r] * 2, (1, 1))
    anat.tube(hi)
    hc = anat.chains[hi]
    anat.blob(hi, hc.point_at(0.55)[0], [head_r, head_r * 0.7, head_r * 1.3], frame(hd, UP))
    j0 = hc.point_at(0.4)[0]
    ji = anat.add(
        Chain("jaw", "jaw", [j0, hc.point_at(1.0)[0] + [0, -0.3 * head_r, 0]], [r0, r0], hi, 0.4, optional=True)
    )
    anat.tube(ji)
    back = np.asarray(pts[0], np.float32) - np.asarray(pts[1], np.float32)
    ti = parts.tail(anat, spine, 0.0, back, rng.uniform(0.4, 0.9), 0.8 * r, rng, curl=1.0, segs=(2, 6))
    if rng.random() < 0.3:
        tc = anat.chains[ti]
        for k in range(3):
            c = tc.point_at(1.0)[0] + (k + 0.5) * 0.05 * back / np.linalg.norm(back)
            anat.accessory(_ellipsoid_mesh(c, [1.4 * r0, 1.1 * r0, 0.03]), ti, 1.0)
    if rng.random() < 0.2:
        parts.helmet(anat, hi, head_r)
    return anat


def spider(rng: np.random.Generator) -> Anatomy:
    """Spider or insect: abdomen + cephalothorax with 3 or 4 leg pairs and optional fangs."""
    anat = Anatomy("spider", min_radius=0.045)
    r0 = anat.min_radius
    h = rng.uniform(0.3, 0.5)
    ra, rc = rng.uniform(0.22, 0.32), rng.uniform(0.14, 0.2)
    rear, front = -ra * 1.8, rc * 1.6
    pts = [[0, h + 0.05, rear], [0, h + 0.04, -ra], [0, h, 0], [0, h, rc * 0.9], [0, h, front]]
    spine = anat.add(Chain("spine", "spine", pts, [r0 * 1.2] * 5, smooth=True, segs=(2, 4)))
    anat.tube(spine)
    anat.blob(spine, [0, h + 0.08, -ra * 1.05], [ra * 0.9, ra * 0.8, ra * 1.05], blend=0.05)
    anat.blob(spine, [0, h, rc * 0.9], [rc, rc * 0.7, rc * 1.05], blend=0.05)
    anat.front_attach = 0.8
    pairs = int(rng.choice([3, 4]))
    sc = anat.chains[spine]
    t_lo, t_hi = float(np.interp(0.2 * rc, [p[2] for p in pts], sc.knot_t)), float(sc.knot_t[3])
    for k in range(pairs):
        att = t_lo + (t_hi - t_lo) * k / max(pairs - 1, 1)
        ang = np.deg2rad(-50 + 100 * k / max(pairs - 1, 1)) + rng.uniform(-0.1, 0.1)
        out = np.array([np.cos(ang), 0, -np.sin(ang)], np.float32)  # first pairs point backwards
        start = anat.start(spine, att)
        span = rng.uniform(0.3, 0.45)
        coxa = start + rc * 0.8 * out
        knee = coxa + span * out + np.array([0, rng.uniform(0.15, 0.3), 0], np.float32)
        ankle = knee + span * 0.9 * out + np.array([0, -0.2, 0], np.float32)
        tip = ankle + 0.25 * out
        tip[1] = 0.05
        rl = rng.uniform(1.1, 1.4) * r0
        legs = parts.pair(
            anat, f"leg_{k}", "leg", spine, att, [coxa, knee, ankle, tip], [rl, rl, rl, r0, r0], drop_first=True
        )
        for li in legs:
            anat.tube(li)
    hc = parts.smooth(anat, "head", "head", spine, 1.0, [[0, h, front + 0.08]], [r0 * 1.1] * 2, (1, 1))
    anat.tube(hc)
    base = anat.start(hc, 0.5)
    for side, fang in (("L", [0.05, -0.08, 0.12]), ("R", mirror([0.05, -0.08, 0.12]))):
        fi = anat.add(
            Chain(f"fang_{side}", "jaw", [base, base + np.asarray(fang, np.float32)], [r0, r0], hc, 0.5, optional=True)
        )
        anat.tube(fi)
    if rng.random() < 0.3:
        parts.plate(anat, spine, 0.2, [0, ra * 0.85, 0], [ra * 1.4, ra * 1.2, 0.04], direction=UP)
    return anat


def fish(rng: np.random.Generator) -> Anatomy:
    """Laterally flattened swimmer with a flexible tail, caudal, dorsal and pectoral fins."""
    anat = Anatomy("fish", min_radius=0.04)
    r0 = anat.min_radius
    length, height = rng.uniform(0.8, 1.2), rng.uniform(0.18, 0.32)
    width = rng.uniform(0.07, 0.12)
    y = 0.5
    pts = [[0, y, -length * 0.5], [0, y, -length * 0.15], [0, y, length * 0.2], [0, y, length * 0.45]]
    spine = anat.add(Chain("spine", "spine", pts, [width * 0.8] * 4, smooth=True, segs=(2, 6)))
    anat.tube(spine)
    anat.blob(spine, [0, y, 0.0], [width, height, length * 0.5], blend=0.05)
    anat.front_attach = 0.75
    bend = rng.uniform(-0.3, 0.3)
    tail_pts = [[length * 0.1 * bend, y, -length * 0.75], [length * 0.25 * bend, y, -length * 0.95]]
    ti = parts.smooth(anat, "tail", "tail", spine, 0.0, tail_pts, [width * 0.7, r0 * 1.1, r0], (1, 4))
    anat.tube(ti)
    tip = np.asarray(tail_pts[-1], np.float32)
    anat.blob(ti, tip + [0, 0, -0.08], [r0, height * rng.uniform(0.8, 1.3), 0.1], blend=0.03)
    hi = parts.smooth(anat, "head", "head", spine, 1.0, [[0, y, length * 0.6]], [width * 0.7, r0], (1, 1))
    anat.tube(hi)
    j0 = anat.start(hi, 0.3)
    ji = anat.add(Chain("jaw", "jaw", [j0, j0 + [0, -0.05, 0.1]], [r0, r0], hi, 0.3, optional=True))
    anat.tube(ji)
    start = anat.start(spine, 0.7)
    pec = parts.pair(
        anat,
        "fin",
        "fin",
        spine,
        0.7,
        [start + [width, -0.05, 0], start + [width + 0.12, -0.1, -0.1]],
        [r0, r0, r0],
        drop_first=True,
    )
    for fi in pec:
        anat.tube(fi)
        c = anat.chains[fi]
        anat.blob(fi, c.points[-1], [0.08, r0, 0.06], blend=0.02)
    ds = anat.start(spine, 0.5)
    di = anat.add(
        Chain(
            "dorsal",
            "fin",
            [ds, ds + [0, height * 0.9, -0.02], ds + [0, height * 1.2, -0.12]],
            [r0, r0, r0],
            spine,
            0.5,
        )
    )
    anat.tube(di)
    anat.blob(di, ds + [0, height * 1.0, -0.06], [r0, height * 0.25, 0.12], blend=0.03)
    if rng.random() < 0.25:
        for sign in (1, -1):
            parts.plate(
                anat,
                spine,
                0.55,
                [sign * width * 0.9, 0, 0],
                [length * 0.3, height * 0.9, 0.03],
                direction=[sign, 0, 0],
            )
    return anat


def octopus(rng: np.random.Generator) -> Anatomy:
    """Zero-shot family: a mantle over a ring of 6 or 8 curling tentacles."""
    anat = Anatomy("octopus", min_radius=0.045)
    r0 = anat.min_radius
    base_y = rng.uniform(0.25, 0.4)
    rm = rng.uniform(0.22, 0.3)
    pts = [[0, base_y, 0], [0, base_y + rm * 1.2, -0.05], [0, base_y + rm * 2.4, -0.2]]
    spine = anat.add(Chain("spine", "spine", pts, [rm * 0.6] * 3, smooth=True, segs=(1, 3)))
    anat.tube(spine)
    anat.blob(spine, [0, base_y + rm * 1.4, -0.1], [rm, rm * 1.3, rm * 1.1], blend=0.08)
    anat.front_attach = 1.0
    n = int(rng.choice([6, 8]))
    for k in range(n):
        ang = 2 * np.pi * (k + 0.5) / n
        out = np.array([np.sin(ang), 0, np.cos(ang)], np.float32)
        reach = rng.uniform(0.6, 0.95)
        curl = rng.uniform(0.2, 0.8)
        tp = []
        for i in range(1, 6):
            f = i / 5
            tp.append(out * (rm * 0.6 + reach * f) + np.array([0, base_y * (1 - f) + curl * 0.3 * f**3, 0]))
        tp = np.asarray(tp, np.float32)
        tp[:, 1] = np.maximum(tp[:, 1], r0)
        ti = parts.smooth(anat, f"tentacle_{k}", "tentacle", spine, 0.0, tp, np.linspace(rm * 0.4, r0, 6), (2, 7))
        anat.tube(ti)
    if rng.random() < 0.3:
        parts.plate(anat, spine, 1.0, [0, 0.05, 0], [rm * 1.0, rm * 1.0, 0.2], direction=UP)
    return anat


def _ellipsoid_mesh(centre, size):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=1, radius=1.0)
    m.apply_scale(size)
    m.apply_translation(centre)
    return m
