"""`Skeleton`: joint positions plus a parent array forming a single rooted tree."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .errors import RigError

MAX_JOINTS = 256


@dataclass(frozen=True, eq=False)
class Skeleton:
    """A rooted joint tree.

    Args:
        joints: (J, 3) joint positions (cast to float32).
        parents: (J,) parent index per joint, -1 for the single root.
        names: optional J joint names; defaults to ``joint_0 … joint_{J-1}``.

    Raises:
        RigError: when the arrays are malformed, non-finite, or the parents do not form one tree.
    """

    joints: np.ndarray
    parents: np.ndarray
    names: list[str] | None = field(default=None)

    def __post_init__(self) -> None:
        try:  # ragged lists and non-numeric entries cannot become arrays: the person's input, not a bug
            joints = np.asarray(self.joints, dtype=np.float32)
            parents = np.asarray(self.parents)
        except (TypeError, ValueError) as exc:
            raise RigError(
                f"Skeleton joints must be a numeric (J, 3) array and parents a (J,) array ({exc})."
            ) from None
        if joints.ndim != 2 or joints.shape[1] != 3:
            raise RigError(f"Skeleton joints must have shape (J, 3); got {joints.shape}.")
        J = joints.shape[0]
        if J == 0:
            raise RigError("A skeleton needs at least one joint; got 0.")
        if J > MAX_JOINTS:
            raise RigError(f"A skeleton may have at most {MAX_JOINTS} joints; got {J}. Simplify the skeleton.")
        if not np.isfinite(joints).all():
            raise RigError("Skeleton joints contain NaN or infinite coordinates; fix the input positions.")
        if parents.shape != (J,):
            raise RigError(f"Skeleton parents must have shape ({J},) to match the joints; got {parents.shape}.")
        if not np.issubdtype(parents.dtype, np.integer):
            if parents.dtype.kind not in "fb" or not np.all(np.equal(np.mod(parents, 1), 0)):
                raise RigError("Skeleton parents must be integer joint indices (-1 for the root).")
        parents = parents.astype(np.int64)
        if ((parents < -1) | (parents >= J)).any():
            raise RigError(f"Skeleton parents must lie in [-1, {J - 1}]; got values outside that range.")
        roots = np.flatnonzero(parents == -1)
        if len(roots) != 1:
            raise RigError(
                f"A skeleton must have exactly one root (parent -1); got {len(roots)}. "
                "Connect the separate chains to one root joint."
            )
        _check_tree(parents)
        names = self.names
        if names is None:
            names = [f"joint_{i}" for i in range(J)]
        else:
            names = [str(n) for n in names]
            if len(names) != J:
                raise RigError(f"Skeleton has {J} joints but {len(names)} names; give one name per joint, or none.")
        object.__setattr__(self, "joints", joints)
        object.__setattr__(self, "parents", parents)
        object.__setattr__(self, "names", names)

    @property
    def num_joints(self) -> int:
        return int(self.joints.shape[0])

    @property
    def root(self) -> int:
        return int(np.flatnonzero(self.parents == -1)[0])

    @property
    def bones(self) -> np.ndarray:
        """(J-1, 2) int array of (parent, child) index pairs."""
        child = np.flatnonzero(self.parents >= 0)
        return np.stack([self.parents[child], child], axis=1)

    def children(self) -> list[list[int]]:
        """Children of every joint, in index order."""
        out: list[list[int]] = [[] for _ in range(self.num_joints)]
        for c, p in enumerate(self.parents):
            if p >= 0:
                out[p].append(c)
        return out

    def depth_first_order(self) -> list[int]:
        """Joint indices in depth-first (pre-order) order from the root, children in index order."""
        kids = self.children()
        order, stack = [], [self.root]
        while stack:
            j = stack.pop()
            order.append(j)
            stack.extend(reversed(kids[j]))
        return order

    def reindexed(self, order: list[int] | np.ndarray) -> Skeleton:
        """The same tree with joints renumbered so that new joint i is old joint ``order[i]``."""
        order = np.asarray(order, dtype=np.int64)
        inv = np.empty_like(order)
        inv[order] = np.arange(len(order))
        old_par = self.parents[order]
        parents = np.where(old_par >= 0, inv[np.maximum(old_par, 0)], -1)
        return Skeleton(self.joints[order], parents, [self.names[i] for i in order])

    def transformed(self, scale: float, offset: np.ndarray) -> Skeleton:
        """Joints mapped by ``x * scale + offset`` (same tree and names)."""
        return Skeleton(self.joints * scale + np.asarray(offset, np.float32), self.parents.copy(), list(self.names))

    def hop_distances(self) -> np.ndarray:
        """(J, J) int array of graph-hop distances between joints in the tree."""
        J = self.num_joints
        adj: list[list[int]] = [[] for _ in range(J)]
        for p, c in self.bones:
            adj[p].append(c)
            adj[c].append(p)
        dist = np.full((J, J), -1, dtype=np.int64)
        for s in range(J):
            dist[s, s] = 0
            frontier = [s]
            while frontier:
                nxt = []
                for u in frontier:
                    for v in adj[u]:
                        if dist[s, v] < 0:
                            dist[s, v] = dist[s, u] + 1
                            nxt.append(v)
                frontier = nxt
        return dist

    def __repr__(self) -> str:
        return f"Skeleton(num_joints={self.num_joints}, root={self.root})"


def _check_tree(parents: np.ndarray) -> None:
    """Raise RigError when following parents from some joint never reaches the root (a cycle)."""
    J = len(parents)
    state = np.zeros(J, dtype=np.int8)  # 0 unknown, 1 on current path, 2 reaches root
    for start in range(J):
        path = []
        j = start
        while j >= 0 and state[j] == 0:
            state[j] = 1
            path.append(j)
            j = parents[j]
        if j >= 0 and state[j] == 1:
            raise RigError(f"Skeleton parents contain a cycle through joint {j}; every joint must lead to the root.")
        state[path] = 2
