"""Sketch-guided decoding: the decoder's next-token distribution times a mixture around the drawn joints.

The drawing states its joints and bones explicitly, so decoding can enforce them, as level matching
enforces the painted levels in stage 2; nothing here is learned (why it exists: docs/DEVIATIONS.md).

Every drawn joint k is a Gaussian candidate in bin space around its lift ``L_k``: tight across the view
(``sigma_uv``, how precisely a joint is drawn) and loose along it (``sigma_depth``: the lift only guesses
depth, the backbone knows the body). At each step the decoder adds ``log φ(token)`` to its logits, a
product of experts with the model:

- a joint's coordinate bins: ``φ = ε/256 + Σ_k w_k p_k(bin)``, the candidates that may come next, each
  conditioned on the bins already emitted for this joint (Gaussian conditioning, coordinate by coordinate);
- the candidates that may come next are the unclaimed sketch neighbours of the parent joint's candidate, so
  the drawn tree's topology is followed too (every unclaimed candidate, at total weight ``stray`` after a
  joint that claimed none, ε after a drawn tip);
- ``BRANCH``: 1 when an unclaimed candidate hangs off an earlier decoded joint, else ε; its three parent
  bins are a mixture over the decoded joints that still have unclaimed neighbours;
- ``EOS``: 1 once every drawn joint is claimed, all but forbidden while a BRANCH can still reach an
  unclaimed one (up to twice the drawn joint count), else ε.

A completed joint claims its most likely candidate when it lies within ``claim_chi2`` (squared Mahalanobis
distance) of it; a joint the sketch does not explain claims nothing. ε keeps every grammatical token
possible, so the decoder can still add a joint the drawing hides or stop short of one it cannot place.

With ``complete``, the guide steps aside once every drawn joint is claimed: what comes next (more joints, or
``EOS``) is the decoder's own choice, so a learned decoder can complete what a partial drawing leaves out. Without
it, every joint past the drawing costs ``log ε`` (the drawing is the whole rig).
"""

from __future__ import annotations

import numpy as np

from ..errors import RigError
from ..tokenizer import BOS, BRANCH, EOS, NUM_BINS, VOCAB_SIZE

_BINS = np.arange(NUM_BINS, dtype=np.float64)
STOP_BLOCKED = -1e4  # log φ(EOS) while the drawing still has joints to place: finite, never taken in practice


def to_bin_space(points: np.ndarray) -> np.ndarray:
    """Model-frame coordinates (…, 3) to continuous bins, the inverse of `viprig.tokenizer.dequantize`."""
    return (np.asarray(points, np.float64) + 1.0) / 2.0 * NUM_BINS


class SketchGuide:
    """Per-token log-potentials that steer one decoding run toward the drawn skeleton.

    Args:
        points: (N, 3) lifted sketch joints in the model frame.
        edges: (E, 2) drawn bones (indices into ``points``).
        directions: (N, 3) unit view rays through each joint in the model frame (the depth axis).
        sigma_uv: candidate spread across the view, in bins.
        sigma_depth: candidate spread along the view ray, in bins.
        eps: mass left to everything the sketch does not ask for.
        stray: weight of the candidates after a joint that claimed none.
        claim_chi2: largest squared Mahalanobis distance at which a joint claims a candidate.
        claim_sigma_depth: the depth spread that distance is measured with (None: ``sigma_depth``); a large one
            claims by the distance across the view alone.
        complete: once every drawn joint is claimed, leave the joints and the end to the decoder.
    """

    def __init__(
        self,
        points: np.ndarray,
        edges: np.ndarray,
        directions: np.ndarray,
        *,
        sigma_uv: float = 0.5,
        sigma_depth: float = 1.0,
        eps: float = 1e-5,
        stray: float = 0.1,
        claim_chi2: float = 36.0,
        claim_sigma_depth: float | None = None,
        complete: bool = False,
    ) -> None:
        pts = np.asarray(points, np.float64).reshape(-1, 3)
        d = np.asarray(directions, np.float64).reshape(-1, 3)
        if len(pts) == 0 or len(d) != len(pts):
            raise RigError(f"A sketch guide needs one view ray per drawn joint; got {len(pts)} joints, {len(d)} rays.")
        if min(sigma_uv, sigma_depth, eps) <= 0:
            raise RigError("sigma_uv, sigma_depth and eps must be positive.")
        d = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
        N = len(pts)
        self.mu0 = to_bin_space(pts)  # (N, 3)
        outer = d[:, :, None] * d[:, None, :]  # (N, 3, 3)

        def spread(depth: float) -> np.ndarray:  # (N, 3, 3): sigma_uv across the view, ``depth`` along it
            return sigma_uv**2 * np.eye(3) + (depth**2 - sigma_uv**2) * outer

        self.cov0 = spread(sigma_depth)
        self.claim_cov = self.cov0 if claim_sigma_depth is None else spread(claim_sigma_depth)
        self.adj: list[set[int]] = [set() for _ in range(N)]
        for a, b in np.asarray(edges, np.int64).reshape(-1, 2):
            if not (0 <= a < N and 0 <= b < N):
                raise RigError(f"Sketch bone ({a}, {b}) names a joint outside 0..{N - 1}.")
            self.adj[a].add(int(b))
            self.adj[b].add(int(a))
        self.eps, self.stray, self.claim_chi2 = float(eps), float(stray), float(claim_chi2)
        self.complete = bool(complete)
        self.claimed = np.zeros(N, bool)
        self.joints: list[np.ndarray] = []  # bins of the decoded joints
        self.owner: list[int | None] = []  # candidate each decoded joint claimed
        self.parent: int | None = None  # decoded joint the next joint hangs from
        self.phase = "start"  # start | boundary | parent | joint | done
        self._mixture(np.arange(N), np.zeros(N), self.mu0, self.cov0, kind="joint")

    # ------------------------------------------------------------------------------- the mixture

    def _mixture(self, ids: np.ndarray, logw: np.ndarray, mu: np.ndarray, cov: np.ndarray, *, kind: str) -> None:
        """Start a joint (``ids`` are candidates) or a BRANCH parent (``ids`` are decoded joints)."""
        self.kind, self.ids = kind, np.asarray(ids, np.int64)
        self.logw, self.mu, self.cov = np.asarray(logw, np.float64), mu.copy(), cov.copy()
        self.mass = min(1.0, float(np.exp(np.logaddexp.reduce(self.logw)))) if len(self.ids) else 0.0
        self.axis = 0

    def _axis_logpmf(self) -> np.ndarray:
        """(M, 256) log-pmf of each component's marginal on the current axis, over the bins."""
        a = self.axis
        var = np.maximum(self.cov[:, a, a], 1e-6)[:, None]
        lp = -0.5 * (_BINS[None] - self.mu[:, a : a + 1]) ** 2 / var
        return lp - np.logaddexp.reduce(lp, axis=1, keepdims=True)

    def _coordinate_potential(self) -> np.ndarray:
        """(256,) φ of the next coordinate bin under the current mixture (mass 1 when it is not empty)."""
        floor = self.eps / NUM_BINS
        if len(self.ids) == 0:
            return np.full(NUM_BINS, floor)
        w = np.exp(self.logw - np.logaddexp.reduce(self.logw)) * self.mass  # conditioning reweights, keeps the mass
        return floor + (w[:, None] * np.exp(self._axis_logpmf())).sum(0)

    def _condition(self, b: int) -> None:
        """Observe bin ``b`` on the current axis: reweight the components and condition each Gaussian."""
        if len(self.ids):
            a = self.axis
            self.logw = self.logw + self._axis_logpmf()[:, b]
            s = self.cov[:, :, a]  # (M, 3)
            var = np.maximum(self.cov[:, a, a], 1e-6)
            self.mu = self.mu + s * ((b - self.mu[:, a]) / var)[:, None]
            self.cov = self.cov - s[:, :, None] * s[:, None, :] / var[:, None, None]
        self.axis += 1

    # --------------------------------------------------------------------------- tree bookkeeping

    def _open(self) -> np.ndarray:
        """Unclaimed candidates that are drawn next to a claimed one (reachable by a BRANCH)."""
        return np.array([k for k in np.flatnonzero(~self.claimed) if any(self.claimed[n] for n in self.adj[k])])

    def _children(self, parent: int | None) -> tuple[np.ndarray, np.ndarray]:
        """Candidates (ids, log-weights) for a joint hanging from decoded joint ``parent``."""
        free = np.flatnonzero(~self.claimed)
        own = None if parent is None else self.owner[parent]
        if parent is None:  # the root: any drawn joint
            return free, np.full(len(free), -np.log(max(len(free), 1)))
        if own is None:  # a joint the sketch does not explain: what hangs from it is anyone's guess
            return free, np.full(len(free), np.log(self.stray) - np.log(max(len(free), 1)))
        near = np.array(sorted(n for n in self.adj[own] if not self.claimed[n]), np.int64)
        if len(near):
            return near, np.full(len(near), -np.log(len(near)))
        return free, np.full(len(free), np.log(self.eps) - np.log(max(len(free), 1)))  # drawn as a tip

    def _start_joint(self, parent: int | None) -> None:
        ids, logw = self._children(parent)
        self._mixture(ids, logw, self.mu0[ids], self.cov0[ids], kind="joint")

    def _finish_joint(self, bins: np.ndarray) -> None:
        owner = None
        if len(self.ids):
            best = int(np.argmax(self.logw))
            k = int(self.ids[best])
            diff = bins - self.mu0[k]
            if float(diff @ np.linalg.solve(self.claim_cov[k], diff)) <= self.claim_chi2:
                owner = k
                self.claimed[k] = True
        self.joints.append(bins)
        self.owner.append(owner)
        self.parent = len(self.joints) - 1
        self.phase = "boundary"

    def _unfinished(self) -> float:
        """log φ(EOS) while drawn joints are unclaimed: ε, and all but forbidden while a BRANCH can still
        reach one and fewer than twice the drawn joints are out (a trained decoder can be sure enough of
        stopping to outbid ε, and leaving out drawn joints is the one thing a user will not forgive)."""
        if len(self._open()) and len(self.joints) < 2 * len(self.claimed):
            return STOP_BLOCKED
        return float(np.log(self.eps))

    # ------------------------------------------------------------------------------------- public

    def log_potential(self) -> np.ndarray:
        """(vocab,) float32 log φ of every token as the next one (0 where the guide has no say)."""
        out = np.zeros(VOCAB_SIZE, np.float64)
        if self.phase in ("start", "done") or (self.complete and self.phase != "parent" and self.claimed.all()):
            return out.astype(np.float32)  # a BRANCH parent stays on the decoded joints, as the tokenizer resolves it
        if self.phase == "boundary":
            self._start_joint(self.parent)
            self.phase = "next"
        if self.phase == "next":  # a chained child, a BRANCH or the end
            out[:NUM_BINS] = np.log(self._coordinate_potential())
            out[BRANCH] = np.log(1.0 if len(self._open()) else self.eps)
            out[EOS] = 0.0 if self.claimed.all() else self._unfinished()
        else:  # inside a joint or a BRANCH parent
            out[:NUM_BINS] = np.log(self._coordinate_potential())
        return out.astype(np.float32)

    def step(self, token: int) -> None:
        """Consume the token the decoder picked (in the grammar's order, BOS first)."""
        t = int(token)
        if t == BOS:
            self.phase = "boundary"
            return
        if t == EOS:
            self.phase = "done"
            return
        if self.phase == "boundary":
            self._start_joint(self.parent)
            self.phase = "next"
        if t == BRANCH:
            alive = np.array([o is not None and not all(self.claimed[n] for n in self.adj[o]) for o in self.owner])
            logw = np.where(alive, 0.0, np.log(self.stray * self.eps))
            mu = np.array(self.joints, np.float64).reshape(-1, 3)
            cov = np.broadcast_to(0.25 * np.eye(3), (len(mu), 3, 3))
            self._mixture(np.arange(len(mu)), logw - np.logaddexp.reduce(logw), mu, cov, kind="parent")
            self.phase, self._bins = "parent", []
            return
        if not 0 <= t < NUM_BINS:
            raise RigError(f"The sketch guide cannot follow token {t}.")
        if self.phase == "next":
            self.phase, self._bins = "joint", []
        self._bins.append(t)
        self._condition(t)
        if len(self._bins) < 3:
            return
        bins = np.array(self._bins, np.float64)
        if self.phase == "parent":  # resolved as the tokenizer does: the nearest earlier joint, first on ties
            d2 = ((np.array(self.joints) - bins) ** 2).sum(1)
            self._start_joint(int(np.argmin(d2)))
            self.phase, self._bins = "joint", []
        else:
            self._finish_joint(bins)
