"""The sketch pointer: a learned token-frame prompt path for stage 1 (issue 18, lever 4; docs/DEVIATIONS.md).

The paper's prompt path reads the drawing as pixels. This one reads the parsed drawing in the token frame:
every drawn joint, lifted into the mesh (`viprig.sketch.lift_sketch`), is a candidate in bin space. At each
decoding step a small network scores the candidates from what decoding has done so far (which drawn joints
are already covered, which one the current parent sits on, which bins of this joint are out) and from how
much the generator itself likes each candidate's bin. Its output is added to the generator's logits:

- on a coordinate bin: ``g · log(256 · (a_none / 256 + Σ_k a_k · N(bin; μ_k, σ_k)))``, a learned copy
  distribution over the candidates (``a`` = softmax over candidates and "none"; ``σ_k`` is learned, wide along
  the view ray, where the lift only guesses depth, tight across it);
- on ``BRANCH`` and ``EOS`` at a joint boundary: two learned biases from how much of the drawing is covered.

Cross-entropy fits ``g`` to hedge, as a calibrated per-token likelihood must; greedy decoding needs the copy
sharper (a diagnosis on SynthRig val: free-decoded joints landed a median 2.4 bins across the view from the
nearest drawn joint). So decoding multiplies ``g`` by ``sharpness``, a constant chosen on val after training,
the way a sampling temperature is; training and teacher-forced scores never see it. Sharpening moves mass
between bins only: at a joint boundary the odds of a next joint against BRANCH and EOS stay the pointer's as
trained (scaled with them, a copy that outbids EOS decoded 105 joints for a 19-joint drawing). And the root's
bins are left unsharpened: a drawing's bones have no direction, so which drawn joint is the root is the
pointer's guess, and sharpened it rooted a drawn humanoid at its ankle.

Zero-initialized, the gate ``g`` and the boundary head's last layer make a fresh pointer add exactly 0, and a
drawing with no joints (a blank prompt) adds 0 whatever the weights, so the generator is unchanged without a
drawing. `PointerState` tracks decoding in numpy and is shared by training (over whole sequences) and decoding
(token by token), so both see the same features.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from ..tokenizer import BOS, BRANCH, EOS, NUM_BINS

NUM_FEATURES = 8  # per candidate, from `PointerState` (the generator's log-probability is added in torch)
NUM_GLOBALS = 7
PHASE_NONE, PHASE_BOUNDARY, PHASE_JOINT, PHASE_PARENT = 0, 1, 2, 3


@dataclass
class PointerInputs:
    """What the pointer reads at each of T steps, for N candidates (numpy, one sequence; `collate` batches).

    Attributes:
        phase: (T,) ``PHASE_NONE`` (no say: before BOS, after EOS), ``PHASE_BOUNDARY`` (next: a chained joint's
            first bin, BRANCH or EOS), ``PHASE_JOINT`` (next: a bin of the current joint) or ``PHASE_PARENT``
            (next: a bin of a BRANCH's parent; the candidates then stand at the decoded joints that cover them).
        feats: (T, N, NUM_FEATURES) per-candidate features.
        glob: (T, NUM_GLOBALS) step features.
        idx: (T, N) each candidate's nearest bin on the axis emitted next.
        mu: (T, N) each candidate's continuous bin on that axis.
        ray: (T, N) |view ray component| on that axis (1: the axis is depth for that candidate).
    """

    phase: np.ndarray
    feats: np.ndarray
    glob: np.ndarray
    idx: np.ndarray
    mu: np.ndarray
    ray: np.ndarray

    @classmethod
    def stack(cls, rows: list[tuple]) -> PointerInputs:
        """One sequence from `PointerState.inputs` rows, in step order."""
        return cls(*(np.stack([r[i] for r in rows]) for i in range(6)))


def count_feature(decoded: int, drawn: int) -> float:
    """How far decoding has gone through the drawing: decoded over drawn joints, continued past 2 as 2 + ln(ratio / 2).

    Capped at 2 (as the pointer was first trained), 82 decoded joints for a 2-joint drawing read as 4 and the
    boundary head could not tell a run-on decode from a long drawing; the log keeps the range the head trained on
    and still grows. Continuous, and equal to the plain ratio up to 2.
    """
    r = decoded / drawn
    return r if r <= 2.0 else 2.0 + float(np.log(r / 2.0))


class PointerState:
    """Where decoding stands relative to the drawing; consumes tokens in the grammar's order, BOS first.

    Args:
        points: (N, 3) lifted drawn joints in the model frame.
        edges: (E, 2) drawn bones.
        directions: (N, 3) view rays through the joints (the depth axis of each).
    """

    def __init__(self, points: np.ndarray, edges: np.ndarray, directions: np.ndarray) -> None:
        # continuous token bins: `viprig.tokenizer.quantize` before rounding, so a point's nearest bin is its token
        self.mu = np.clip((np.asarray(points, np.float64).reshape(-1, 3) + 1.0) * NUM_BINS / 2, 0, NUM_BINS - 1)
        N = len(self.mu)
        d = np.asarray(directions, np.float64).reshape(N, 3)
        self.rays = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
        self.adj: list[set[int]] = [set() for _ in range(N)]
        for a, b in np.asarray(edges, np.int64).reshape(-1, 2):
            self.adj[a].add(int(b))
            self.adj[b].add(int(a))
        self.tip = np.array([len(s) <= 1 for s in self.adj], np.float64)
        self.cover = np.zeros(N)  # soft: is drawn joint k already decoded (across the view)
        self.cover_3d = np.zeros(N)
        self.owner = np.zeros(N, np.int64)  # the decoded joint that covers drawn joint k best
        self.joints: list[np.ndarray] = []
        self.unit: list[int] = []
        self.mode = "start"  # start | boundary | joint | parent | done
        self.anchor: np.ndarray | None = None  # bins of the parent of the joint being emitted

    @property
    def num_candidates(self) -> int:
        return len(self.mu)

    @property
    def uncovered(self) -> np.ndarray:
        """(N,) bool: drawn joints no decoded joint covers yet (soft cover below one half)."""
        return self.cover < 0.5

    def step(self, token: int) -> None:
        """Consume the next token."""
        t = int(token)
        if t == BOS:
            self.mode = "boundary"
        elif t == EOS:
            self.mode = "done"
        elif t == BRANCH:
            self.mode, self.unit = "parent", []
        elif 0 <= t < NUM_BINS:
            if self.mode == "boundary":
                self.mode, self.unit = "joint", []
            self.unit.append(t)
            if len(self.unit) == 3:
                b = np.array(self.unit, np.float64)
                self.unit = []
                if self.mode == "parent":  # resolved as the tokenizer does: the nearest earlier joint
                    self.anchor = self.joints[int(((np.array(self.joints) - b) ** 2).sum(1).argmin())]
                    self.mode = "joint"
                else:
                    self._add_joint(b)

    def _add_joint(self, b: np.ndarray) -> None:
        self.joints.append(b)
        self.anchor, self.mode = b, "boundary"
        diff = self.mu - b  # (N, 3)
        along = (diff * self.rays).sum(1, keepdims=True)
        across = np.linalg.norm(diff - along * self.rays, axis=1)
        cover = np.exp(-0.5 * (across / 4.0) ** 2)
        self.owner = np.where(cover > self.cover, len(self.joints) - 1, self.owner)
        self.cover = np.maximum(self.cover, cover)
        self.cover_3d = np.maximum(self.cover_3d, np.exp(-0.5 * (np.linalg.norm(diff, axis=1) / 8.0) ** 2))

    def inputs(self) -> tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The pointer's inputs for the next token: ``(phase, feats (N, F), glob (G,), idx, mu, ray)``."""
        N = self.num_candidates
        phase = {"boundary": PHASE_BOUNDARY, "joint": PHASE_JOINT, "parent": PHASE_PARENT}.get(self.mode, PHASE_NONE)
        axis = len(self.unit) if phase in (PHASE_JOINT, PHASE_PARENT) else 0
        feats, glob = np.zeros((N, NUM_FEATURES)), np.zeros(NUM_GLOBALS)
        if phase == PHASE_PARENT and N:  # a parent is a decoded joint: each candidate at the one covering it
            at = np.array(self.joints)[self.owner]  # (N, 3)
            mu, ray = at[:, axis], np.zeros(N)
            idx = np.clip(np.rint(mu), 0, NUM_BINS - 1).astype(np.int64)
            unc = self.uncovered
            open_ = np.array([float(any(unc[j] for j in self.adj[k])) for k in range(N)])
            feats[:, 0], feats[:, 2], feats[:, 6], feats[:, 7] = self.cover, open_, self.tip, self.cover_3d
            if self.unit:
                feats[:, 4] = np.linalg.norm(at[:, : len(self.unit)] - np.array(self.unit, np.float64), axis=1) / 8.0
            glob[:] = [1.0, axis / 3.0, float(unc.mean()), 1.0 - float(self.cover.min()), 0.0,
                       count_feature(len(self.joints), N), 1.0]  # fmt: skip
            return phase, feats, glob, idx, mu, ray
        mu, ray = self.mu[:, axis], np.abs(self.rays[:, axis])
        idx = np.clip(np.rint(mu), 0, NUM_BINS - 1).astype(np.int64)
        if phase == PHASE_NONE or N == 0:
            return phase, feats, glob, idx, mu, ray
        has_anchor = self.anchor is not None
        nearest = np.zeros(N)
        if has_anchor:
            dist = np.linalg.norm(self.mu - self.anchor, axis=1)
            m = int(dist.argmin())
            if dist[m] < 16.0:  # the parent sits on drawn joint m
                nearest[m] = 1.0
            adj = np.array([float(any(nearest[j] for j in self.adj[k])) for k in range(N)])
            feats[:, 1] = dist / 64.0
            feats[:, 2] = adj
            feats[:, 3] = nearest
        if self.unit:
            e = len(self.unit)
            feats[:, 4] = np.linalg.norm(self.mu[:, :e] - np.array(self.unit, np.float64), axis=1) / 8.0
        feats[:, 0] = self.cover
        feats[:, 5] = ray
        feats[:, 6] = self.tip
        feats[:, 7] = self.cover_3d
        unc = self.uncovered
        open_near = float(any(unc[j] for k in np.flatnonzero(nearest) for j in self.adj[k]))
        glob[:] = [float(has_anchor), axis / 3.0, float(unc.mean()), 1.0 - float(self.cover.min()),
                   open_near, count_feature(len(self.joints), N), 0.0]  # fmt: skip
        return phase, feats, glob, idx, mu, ray


def sequence_inputs(state: PointerState, tokens: list[int]) -> PointerInputs:
    """`PointerState.inputs` before every next token of a whole sequence (teacher forcing).

    Args:
        state: a fresh state for the drawing.
        tokens: ``[BOS, …, EOS]``; step t predicts ``tokens[t + 1]``.

    Returns:
        The inputs of the T = len(tokens) - 1 steps.
    """
    rows = []
    for tok in tokens[:-1]:
        state.step(tok)
        rows.append(state.inputs())
    return PointerInputs.stack(rows)


def collate(batch: list[PointerInputs], T: int) -> dict[str, torch.Tensor]:
    """Pad sequences of inputs to (B, T, N_max); padded steps and candidates are masked out."""
    B, N = len(batch), max(max(x.feats.shape[1] for x in batch), 1)
    out = {
        "phase": torch.zeros(B, T, dtype=torch.long), "feats": torch.zeros(B, T, N, NUM_FEATURES),
        "glob": torch.zeros(B, T, NUM_GLOBALS), "idx": torch.zeros(B, T, N, dtype=torch.long),
        "mu": torch.zeros(B, T, N), "ray": torch.zeros(B, T, N), "valid": torch.zeros(B, T, N, dtype=torch.bool),
    }  # fmt: skip
    for i, x in enumerate(batch):
        t, n = min(len(x.phase), T), x.feats.shape[1]
        out["phase"][i, :t] = torch.from_numpy(x.phase[:t])
        out["glob"][i, :t] = torch.from_numpy(x.glob[:t])
        if n:
            for key in ("feats", "idx", "mu", "ray"):
                out[key][i, :t, :n] = torch.from_numpy(getattr(x, key)[:t])
            out["valid"][i, :t, :n] = True
    return out


class SketchPointer(nn.Module):
    """Bias on the generator's logits from the drawn joints (module docstring).

    Args:
        hidden: width of the candidate scorer.
        sharpness: multiplies the copy's bias across the coordinate bins in `step_bias` (decoding) only, after
            the root's bins (module docstring).
    """

    def __init__(self, *, hidden: int = 32, sharpness: float = 1.0) -> None:
        super().__init__()
        self.sharpness = sharpness
        width = NUM_FEATURES + 1 + NUM_GLOBALS  # + the generator's log-probability of the candidate's bin
        self.scorer = nn.Sequential(nn.Linear(width, hidden), nn.GELU(), nn.Linear(hidden, 1))
        self.none = nn.Sequential(nn.Linear(NUM_GLOBALS + 1, 16), nn.GELU(), nn.Linear(16, 1))
        self.boundary = nn.Sequential(nn.Linear(NUM_GLOBALS + 3, 16), nn.GELU(), nn.Linear(16, 2))
        nn.init.zeros_(self.boundary[2].weight)
        nn.init.zeros_(self.boundary[2].bias)
        self.gate = nn.Parameter(torch.zeros(()))
        self.log_sigma = nn.Parameter(torch.tensor([0.0, 1.5]))  # across / along the view ray, in bins

    def forward(self, logits: torch.Tensor, inputs: dict[str, torch.Tensor]) -> torch.Tensor:
        """The bias to add to ``logits``.

        Args:
            logits: (B, T, V) the generator's logits (read, not changed; no gradient flows into them).
            inputs: `collate`'s tensors for the same B, T.

        Returns:
            (B, T, V) bias, 0 off the coordinate bins, BRANCH and EOS, and 0 everywhere without candidates.
        """
        logits = logits.detach().float()
        phase, valid = inputs["phase"], inputs["valid"]  # (B, T), (B, T, N)
        lp = torch.log_softmax(logits, dim=-1)  # (B, T, V)
        lp_bins = torch.log_softmax(logits[..., :NUM_BINS], dim=-1)
        lp_cand = lp_bins.gather(-1, inputs["idx"])  # (B, T, N)
        glob = inputs["glob"]
        N = valid.shape[-1]
        x = torch.cat([inputs["feats"], lp_cand[..., None] / 10.0, glob[:, :, None].expand(-1, -1, N, -1)], -1)
        scores = self.scorer(x).squeeze(-1).masked_fill(~valid, float("-inf"))  # (B, T, N)
        lp_best = lp_cand.masked_fill(~valid, -1e4).amax(-1, keepdim=True)  # (B, T, 1)
        none = self.none(torch.cat([glob, lp_best.clamp(min=-30.0) / 10.0], -1))  # (B, T, 1)
        attn = torch.softmax(torch.cat([none, scores], -1), -1)  # (B, T, 1 + N)
        s_uv, s_d = self.log_sigma.clamp(-1.5, 4.0).exp()  # a third of a bin at the sharpest: no 0/0
        var = s_uv**2 + (s_d**2 - s_uv**2) * inputs["ray"] ** 2  # (B, T, N)
        bins = torch.arange(NUM_BINS, dtype=logits.dtype, device=logits.device)
        pmf = torch.softmax(-0.5 * (bins - inputs["mu"][..., None]) ** 2 / var[..., None], -1)  # (B, T, N, 256)
        mix = attn[..., :1] / NUM_BINS + (attn[..., 1:, None] * pmf).sum(-2)  # (B, T, 256)
        has = valid.any(-1)  # (B, T): a drawing with joints, at a step the pointer has a say
        on = (has & (phase != PHASE_NONE)).to(logits.dtype)[..., None]
        bias = torch.zeros_like(logits)
        bias[..., :NUM_BINS] = on * self.gate * torch.log(mix * NUM_BINS + 1e-6)
        special = torch.stack([lp[..., BRANCH], lp[..., EOS], torch.logsumexp(lp[..., :NUM_BINS], -1)], -1)
        be = self.boundary(torch.cat([glob, special.clamp(min=-30.0) / 10.0], -1))  # (B, T, 2)
        at = (has & (phase == PHASE_BOUNDARY)).to(logits.dtype)[..., None]
        bias[..., BRANCH] = (at * be[..., :1]).squeeze(-1)
        bias[..., EOS] = (at * be[..., 1:]).squeeze(-1)
        return bias

    @torch.no_grad()
    def step_bias(self, logits: torch.Tensor, state: PointerState) -> torch.Tensor:
        """The bias for one decoding step: ``logits`` (V,) → (V,), from ``state``'s inputs before the token."""
        phase, feats, glob, idx, mu, ray = state.inputs()
        if phase == PHASE_NONE:
            return torch.zeros_like(logits)

        def t(a: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(np.asarray(a))[None, None]

        x = {"phase": torch.tensor([[phase]]), "feats": t(feats.astype(np.float32)), "glob": t(glob.astype(np.float32)),
             "mu": t(mu.astype(np.float32)), "ray": t(ray.astype(np.float32)), "idx": t(idx),
             "valid": torch.ones(1, 1, len(mu), dtype=torch.bool)}  # fmt: skip
        bias = self.forward(logits[None, None], x)[0, 0]
        if self.sharpness == 1.0 or not state.joints:  # no joint out yet: the root's bins stay a hedge (docstring)
            return bias
        net = logits[:NUM_BINS].float()
        sharp = self.sharpness * bias[:NUM_BINS]
        # where among the bins, not whether a bin: BRANCH and EOS keep the odds they had against all bins
        shift = torch.logsumexp(net + sharp, 0) - torch.logsumexp(net + bias[:NUM_BINS], 0)
        bias[:NUM_BINS] = sharp - shift
        return bias
