"""Naming along a skeleton's limbs: the tree walks and the leg / arm vocabularies of `viprig.bone_names`.

`LimbNamer` holds the per-joint facts of one skeleton (children, subtrees, depth-first order, extent) and the
tools that give a chain of joints its names: a leg's ``hip``, ``thigh``, ``shin``, ``foot`` and ``toe``, an arm's
``shoulder``, ``upper_arm``, ``forearm``, ``hand`` and fingers, twist joints in between, and ``base_1 … base_k``
along anything else. Which limb is a leg or an arm, which side it is on and how the body axis is named are the
rules of `viprig.bone_names`, whose namer builds on this class.
"""

from __future__ import annotations

import numpy as np

from .skeleton import Skeleton

FINGERS = ("thumb", "index", "middle", "ring", "pinky")


class LimbNamer:
    """The tree facts of one skeleton and the naming of its chains; ``names[j]`` is None until a rule names it.

    A subclass sets the mirror frame before any limb is named: ``s`` (each joint's signed distance from the
    plane, + on the left) and ``forward`` (the unit facing), which the leg and arm rules read.
    """

    s: np.ndarray
    forward: np.ndarray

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

    # ---- tree walks ----------------------------------------------------------------------------------------
    def main_chain(self, j: int) -> list[int]:
        """From ``j`` down the child with the largest subtree (ties: the longer reach, then index)."""
        chain = [j]
        while self.kids[chain[-1]]:
            kids = self.kids[chain[-1]]
            chain.append(max(kids, key=lambda c: (len(self.sub[c]), self.reach(c), -c)))
        return chain

    def reach(self, j: int) -> float:
        """How far ``j``'s subtree reaches from ``j`` (straight line)."""
        return float(np.linalg.norm(self.p[self.sub[j]] - self.p[j], axis=1).max())

    def length(self, chain: list[int]) -> float:
        """Summed bone length along ``chain`` (0 for a single joint)."""
        return float(np.linalg.norm(np.diff(self.p[chain], axis=0), axis=1).sum()) if len(chain) > 1 else 0.0

    def path_to_root(self, j: int) -> list[int]:
        """``j``, its parent, … up to the root."""
        out = [j]
        while self.par[out[-1]] >= 0:
            out.append(int(self.par[out[-1]]))
        return out

    def tree_path(self, a: int, b: int) -> list[int]:
        """Joints on the tree path from ``a`` to ``b``, both included."""
        up_a, up_b = self.path_to_root(a), self.path_to_root(b)
        common = next(x for x in up_a if x in set(up_b))
        return up_a[: up_a.index(common) + 1] + list(reversed(up_b[: up_b.index(common)]))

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

    # ---- naming chains -------------------------------------------------------------------------------------
    def set(self, j: int, name: str) -> None:
        """Name ``j`` unless an earlier rule already has (the first rule to speak wins)."""
        if self.names[j] is None:
            self.names[j] = name

    def name_chain(self, chain: list[int], base: str) -> None:
        """``base`` for a single joint, ``base_1 … base_k`` along a longer chain."""
        for k, j in enumerate(chain):
            self.set(j, base if len(chain) == 1 else f"{base}_{k + 1}")

    def name_leg(self, b: int, prefix: str) -> None:
        """Leg ``b`` (its first joint): ``hip`` out from the plane, ``thigh``, ``shin``, ``foot``, ``toe``s."""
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
        """Arm ``b`` (its first joint): ``shoulder``, ``upper_arm``, ``forearm``, ``hand`` and its fingers."""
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
