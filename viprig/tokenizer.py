"""UniRig's skeleton-tree tokens: DFS joint order, 256 coordinate bins, ``branch`` for non-chain parents.

Vocabulary (ids as in UniRig's ``TokenizerPart``, so ``vocab_size`` is 267):

====================  =========  ==============================================
ids                   name       use here
====================  =========  ==============================================
0 … 255               bins       one coordinate, 256 bins over [-1, 1]
256                   BRANCH     next 3 tokens are the parent, then the joint
257 / 258 / 259       BOS/EOS/PAD
260                   SPRING     reserved (never emitted, never allowed)
261 / 262             PART_*     reserved (body / hand)
263 … 266             CLS_*      reserved (none / vroid / mixamo / articulationxl)
====================  =========  ==============================================

Our sequences are ``[BOS, joint tokens…, EOS]`` with no class or part token; the reserved ids exist
only so embedding tables line up with UniRig's.

A joint is its 3 bins ``x y z``. In the depth-first (pre-order) sequence the parent of a joint is
normally the joint just before it; when it is not, the joint is written ``BRANCH px py pz x y z``
with the parent's bins. Decoding resolves such a parent to the nearest earlier decoded joint
(squared distance in bin space, first one on ties), exactly as UniRig does.

Child order: children of a joint are visited in ascending order of their quantized ``(z, x, y)``
bins, ties broken by joint index (sorting on bins keeps the order stable under sub-bin noise).

Encoding rounds a coordinate to its nearest bin and decoding reads a bin back at the point that
rounds to it, so decode∘encode moves a joint by at most half a bin and encode∘decode is exact.
UniRig reads bins back half a bin higher (``+ 0.5``); against targets that were rounded, that put every
decoded joint half a bin off (the sketch lift read back so scored 1.27 -> 1.40 % CD-J2J on SynthRig test).
Only the anchors a spatial generator looks from keep UniRig's reading (`anchor_point`): the shipped
adapters were trained on it. A decoder may also pass each joint's sub-bin offsets, its own estimate of
where within the chosen bin the joint lies (`viprig.models.skeleton_decoding.sub_bin_offset`).
"""

from __future__ import annotations

import numpy as np

from .errors import RigError
from .skeleton import MAX_JOINTS, Skeleton

NUM_BINS = 256
COORD_RANGE = (-1.0, 1.0)
BRANCH = 256
BOS = 257
EOS = 258
PAD = 259
SPRING = 260
PART_BODY = 261
PART_HAND = 262
CLS_NONE = 263
CLS_VROID = 264
CLS_MIXAMO = 265
CLS_ARTICULATIONXL = 266
VOCAB_SIZE = 267

_TOKEN_NAMES = {BRANCH: "BRANCH", BOS: "BOS", EOS: "EOS", PAD: "PAD"}


def _token_name(t: int) -> str:
    if 0 <= t < NUM_BINS:
        return f"coordinate bin {t}"
    if t in _TOKEN_NAMES:
        return _TOKEN_NAMES[t]
    if NUM_BINS <= t < VOCAB_SIZE:
        return f"reserved token {t}"
    return f"out-of-vocabulary token {t}"


def _make_mask(ids: list[int] | range) -> np.ndarray:
    m = np.zeros(VOCAB_SIZE, dtype=bool)
    m[list(ids)] = True
    m.flags.writeable = False  # shared between states; callers must copy to modify
    return m


_MASK_BOS = _make_mask([BOS])
_MASK_COORD = _make_mask(range(NUM_BINS))
_MASK_AFTER_JOINT = _make_mask([*range(NUM_BINS), BRANCH, EOS])
_MASK_EOS = _make_mask([EOS])
_MASK_DONE = _make_mask([PAD])


def quantize(x: np.ndarray) -> np.ndarray:
    """Coordinates in [-1, 1] to bins: ``clip(round((x + 1) / 2 * 256), 0, 255)``.

    Values outside [-1, 1] are clipped to the end bins.

    Args:
        x: array of coordinates, any shape.

    Returns:
        int64 array of bins, same shape.
    """
    lo, hi = COORD_RANGE
    b = np.rint((np.asarray(x, dtype=np.float64) - lo) / (hi - lo) * NUM_BINS)
    return np.clip(b, 0, NUM_BINS - 1).astype(np.int64)


def dequantize(b: np.ndarray) -> np.ndarray:
    """Bins to coordinates: ``b / 256 * 2 - 1``, the point `quantize` rounds to ``b``.

    Args:
        b: bins in [0, 255], any shape; fractional bins (a bin plus a sub-bin offset) read back as well.

    Returns:
        float32 array of coordinates, same shape.
    """
    lo, hi = COORD_RANGE
    return (np.asarray(b, dtype=np.float64) / NUM_BINS * (hi - lo) + lo).astype(np.float32)


def anchor_point(b: np.ndarray) -> np.ndarray:
    """Bins to the anchor a spatial generator looks from: UniRig's reading ``(b + 0.5) / 256 * 2 - 1``.

    Half a bin above `dequantize`; kept for the anchors alone because the shipped adapters were trained on it.
    """
    return dequantize(np.asarray(b, dtype=np.float64) + 0.5)


class AnchorTracker:
    """Where decoding "is": the last complete coordinate triple of the tokens seen so far.

    A triple completes at the third bin of a joint (or of a ``BRANCH`` parent), so while the bins of a
    joint are being emitted the anchor is its parent (or the joint before it), and after a ``BRANCH``
    parent it is that parent. A spatial skeleton generator uses the anchor's position in the prompt view
    to look at the part of the sketch it is growing from.
    """

    def __init__(self) -> None:
        self.point: np.ndarray | None = None  # (3,) float32 in [-1, 1], None before the first triple
        self._bins: list[int] = []

    def step(self, token: int) -> np.ndarray | None:
        """Take one token; returns the anchor after it."""
        if 0 <= token < NUM_BINS:
            self._bins.append(int(token))
            if len(self._bins) == 3:
                self.point, self._bins = anchor_point(np.asarray(self._bins)), []
        else:
            self._bins = []
        return self.point


def anchor_points(tokens: list[int] | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`AnchorTracker` over a whole sequence: the anchor after every token.

    Args:
        tokens: a sequence (or prefix) ``[BOS, …]``.

    Returns:
        ``points`` (T, 3) float32 in [-1, 1] (zeros before the first triple) and ``known`` (T,) bool.
    """
    toks = np.asarray(tokens, dtype=np.int64).reshape(-1)
    points = np.zeros((len(toks), 3), np.float32)
    known = np.zeros(len(toks), bool)
    tracker = AnchorTracker()
    for t, tok in enumerate(toks):
        p = tracker.step(int(tok))
        if p is not None:
            points[t], known[t] = p, True
    return points, known


def max_sequence_length(num_joints: int) -> int:
    """Longest token sequence (with BOS and EOS) for ``num_joints`` joints: every non-root joint branched."""
    return 2 + 3 + 7 * max(num_joints - 1, 0)


class GrammarState:
    """Incremental grammar of the token sequence, for constrained decoding (O(1) per step).

    Grammar: ``BOS`` first; the first joint (the root) is 3 coordinates; after a complete joint
    come a coordinate (a chained child), ``BRANCH`` (then 3 parent + 3 joint coordinates) or ``EOS``;
    once ``max_joints`` joints are complete only ``EOS`` is allowed; after ``EOS`` only ``PAD``.

    Args:
        max_joints: joint limit that forces ``EOS``.
    """

    __slots__ = ("max_joints", "num_joints", "pending", "started", "done", "length")

    def __init__(self, max_joints: int = MAX_JOINTS) -> None:
        if max_joints < 1:
            raise RigError(f"max_joints must be at least 1; got {max_joints}.")
        self.max_joints = int(max_joints)
        self.num_joints = 0  # complete joints so far
        self.pending = 0  # coordinate tokens still owed by the current joint (or branch)
        self.started = False  # BOS seen
        self.done = False  # EOS seen
        self.length = 0  # tokens consumed

    def mask(self) -> np.ndarray:
        """Read-only (vocab_size,) bool mask of the tokens allowed next."""
        if not self.started:
            return _MASK_BOS
        if self.done:
            return _MASK_DONE
        if self.pending > 0 or self.num_joints == 0:
            return _MASK_COORD
        if self.num_joints >= self.max_joints:
            return _MASK_EOS
        return _MASK_AFTER_JOINT

    def step(self, token: int) -> GrammarState:
        """Consume one token.

        Args:
            token: the next token id.

        Returns:
            ``self`` (mutated), for chaining.

        Raises:
            RigError: when the grammar does not allow ``token`` here.
        """
        t = int(token)
        m = self.mask()
        if not (0 <= t < VOCAB_SIZE and m[t]):
            allowed = self._describe(m)
            raise RigError(
                f"Malformed skeleton token sequence: {_token_name(t)} at position {self.length} "
                f"(after {self.num_joints} complete joints); expected {allowed}."
            )
        self.length += 1
        if t == BOS:
            self.started = True
        elif t == EOS:
            self.done = True
        elif t == BRANCH:
            self.pending = 6
        elif t < NUM_BINS:
            if self.pending == 0:  # a coordinate after a complete joint (or BOS) starts a new joint
                self.pending = 3
            self.pending -= 1
            if self.pending == 0:
                self.num_joints += 1
        return self

    @property
    def finished(self) -> bool:
        """True once ``EOS`` has been consumed."""
        return self.done

    @property
    def at_joint_boundary(self) -> bool:
        """True when the tokens so far end with a complete joint (a valid place to stop)."""
        return self.started and not self.done and self.pending == 0 and self.num_joints > 0

    def copy(self) -> GrammarState:
        """An independent copy (for beam search or speculative steps)."""
        other = GrammarState.__new__(GrammarState)
        for k in self.__slots__:
            setattr(other, k, getattr(self, k))
        return other

    @staticmethod
    def _describe(m: np.ndarray) -> str:
        parts = []
        if m[:NUM_BINS].any():
            parts.append("a coordinate bin (0-255)")
        parts += [_TOKEN_NAMES[t] for t in (BRANCH, BOS, EOS, PAD) if m[t]]
        return " or ".join(parts)


class SkeletonTokenizer:
    """Encode a `Skeleton` in the [-1, 1] frame to UniRig DFS tokens and decode them back.

    Args:
        max_joints: most joints a sequence may hold; ``allowed_next`` forces ``EOS`` at this count.
    """

    num_bins = NUM_BINS
    vocab_size = VOCAB_SIZE
    branch = BRANCH
    bos = BOS
    eos = EOS
    pad = PAD

    def __init__(self, max_joints: int = MAX_JOINTS) -> None:
        if not 1 <= max_joints <= MAX_JOINTS:
            raise RigError(f"max_joints must lie in [1, {MAX_JOINTS}]; got {max_joints}.")
        self.max_joints = int(max_joints)

    @property
    def max_length(self) -> int:
        """Longest sequence (BOS and EOS included) this tokenizer can produce or accept."""
        return max_sequence_length(self.max_joints)

    def dfs_order(self, skeleton: Skeleton) -> list[int]:
        """Joint indices in token order: pre-order DFS from the root, children by quantized (z, x, y) bins.

        Args:
            skeleton: the skeleton.

        Returns:
            ``order`` with ``order[i]`` the original index of the i-th joint in the sequence.
        """
        bins = quantize(skeleton.joints)
        kids = skeleton.children()
        order, stack = [], [skeleton.root]
        while stack:
            j = stack.pop()
            order.append(j)
            # The stack pops last-first, so push the children in descending key order.
            stack.extend(sorted(kids[j], key=lambda c: (bins[c, 2], bins[c, 0], bins[c, 1], c), reverse=True))
        return order

    def encode(self, skeleton: Skeleton, *, return_order: bool = False) -> list[int] | tuple[list[int], list[int]]:
        """Tokens ``[BOS, joints…, EOS]`` of a skeleton in the [-1, 1] frame.

        Joints outside [-1, 1] are clipped to the end bins (the model's frame never exceeds it; a
        clipped joint decodes at the cube's face). Two joints that share all three bins make a
        branch's parent ambiguous; decoding then picks the first of them.

        Args:
            skeleton: the skeleton (at most ``max_joints`` joints).
            return_order: also return the DFS order.

        Returns:
            The token list, or ``(tokens, order)`` where ``order[i]`` is the original index of the
            i-th decoded joint (so ``decode(tokens)`` matches ``skeleton.reindexed(order)``).

        Raises:
            RigError: when the skeleton has more than ``max_joints`` joints.
        """
        if skeleton.num_joints > self.max_joints:
            raise RigError(
                f"The skeleton has {skeleton.num_joints} joints but the tokenizer allows at most {self.max_joints}."
            )
        bins = quantize(skeleton.joints).tolist()
        order = self.dfs_order(skeleton)
        parents = skeleton.parents
        tokens = [BOS]
        for i, j in enumerate(order):
            p = int(parents[j])
            if i > 0 and p != order[i - 1]:
                tokens.append(BRANCH)
                tokens.extend(bins[p])
            tokens.extend(bins[j])
        tokens.append(EOS)
        return (tokens, order) if return_order else tokens

    def decode(self, tokens: list[int] | np.ndarray, offsets: list[float] | np.ndarray | None = None) -> Skeleton:
        """Skeleton from tokens, in the [-1, 1] frame, joints numbered in sequence order (root 0).

        Decoding stops at the first ``EOS``; anything after it is ignored. Without ``EOS`` the
        sequence may end at a joint boundary, optionally followed by ``PAD`` tokens.

        Args:
            tokens: 1-D sequence of token ids starting with ``BOS``.
            offsets: per token, where about its bin the decoder put it, in bins (a joint's own coordinates only;
                the entries of other tokens are ignored); None reads every bin at its rounding point. Joints stay
                inside the bins' span.

        Returns:
            The decoded `Skeleton`.

        Raises:
            RigError: for an empty sequence, a missing ``BOS``, a token the grammar forbids, or a
                sequence cut inside a joint.
        """
        seq = np.asarray(tokens)
        if seq.ndim != 1:
            raise RigError(f"Skeleton tokens must be a 1-D sequence; got shape {seq.shape}.")
        if seq.size and not np.issubdtype(seq.dtype, np.integer):
            raise RigError(f"Skeleton tokens must be integers; got dtype {seq.dtype}.")
        toks = [int(t) for t in seq]
        if not toks:
            raise RigError("Cannot decode an empty token sequence; it must start with BOS (257).")
        if EOS in toks:
            toks = toks[: toks.index(EOS) + 1]
        else:
            while toks and toks[-1] == PAD:  # padded batch without EOS: trailing PAD ends it
                toks.pop()
        if offsets is not None and len(offsets) < len(toks):
            raise RigError(f"decode needs one sub-bin offset per token; got {len(offsets)} for {len(toks)} tokens.")
        state = GrammarState(self.max_joints)
        bins = np.zeros((self.max_joints, 3), dtype=np.int64)
        where = np.zeros((self.max_joints, 3))  # sub-bin offsets of the joints' bins
        parents: list[int] = []
        unit: list[int] = []  # coordinates of the current joint (6 when branched)
        unit_offsets: list[float] = []
        branched = False
        for i, t in enumerate(toks):
            state.step(t)  # raises RigError with position and expectation
            if t == BRANCH:
                branched = True
            elif t < NUM_BINS:
                unit.append(t)
                unit_offsets.append(0.0 if offsets is None else float(offsets[i]))
                if state.pending == 0:
                    n = len(parents)
                    if branched:
                        # Parent = nearest earlier joint to the written parent bins (first on ties).
                        d = ((bins[:n] - np.asarray(unit[:3])) ** 2).sum(1)
                        parents.append(int(d.argmin()))
                    else:
                        parents.append(n - 1)  # the root gets -1, chained joints the previous one
                    bins[n], where[n] = unit[-3:], unit_offsets[-3:]
                    unit, unit_offsets, branched = [], [], False
        if state.num_joints == 0:
            raise RigError("The token sequence holds no complete joint; a skeleton needs at least the root.")
        if state.pending:
            raise RigError(
                f"The token sequence ends inside a joint ({state.pending} coordinate tokens missing after "
                f"{state.num_joints} complete joints)."
            )
        n = len(parents)
        return Skeleton(dequantize(np.clip(bins[:n] + where[:n], 0, NUM_BINS - 1)), np.asarray(parents, dtype=np.int64))

    def grammar(self) -> GrammarState:
        """A fresh incremental grammar state (expects ``BOS`` first)."""
        return GrammarState(self.max_joints)

    def allowed_next(self, prefix: list[int] | np.ndarray) -> np.ndarray:
        """Bool mask over the vocabulary of the tokens the grammar allows after ``prefix``.

        Replays the prefix, so it costs O(len(prefix)); decoding loops should keep a `GrammarState`
        (``grammar()``) and call ``.step(token)`` / ``.mask()`` instead.

        Args:
            prefix: tokens so far (empty, or starting with ``BOS``).

        Returns:
            A writable (vocab_size,) bool array.

        Raises:
            RigError: when the prefix itself breaks the grammar.
        """
        state = GrammarState(self.max_joints)
        for t in np.asarray(prefix, dtype=np.int64).reshape(-1):
            state.step(int(t))
        return state.mask().copy()
