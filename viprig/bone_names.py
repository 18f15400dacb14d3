"""Semantic joint names from topology, symmetry and the up axis (Blender's ``name.L`` / ``name.R`` convention).

The model frame is y up, the character facing +z, so its own left is +x (the SynthRig building frame and the
glTF convention; the shared artist rigs agree). Naming needs no mesh and no learned model:

1. **Symmetry plane.** The vertical plane that maps the joint cloud best onto itself (searched over horizontal
   normals, preferring x when several fit equally well), so a character turned about the up axis still gets
   its sides right. Which half is the *left* follows from the facing: feet point forward (the horizontal part
   of the bones that end near the ground), and without feet the +z convention decides.
2. **Centre and limbs.** A joint whose subtree stays near the plane (spine, neck, head, tail) or spans both
   halves (the hips with both legs) is central; a subtree that lies on one side is a limb of that side, and
   all of it keeps that side. The central joints form one connected tree holding the root.
3. **Limb kinds.** Limbs reaching the ground are legs (one pair: thigh/shin/foot/toe; two pairs: ``front_`` /
   ``hind_``; more: ``leg1_`` … from front to back). Of the other long limbs, the pair attached nearest the
   hips is the arms (shoulder/upper_arm/forearm/hand, fingers thumb…pinky when there are five). Limbs on the
   head are ``ear``; on a limbless horizontal body ``fin``; anything else ``limb1``, ``limb2`` ….
4. **Body axis.** The central path from the far end (tail or ground root) to the head: hips where the legs
   attach, spine, chest where the arms (or the front legs) attach, neck, head; joints behind the hips are the
   tail. Central joints off that path, and everything unrecognised, keep their generic ``joint_i`` name.

Names are unique, have no spaces (valid for glTF and RigNet ``rig.txt``), and the result is deterministic and
mirror-equivariant: mirroring a skeleton about its plane swaps every ``.L`` with ``.R``.

The plane search (rule 1) is `viprig.symmetry`; the tree walks and the leg / arm / finger vocabularies a limb is
named with are `viprig.limb_names`; this module holds the rules that decide sides, limb kinds and the body axis.
"""

from __future__ import annotations

import re

import numpy as np

from .limb_names import LimbNamer
from .skeleton import Skeleton
from .symmetry import SIDE_TOL, symmetry_frame

__all__ = ["has_generic_names", "lateral_limbs", "name_joints", "symmetry_frame", "with_bone_names"]

UP = np.array([0.0, 1.0, 0.0])
FORWARD = np.array([0.0, 0.0, 1.0])  # the convention when the skeleton itself does not say
GENERIC = re.compile(r"joint_\d+")
GROUND_TOL = 0.12  # fraction of the height above the lowest joint that counts as reaching the ground


def has_generic_names(skeleton: Skeleton) -> bool:
    """True when every joint name is the default ``joint_i`` (a generated or hand-drawn skeleton).

    Args:
        skeleton: any skeleton.

    Returns:
        Whether the names carry no information worth keeping.
    """
    return all(GENERIC.fullmatch(n) for n in skeleton.names)


def with_bone_names(skeleton: Skeleton, *, force: bool = False) -> Skeleton:
    """The skeleton with semantic joint names, unless it already has names of its own.

    Names that came from a file (an artist's rig, a SynthRig template) are kept: only a skeleton whose names
    are all the generic ``joint_i`` is renamed, so loading and re-exporting a rig never changes its names.

    Args:
        skeleton: the skeleton to name.
        force: rename even when the names are not generic.

    Returns:
        A new `Skeleton` with the same joints and parents (or ``skeleton`` itself when it keeps its names).
    """
    if not force and not has_generic_names(skeleton):
        return skeleton
    return Skeleton(skeleton.joints, skeleton.parents, name_joints(skeleton))


def name_joints(skeleton: Skeleton) -> list[str]:
    """Semantic, unique names for every joint (see the module docstring for the rules).

    Args:
        skeleton: a skeleton in the model frame (y up, facing +z) or any frame with y up.

    Returns:
        One name per joint, e.g. ``hips``, ``spine_1``, ``upper_arm.L``, ``thigh.R``, ``joint_7``.
    """
    namer = _Namer(skeleton)
    return namer.run()


def lateral_limbs(skeleton: Skeleton) -> list[tuple[int, int]]:
    """The limbs of a skeleton by the naming rules 1–2: subtrees on one side of the plane with a mirror partner.

    Args:
        skeleton: a skeleton with y up.

    Returns:
        ``(joint, side)`` per limb: the limb's first joint (its parent is central) and +1 for left, -1 for right;
        empty when nothing pairs (a snake, a fish without fins). The root is never in a limb.
    """
    if skeleton.num_joints == 1:
        return []
    namer = _Namer(skeleton)
    namer.frame()
    namer.sides()
    return [(int(b), int(namer.side[b])) for b in namer.limbs]


class _Namer(LimbNamer):
    """One naming pass over a skeleton: the frame, the sides, which limb is what, the body axis, the names."""

    # ---- frame and sides -------------------------------------------------------------------------------
    def frame(self) -> None:
        """Set ``left`` (unit), ``forward`` and the signed distance ``s`` of every joint from the plane."""
        n, c = symmetry_frame(self.p)
        f = np.cross(n, UP)  # forward when n is the left: left = up x forward
        score = 0.02 * float(f @ FORWARD)  # the convention, outvoted by any clear foot
        for j in range(self.J):
            q = self.par[j]
            low = self.p[j, 1] - self.ground < GROUND_TOL * self.height
            lateral = abs(float(self.p[j] @ n) - c) > SIDE_TOL * self.scale  # a toe, not a tail lying on the ground
            if q < 0 or self.par[q] < 0 or self.kids[j] or not low or not lateral:
                continue
            d = self.p[j] - self.p[q]
            along = float(d @ f)
            # a toe: a short leaf bone low down, mostly along the body (not a vertical shin, not an IK target bone
            # hung from the root, not sideways)
            if np.linalg.norm(d) < 0.15 * self.scale and abs(along) > max(abs(d[1]), 0.5 * np.linalg.norm(d)):
                score += along / self.scale
        sign = 1.0 if score >= 0 else -1.0
        self.left, self.forward = sign * n, sign * f
        self.s = (self.p @ self.left) - sign * c

    def sides(self) -> None:
        """``side[j]``: +1 left, -1 right, 0 centre; a lateral subtree is one limb, all on one side."""
        tol = SIDE_TOL * self.scale
        self.side = np.zeros(self.J, np.int64)
        for j in self.order:
            q = self.par[j]
            if q < 0:
                continue
            if self.side[q] != 0:
                self.side[j] = self.side[q]
                continue
            s = self.s[self.sub[j]]
            m = float(s.mean())
            # most of the subtree on the mean's side (a hand crossing the plane does not make an arm central), and
            # a mirror image on the other side (a tail swung sideways has none)
            if abs(m) >= tol and np.mean(s * np.sign(m) > -tol) >= 0.9 and self.has_partner(j):
                self.side[j] = int(np.sign(m))
        self.limbs = [j for j in self.order if self.side[j] != 0 and self.side[self.par[j]] == 0]

    def has_partner(self, j: int) -> bool:
        """Whether the mirror image of ``j``'s subtree lands on joints outside it."""
        sub = self.sub[j]
        mirrored = self.p[sub] - 2.0 * self.s[sub, None] * self.left
        rest = np.setdiff1d(np.arange(self.J), sub)
        if not len(rest):
            return False
        d = np.linalg.norm(mirrored[:, None] - self.p[rest][None], axis=2).min(1).mean()
        return bool(d < min(0.1 * self.scale, 0.5 * float(np.mean(2.0 * np.abs(self.s[sub])))))

    # ---- limbs -----------------------------------------------------------------------------------------
    def classify_limbs(self) -> None:
        """Split limbs into legs, IK foot targets, arms and the rest; find the hips and the chest."""
        ground = GROUND_TOL * self.height
        self.targets, cands = [], []
        for b in self.limbs:
            if self.p[self.sub[b], 1].max() - self.ground < ground:
                self.targets.append(b)  # flat on the ground: a foot target bone, not a leg
        # the floor the legs stand on: the lowest limb joint that is no target (a root on the floor is no foot)
        floor = [j for b in self.limbs if b not in self.targets for j in self.sub[b]]
        base = float(self.p[floor, 1].min()) if floor else self.ground
        for b in self.limbs:
            if b in self.targets:
                continue
            ys = self.p[self.sub[b], 1]
            chain = self.main_chain(b)
            v = self.p[chain[-1]] - self.p[b]
            down = -float(v[1]) / max(float(np.linalg.norm(v)), 1e-9)
            # reaches the floor, or hangs into the lower half (a leg whose foot is a separate IK bone)
            if len(chain) > 1 and (ys.min() - base < ground or (down > 0.4 and ys.min() - base < 0.5 * self.height)):
                cands.append(b)
        self.legs: list[int] = []
        if cands:
            low = {b: float(self.p[self.sub[b], 1].min()) for b in cands}
            att = {b: float(self.p[self.par[b], 1]) for b in cands}
            lo, at = min(low.values()), min(att.values())
            # arms hanging down end higher and attach higher than the legs
            self.legs = [b for b in cands if low[b] <= lo + 0.35 * self.height and att[b] <= at + 0.15 * self.height]
        self.hips = self.chest = None
        if self.legs:
            back = min(self.legs, key=lambda b: (float(self.p[b] @ self.forward), b))
            self.hips = int(self.par[back])
            front = max(self.legs, key=lambda b: (float(self.p[b] @ self.forward), -b))
            if self.side_count(self.legs) >= 2:
                self.chest = int(self.par[front])
        self.find_head()
        others = [
            b for b in self.limbs if b not in self.legs and b not in self.targets and self.par[b] not in self.head_part
        ]
        longest = max((self.length(self.main_chain(b)) for b in others), default=0.0)
        candidates = [b for b in others if len(self.sub[b]) > 1 and self.length(self.main_chain(b)) >= 0.5 * longest]
        self.arms: list[int] = []
        upright = self.height >= 0.5 * self.scale
        if candidates and (self.hips is not None or upright):
            hops = self.sk.hop_distances()[self.hips if self.hips is not None else self.far]
            near = min(int(hops[self.par[b]]) for b in candidates)
            self.arms = [b for b in candidates if hops[self.par[b]] == near]
            self.chest = int(min((self.par[b] for b in self.arms), key=lambda a: (int(hops[a]), a)))

    def find_head(self) -> None:
        """The head end of the central tree (highest, then most forward), the far end, and the head's part."""
        central = [j for j in self.order if self.side[j] == 0]
        ends = [j for j in central if not any(self.side[c] == 0 for c in self.kids[j])]
        if self.side[self.sk.root] == 0 and sum(self.side[c] == 0 for c in self.kids[self.sk.root]) <= 1:
            ends = ends + [self.sk.root]  # a root with one central child is an end of the body too
        self.end_pool = ends
        key = lambda e: (round(float(self.p[e, 1] + 0.5 * self.p[e] @ self.forward) / self.scale, 6), -e)  # noqa: E731
        self.head_leaf = max(ends, key=key)
        dist = self.bone_distance(self.head_leaf)
        others = [e for e in ends if e != self.head_leaf]
        self.far = max(others, key=lambda e: (round(dist[e] / self.scale, 6), -e)) if others else self.head_leaf
        # a bare tip above a joint that also carries a jaw (another central child) is the top of that head
        h, q = self.head_leaf, int(self.par[self.head_leaf])
        tip = not self.kids[h] and q >= 0 and self.side[q] == 0 and q != self.hips
        if tip and any(self.side[c] == 0 and c != h for c in self.kids[q]):
            h = q
        self.head = h
        self.head_part = set(self.beyond(self.far, h))

    def side_count(self, limbs: list[int]) -> int:
        """Limbs per side (the larger side)."""
        return max(sum(1 for b in limbs if self.side[b] > 0), sum(1 for b in limbs if self.side[b] < 0))

    # ---- the central body ----------------------------------------------------------------------------------
    def body_axis(self) -> list[int]:
        """Central path from the far end (tail or root) to the head end."""
        return self.tree_path(self.far, self.head_leaf)

    def name_body(self, axis: list[int]) -> int:
        """Name the joints of the body axis; returns the head joint."""
        pos = {j: i for i, j in enumerate(axis)}
        m = len(axis) - 1
        ih = pos.get(self.hips) if self.hips is not None else None
        ic = pos.get(self.chest) if self.chest is not None else None
        if ih is not None and ic is not None and ic < ih:
            ic = None  # the arms hang from behind the hips: no chest on this path
        neck_from = (ic + 1) if ic is not None else (ih + 1 if ih is not None else 0)
        # the head: the top joint, or the one below when the top is a bare tip and the one below branches
        head = pos[self.head]
        if head < m:
            self.set(axis[m], "head_end")
        self.set(axis[head], "head")
        if ih is not None:
            self.set(axis[ih], "hips")
            behind = axis[:ih][::-1]
            if behind:
                drop = self.p[axis[ih], 1] - self.p[behind[-1], 1]
                run = np.linalg.norm((self.p[behind[-1]] - self.p[axis[ih]]) - drop * -UP)
                if drop < 0.5 * run or len(behind) > 2:  # goes backwards, not down to a ground root
                    self.name_chain(behind, "tail")
        if ic is not None:
            self.set(axis[ic], "chest")
        if ih is None and ic is None:
            neck = axis[max(0, head - 1) : head] if head >= 2 else []
            self.name_chain(neck, "neck")
            self.name_chain(axis[: head - len(neck)], "spine")
            return axis[head]
        spine = axis[(ih + 1 if ih is not None else 0) : (ic if ic is not None else neck_from)]
        neck = axis[neck_from:head]
        if ic is None and len(neck) >= 2:  # no chest: the top joint below the head is the neck, the rest spine
            spine, neck = neck[:-1], neck[-1:]
        elif ic is None:
            spine, neck = neck, []
        self.name_chain(spine, "spine")
        self.name_chain(neck, "neck")
        return axis[head]

    # ---- the whole pass ------------------------------------------------------------------------------------
    def run(self) -> list[str]:
        if self.J == 1:
            return ["root"]
        self.frame()
        self.sides()
        self.classify_limbs()
        axis = self.body_axis()
        self.name_body(axis)
        head_part = self.head_part
        legs = sorted(self.legs, key=lambda b: (-float(self.p[b] @ self.forward), b))
        per_side = self.side_count(self.legs)
        for side in (1, -1):
            mine = [b for b in legs if self.side[b] == side]
            for k, b in enumerate(mine):
                prefix = "" if per_side == 1 else ("front_", "hind_")[min(k, 1)] if per_side == 2 else f"leg{k + 1}_"
                self.name_leg(b, prefix)
        for b in self.targets:  # IK foot targets
            self.name_chain(self.sub[b], "foot" if len(self.sub[b]) == 1 else "foot_ik")
        for b in self.arms:
            self.name_arm(b)
        for b in self.legs + self.arms:  # twigs the rules left (a weapon, a second finger fork) hang off named joints
            for j in self.sub[b]:
                if self.names[j] is None and self.names[self.par[j]] is not None:
                    self.name_subtree(j, f"{self.names[self.par[j]]}_branch")
        rest = [b for b in self.limbs if b not in self.legs and b not in self.arms and b not in self.targets]
        limbless = not self.limbs or (not self.legs and self.height < 0.5 * self.scale)
        counters: dict[tuple[str, int], int] = {}
        for b in rest:
            kind = "ear" if self.par[b] in head_part else ("fin" if limbless else "limb")
            key = (kind, int(self.side[b]))
            counters[key] = counters.get(key, 0) + 1
            self.name_subtree(b, kind if kind == "ear" else f"{kind}{counters[key]}")
        if self.names[self.sk.root] is None:
            self.names[self.sk.root] = "root"
        return self.finish()

    def finish(self) -> list[str]:
        """Add the side suffixes, keep generic names for the unnamed, and make every name unique."""
        out = []
        for j in range(self.J):
            base = self.names[j]
            if base is None:
                out.append(self.sk.names[j] if GENERIC.fullmatch(self.sk.names[j]) else f"joint_{j}")
                continue
            out.append(base + {1: ".L", -1: ".R", 0: ""}[int(self.side[j])])
        seen: dict[str, int] = {}
        for j in self.order:  # duplicates get _2, _3 … before the side suffix, in depth-first order
            n = out[j]
            if n in seen:
                seen[n] += 1
                stem, dot, sfx = (n[:-2], ".", n[-1]) if n.endswith((".L", ".R")) else (n, "", "")
                cand = f"{stem}_{seen[n]}{dot}{sfx}"
                while cand in seen:
                    seen[n] += 1
                    cand = f"{stem}_{seen[n]}{dot}{sfx}"
                out[j] = cand
                seen[cand] = 1
            else:
                seen[n] = 1
        return out
