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
"""

from __future__ import annotations

import re

import numpy as np

from .skeleton import Skeleton

UP = np.array([0.0, 1.0, 0.0])
FORWARD = np.array([0.0, 0.0, 1.0])  # the convention when the skeleton itself does not say
GENERIC = re.compile(r"joint_\d+")
PLANE_STEPS = 60  # horizontal normals tried, 3° apart (symmetric under x -> -x, so mirroring finds the same plane)
AXIS_PRIOR = 0.01  # symmetry-error penalty for a plane turned 90° away from x: ties prefer the convention
UNINFORMATIVE = 0.05  # the symmetry error of a joint on the plane (it pairs with nothing)
SIDE_TOL = 0.02  # fraction of the skeleton's extent within which a subtree counts as on the plane
GROUND_TOL = 0.12  # fraction of the height above the lowest joint that counts as reaching the ground
FINGERS = ("thumb", "index", "middle", "ring", "pinky")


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


def _mirror_error(p: np.ndarray, n: np.ndarray) -> tuple[float, float]:
    """``(error, offset)`` of the mirror plane with normal ``n``.

    A joint off the plane scores the distance from its mirror image to the nearest joint (a fraction of the
    skeleton's extent); a joint on the plane says nothing about symmetry and scores `UNINFORMATIVE`, so a plane
    that most joints merely lie in (a flat skeleton's frontal plane) does not beat the one that pairs its limbs.
    """
    scale = max(float(np.ptp(p, 0).max()), 1e-9)
    s = p @ n
    c = float(np.median(s))
    for _ in range(2):  # refine the offset from the mirror matches (the median is only a start)
        mirrored = p - 2.0 * (s - c)[:, None] * n
        d = np.linalg.norm(mirrored[:, None] - p[None], axis=2)
        match = d.argmin(1)
        c = float(np.mean((s + s[match]) / 2.0))
    off = np.abs(s - c) > SIDE_TOL * scale
    return (float(d.min(1)[off].sum()) / scale + UNINFORMATIVE * float((~off).sum())) / len(p), c


def _normal(theta: float, phi: float) -> np.ndarray:
    return np.array([np.cos(theta) * np.cos(phi), np.sin(phi), np.sin(theta) * np.cos(phi)])


def symmetry_frame(points: np.ndarray) -> tuple[np.ndarray, float]:
    """The near-vertical mirror plane that best maps a point set onto itself.

    Horizontal normals are searched 3° apart, then the best is refined in heading and tilt (a rigged mesh may
    lean by some degrees); the search grids are symmetric, so a mirrored skeleton finds the mirrored plane.

    Args:
        points: (N, 3) joint positions, y up.

    Returns:
        ``(normal, offset)``: a unit normal and the plane's offset along it (its sign not yet meaningful).
    """
    p = np.asarray(points, np.float64)
    best = (np.inf, 0.0, 0.0)
    for k in range(PLANE_STEPS):
        th = np.pi * k / PLANE_STEPS
        err = _mirror_error(p, _normal(th, 0.0))[0] + AXIS_PRIOR * (1.0 - abs(np.cos(th)))
        if err < best[0] - 1e-9:
            best = (err, th, 0.0)
    th0 = best[1]
    for dth in np.radians(np.arange(-3.0, 3.01, 1.0)):
        for phi in np.radians(np.arange(-20.0, 20.01, 2.5)):
            th = th0 + dth
            err = _mirror_error(p, _normal(th, phi))[0] + AXIS_PRIOR * (1.0 - abs(np.cos(th)) * np.cos(phi))
            if err < best[0] - 1e-9:
                best = (err, th, phi)
    n = _normal(best[1], best[2])
    return n, _mirror_error(p, n)[1]


class _Namer:
    """One naming pass over a skeleton; attributes are the per-joint facts the rules read."""

    def __init__(self, skeleton: Skeleton) -> None:
        self.sk = skeleton
        self.p = skeleton.joints.astype(np.float64)
        self.J = skeleton.num_joints
        self.par = skeleton.parents
        self.kids = skeleton.children()
        self.order = skeleton.depth_first_order()
        self.scale = max(float(np.ptp(self.p, 0).max()), 1e-9)
        self.ground = float(self.p[:, 1].min())
        self.height = max(float(np.ptp(self.p[:, 1])), 1e-9)
        self.names: list[str | None] = [None] * self.J
        self.sub: list[list[int]] = [[] for _ in range(self.J)]  # subtree of every joint, itself first
        for j in reversed(self.order):
            self.sub[j] = [j] + [x for c in self.kids[j] for x in self.sub[c]]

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

    # ---- helpers ------------------------------------------------------------------------------------------
    def main_chain(self, j: int) -> list[int]:
        """From ``j`` down the child with the largest subtree (ties: the longer reach, then index)."""
        chain = [j]
        while self.kids[chain[-1]]:
            kids = self.kids[chain[-1]]
            chain.append(max(kids, key=lambda c: (len(self.sub[c]), self.reach(c), -c)))
        return chain

    def reach(self, j: int) -> float:
        return float(np.linalg.norm(self.p[self.sub[j]] - self.p[j], axis=1).max())

    def length(self, chain: list[int]) -> float:
        return float(np.linalg.norm(np.diff(self.p[chain], axis=0), axis=1).sum()) if len(chain) > 1 else 0.0

    def path_to_root(self, j: int) -> list[int]:
        out = [j]
        while self.par[out[-1]] >= 0:
            out.append(int(self.par[out[-1]]))
        return out

    def tree_path(self, a: int, b: int) -> list[int]:
        """Joints on the tree path from ``a`` to ``b``, both included."""
        up_a, up_b = self.path_to_root(a), self.path_to_root(b)
        common = next(x for x in up_a if x in set(up_b))
        return up_a[: up_a.index(common) + 1] + list(reversed(up_b[: up_b.index(common)]))

    def set(self, j: int, name: str) -> None:
        if self.names[j] is None:
            self.names[j] = name

    def name_chain(self, chain: list[int], base: str) -> None:
        """``base`` for a single joint, ``base_1 … base_k`` along a longer chain."""
        for k, j in enumerate(chain):
            self.set(j, base if len(chain) == 1 else f"{base}_{k + 1}")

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

    def beyond(self, ref: int, j: int) -> list[int]:
        """Joints whose tree path from ``ref`` passes through ``j`` (``j`` included)."""
        seen, out, stack = {ref, j}, [j], [j]
        if ref == j:
            return list(range(self.J))
        block = set(self.tree_path(ref, j)[:-1])
        while stack:
            u = stack.pop()
            for v in list(self.kids[u]) + ([int(self.par[u])] if self.par[u] >= 0 else []):
                if v not in seen and v not in block:
                    seen.add(v)
                    out.append(v)
                    stack.append(v)
        return out

    def side_count(self, limbs: list[int]) -> int:
        """Limbs per side (the larger side)."""
        return max(sum(1 for b in limbs if self.side[b] > 0), sum(1 for b in limbs if self.side[b] < 0))

    def name_leg(self, b: int, prefix: str) -> None:
        chain = self.main_chain(b)
        if len(chain) == 1:
            self.set(b, f"{prefix}foot")
            return
        start = 0
        rest = self.length(chain[1:])
        if (
            len(chain) >= 3
            and abs(self.s[chain[0]]) < 0.5 * abs(self.s[chain[1]])
            and self.length(chain[:2]) < 0.35 * rest
        ):
            self.set(chain[0], f"{prefix}hip")  # a short bone from the plane out to the hip joint
            start = 1
        ys = self.p[chain, 1]
        lowest = float(ys.min())
        top = ys[start] - lowest
        ankle = next(
            (
                i
                for i in range(start + 1, len(chain))
                if ys[i] - lowest <= 0.2 * top and i >= min(start + 2, len(chain) - 1)
            ),
            None,
        )
        end = ankle if ankle is not None else len(chain)
        self.segment(chain[start:end], (f"{prefix}thigh", f"{prefix}shin"))
        if ankle is not None:
            self.set(chain[ankle], f"{prefix}foot")
            self.name_chain(chain[ankle + 1 :], f"{prefix}toe")
            extra = [c for c in self.kids[chain[ankle]] if c not in chain]
            for k, c in enumerate(sorted(extra, key=lambda c: (-float(self.p[c] @ self.forward), c))):
                self.name_subtree(c, f"{prefix}toe{k + 2}")

    def name_arm(self, b: int, prefix: str = "") -> None:
        chain = self.main_chain(b)
        start = 0
        hand = next((i for i, j in enumerate(chain) if len(self.kids[j]) >= 2), None)
        rest = self.length(chain[1 : (hand + 1 if hand is not None else len(chain))])
        if (
            len(chain) >= 3
            and abs(self.s[chain[0]]) < 0.5 * abs(self.s[chain[1]])
            and self.length(chain[:2]) < 0.35 * rest
        ):
            self.set(chain[0], f"{prefix}shoulder")  # the clavicle
            start = 1
        if hand is not None and hand < start + 2 and len(self.kids[chain[hand]]) < 3:
            hand = None  # an early fork of two is no hand; three or more children are fingers wherever they sit
        if hand is None:
            hand = len(chain) - 1 if len(chain) - start >= 3 else None
        end = hand if hand is not None else len(chain)
        self.segment(chain[start:end], (f"{prefix}upper_arm", f"{prefix}forearm"))
        if hand is None:
            return
        self.set(chain[hand], f"{prefix}hand")
        fingers = sorted(self.kids[chain[hand]], key=lambda c: (-float(self.p[c] @ self.forward), c))
        for k, c in enumerate(fingers):
            base = FINGERS[k] if len(fingers) == len(FINGERS) else f"finger{k + 1}"
            self.name_subtree(c, f"{prefix}{base}")

    def segment(self, chain: list[int], roles: tuple[str, str]) -> None:
        """First joint ``roles[0]``, the joint nearest the chain's middle ``roles[1]``, others twist joints."""
        if not chain:
            return
        self.set(chain[0], roles[0])
        if len(chain) == 1:
            return
        d = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(self.p[chain], axis=0), axis=1))])
        total = d[-1] + (np.linalg.norm(self.p[chain[-1]] - self.p[chain[-2]]) if len(chain) > 2 else d[-1])
        mid = 1 + int(np.argmin(np.abs(d[1:] - total / 2))) if len(chain) > 2 else 1
        self.set(chain[mid], roles[1])
        self.name_chain(chain[1:mid], f"{roles[0]}_twist")
        self.name_chain(chain[mid + 1 :], f"{roles[1]}_twist")

    def name_subtree(self, b: int, base: str) -> None:
        """``base_1 … base_k`` along the main chain, then the same for each branch off it."""
        chain = self.main_chain(b)
        self.name_chain(chain, base)
        for j in chain:
            for c in self.kids[j]:
                if c not in chain:
                    self.name_subtree(c, f"{self.names[j]}_branch")

    # ---- the central body ----------------------------------------------------------------------------------
    def body_axis(self) -> list[int]:
        """Central path from the far end (tail or root) to the head end."""
        return self.tree_path(self.far, self.head_leaf)

    def bone_distance(self, src: int) -> np.ndarray:
        """Tree distance (sum of bone lengths) from ``src`` to every joint."""
        dist = np.full(self.J, np.inf)
        dist[src] = 0.0
        stack = [src]
        while stack:
            u = stack.pop()
            nbrs = list(self.kids[u]) + ([int(self.par[u])] if self.par[u] >= 0 else [])
            for v in nbrs:
                if dist[v] == np.inf:
                    dist[v] = dist[u] + float(np.linalg.norm(self.p[u] - self.p[v]))
                    stack.append(v)
        return dist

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
