"""Reusable body parts (tubes, limbs, hands, heads, tails) and rigid accessories for the family builders."""

from __future__ import annotations

import numpy as np
import trimesh

from .anatomy import Anatomy, Chain, frame, mirror, transform

FWD = np.array([0.0, 0.0, 1.0], np.float32)
UP = np.array([0.0, 1.0, 0.0], np.float32)


def body(anat: Anatomy, ci: int, organic: bool, blend: float | None = None) -> None:
    """Lay the body volume along chain ``ci``: smooth capsules, or rounded boxes + ball joints for robots."""
    if organic:
        anat.tube(ci, blend)
        return
    ch = anat.chains[ci]
    for k in range(len(ch.points) - 1):
        a, b = ch.points[k], ch.points[k + 1]
        r = float(min(ch.radii[k], ch.radii[k + 1]))
        half = np.array([r, r, 0.5 * np.linalg.norm(b - a) + 0.3 * r], np.float32)
        anat.blob(ci, (a + b) / 2, half, frame(b - a), blend=0.004, kind="box", rounding=0.25 * r)
        # the axis runs through both end balls, so joints on it stay inside the volume
        anat.blob(ci, a, [1.05 * r] * 3, blend=0.004)
    anat.blob(ci, ch.points[-1], [1.05 * float(ch.radii[-1])] * 3, blend=0.004)


def blob(anat: Anatomy, ci: int, centre, size, rot=None, organic: bool = True, blend: float = 0.06) -> None:
    """An ellipsoid (organic) or rounded box (robot) belonging to chain ``ci``."""
    if organic:
        anat.blob(ci, centre, size, rot, blend=blend)
    else:
        anat.blob(ci, centre, size, rot, blend=0.004, kind="box", rounding=0.3 * float(np.min(size)))


def pair(anat: Anatomy, name: str, kind: str, parent: int, attach: float, pts_left, radii, **kw) -> list[int]:
    """Add a left/right pair of chains; ``pts_left`` are the knots after the start, on the +x side."""
    out = []
    start = anat.start(parent, attach)
    for side, sign in (("L", 1.0), ("R", -1.0)):
        # parents of pairs lie on the symmetry plane (x = 0), so both sides share the start point
        pts = np.asarray(pts_left, np.float32) if sign > 0 else mirror(pts_left)
        out.append(anat.add(Chain(f"{name}_{side}", kind, [start, *pts], radii, parent, attach, **kw)))
    return out


def smooth(anat: Anatomy, name: str, kind: str, parent: int, attach: float, pts, radii, segs, **kw) -> int:
    """Add a flexible chain (joints resampled by arc length) starting on ``parent`` at ``attach``."""
    start = anat.start(parent, attach) if parent >= 0 else None
    pts = np.asarray(pts, np.float32)
    knots = pts if start is None else np.concatenate([start[None], pts])
    return anat.add(Chain(name, kind, knots, radii, parent, attach, smooth=True, segs=segs, **kw))


def hand(anat: Anatomy, arm: int, rng: np.random.Generator, n_fingers: int, organic: bool) -> None:
    """Palm blob at the end of ``arm`` plus ``n_fingers`` optional finger chains."""
    ch = anat.chains[arm]
    wrist, tip = ch.points[-2], ch.points[-1]
    d = tip - wrist
    length = float(np.linalg.norm(d))
    d = d / length
    spread = FWD - (FWD @ d) * d
    spread = spread / max(np.linalg.norm(spread), 1e-6)
    r = anat.min_radius
    blob(anat, arm, (wrist + tip) / 2, [1.6 * r, 1.1 * r, 0.6 * length], frame(d, spread), organic)
    t_base = float(ch.knot_t[-2] + 0.55 * (ch.knot_t[-1] - ch.knot_t[-2]))
    base = ch.point_at(t_base)[0]
    fl = rng.uniform(0.7, 1.1) * length
    for k in range(n_fingers):
        off = (k - (n_fingers - 1) / 2) / max(n_fingers - 1, 1) * 1.6 * r
        knuckle = tip + off * spread
        mid = knuckle + 0.5 * fl * d
        end = mid + 0.5 * fl * d + rng.uniform(-0.3, 0.3) * r * spread
        side = ch.name.split("_")[-1]
        fi = anat.add(
            Chain(f"finger_{side}_{k}", "digit", [base, knuckle, mid, end], [r] * 4, arm, t_base, optional=True)
        )
        body(anat, fi, organic, blend=0.3 * r)


def head(
    anat: Anatomy, parent: int, direction, length: float, radius: float, rng: np.random.Generator, organic: bool
) -> int:
    """Head chain on the end of ``parent`` with a head blob, an optional jaw chain and optional ears."""
    d = np.asarray(direction, np.float32)
    d /= np.linalg.norm(d)
    start = anat.start(parent, 1.0)
    hi = anat.add(Chain("head", "head", [start, start + length * d], [radius * 0.5] * 2, parent, 1.0, smooth=True))
    blob(anat, hi, start + 0.55 * length * d, [radius, 0.6 * length, radius * 1.05], frame(d, FWD), organic)
    anat.tube(hi)
    fwd = FWD - (FWD @ d) * d
    fwd /= max(np.linalg.norm(fwd), 1e-6)
    hc = anat.chains[hi]
    j0 = hc.point_at(0.3)[0]
    ji = anat.add(
        Chain(
            "jaw",
            "jaw",
            [j0, j0 + 0.95 * radius * fwd - 0.1 * length * d],
            [anat.min_radius] * 2,
            hi,
            0.3,
            optional=True,
        )
    )
    body(anat, ji, organic)
    if rng.random() < 0.6:
        e0 = hc.point_at(0.7)[0]
        side = np.cross(d, fwd)
        ear_len = rng.uniform(0.6, 1.6) * radius
        tip_dir = 0.6 * side + 0.8 * d
        mid = e0 + 0.8 * radius * side
        tip = mid + ear_len * tip_dir / np.linalg.norm(tip_dir)
        for s_name, sign in (("L", 1.0), ("R", -1.0)):
            m, t = (mid, tip) if sign > 0 else (mirror(mid), mirror(tip))  # head axis is on x = 0
            ei = anat.add(Chain(f"ear_{s_name}", "ear", [e0, m, t], [anat.min_radius] * 3, hi, 0.7, optional=True))
            body(anat, ei, organic)
    return hi


def tail(
    anat: Anatomy,
    parent: int,
    attach: float,
    direction,
    length: float,
    radius: float,
    rng: np.random.Generator,
    curl: float = 0.5,
    segs=(2, 8),
    name: str = "tail",
) -> int:
    """A tapering, curving flexible chain."""
    d = np.asarray(direction, np.float32)
    d /= np.linalg.norm(d)
    bend = np.cross(d, np.array([1.0, 0, 0], np.float32))
    if np.linalg.norm(bend) < 1e-3:
        bend = np.array([0, 1.0, 0], np.float32)
    bend /= np.linalg.norm(bend)
    side = np.array([1.0, 0, 0], np.float32) * rng.uniform(-0.3, 0.3)
    pts, p = [], anat.start(parent, attach)
    n = 5
    ang = rng.uniform(-curl, curl)
    for k in range(1, n + 1):
        a = ang * k / n
        step = np.cos(a) * d + np.sin(a) * bend + side * k / n
        p = p + length / n * step / np.linalg.norm(step)
        pts.append(p)
    radii = np.linspace(radius, anat.min_radius, n + 1)
    ti = smooth(anat, name, "tail", parent, attach, pts, radii, segs)
    anat.tube(ti)
    return ti


# ---------------------------------------------------------------- rigid accessories (closed trimesh primitives)


def helmet(anat: Anatomy, head_ci: int, radius: float) -> None:
    hc = anat.chains[head_ci]
    c = hc.point_at(0.62)[0]
    m = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    m.apply_scale([1.12 * radius, 0.75 * radius, 1.15 * radius])
    m.apply_translation(c + 0.25 * radius * UP)
    anat.accessory(m, head_ci, 0.62)


def plate(anat: Anatomy, ci: int, t: float, offset, extents, direction=FWD) -> None:
    """A thin armour plate/box at chain point ``t`` displaced by ``offset``, facing ``direction``.

    ``extents`` are in the plate's frame (`frame(direction)`): the third one is the thickness along ``direction``.
    """
    c = anat.chains[ci].point_at(t)[0] + np.asarray(offset, np.float32)
    m = trimesh.creation.box(extents=extents, transform=transform(frame(direction), c))
    anat.accessory(m, ci, t)


def pad(anat: Anatomy, ci: int, t: float, radius: float) -> None:
    """A flattened dome (shoulder pad, knee cap) centred on a chain point."""
    c = anat.chains[ci].point_at(t)[0]
    m = trimesh.creation.icosphere(subdivisions=1, radius=1.0)
    m.apply_scale([radius, 0.55 * radius, radius])
    m.apply_translation(c + 0.4 * radius * UP)
    anat.accessory(m, ci, t)


def ring(anat: Anatomy, ci: int, t: float, radius: float, height: float) -> None:
    """A band (collar, bracelet) around chain ``ci`` at ``t``; a closed cylinder coaxial with the chain."""
    ch = anat.chains[ci]
    k = int(np.clip(np.searchsorted(ch.knot_t, t) - 1, 0, len(ch.points) - 2))
    d = ch.points[k + 1] - ch.points[k]
    m = trimesh.creation.cylinder(
        radius=radius, height=height, sections=20, transform=transform(frame(d), ch.point_at(t)[0])
    )
    anat.accessory(m, ci, t)


def sword(anat: Anatomy, arm: int, length: float) -> None:
    ch = anat.chains[arm]
    grip = ch.points[-1]
    rot = frame(FWD, UP)
    hilt = trimesh.creation.cylinder(radius=0.025, height=0.22, sections=12, transform=transform(frame(UP), grip))
    blade = trimesh.creation.box(
        extents=[0.06, 0.012, length], transform=transform(rot, grip + (0.5 * length + 0.04) * FWD)
    )
    anat.accessory(hilt, arm, 1.0)
    anat.accessory(blade, arm, 1.0)


def shield(anat: Anatomy, arm: int, radius: float) -> None:
    ch = anat.chains[arm]
    t = float(0.5 * (ch.knot_t[-3] + ch.knot_t[-2]))  # middle of the forearm
    c = ch.point_at(t)[0]
    out = np.array([np.sign(c[0]) or 1.0, 0, 0.4], np.float32)
    out /= np.linalg.norm(out)
    m = trimesh.creation.cylinder(
        radius=radius,
        height=0.03,
        sections=24,
        transform=transform(frame(out), c + (float(ch.radius_at(t)) + 0.02) * out),
    )
    anat.accessory(m, arm, t)


def shell(anat: Anatomy, spine: int, size, lift: float) -> None:
    """A turtle-like shell: a flattened closed dome over the back."""
    c = anat.chains[spine].point_at(0.5)[0] + lift * UP
    m = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    m.apply_scale(size)
    m.apply_translation(c)
    anat.accessory(m, spine, 0.5)


def horn(anat: Anatomy, ci: int, t: float, offset, length: float, radius: float, direction) -> None:
    c = anat.chains[ci].point_at(t)[0] + np.asarray(offset, np.float32)
    m = trimesh.creation.cone(radius=radius, height=length, sections=12, transform=transform(frame(direction), c))
    anat.accessory(m, ci, t)
