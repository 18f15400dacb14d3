import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from viprig.errors import RigError
from viprig.skeleton import Skeleton
from viprig.tokenizer import (
    BOS,
    BRANCH,
    EOS,
    NUM_BINS,
    PAD,
    VOCAB_SIZE,
    GrammarState,
    SkeletonTokenizer,
    anchor_point,
    anchor_points,
    dequantize,
    max_sequence_length,
    quantize,
)

TOK = SkeletonTokenizer()


@st.composite
def trees(draw, max_joints: int = 80) -> Skeleton:
    J = draw(st.integers(1, max_joints))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    # Random labelled tree: joint k>0 (in a random relabelling) hangs under an earlier one.
    perm = rng.permutation(J)
    parents = np.full(J, -1, dtype=np.int64)
    for k in range(1, J):
        parents[perm[k]] = perm[rng.integers(0, k)]
    joints = rng.uniform(-1, 1, size=(J, 3)).astype(np.float32)
    if draw(st.booleans()) and J > 1:  # sometimes snap to a coarse grid, forcing shared bins
        joints = np.round(joints * 2) / 2
    return Skeleton(joints, parents)


def test_vocabulary_matches_unirig():
    assert (NUM_BINS, BRANCH, BOS, EOS, PAD, VOCAB_SIZE) == (256, 256, 257, 258, 259, 267)
    assert TOK.vocab_size == 267


def test_quantization_formulas():
    x = np.array([-1.0, -0.5, 0.0, 0.999, 1.0, 1.7, -3.0])
    b = quantize(x)
    assert b.tolist() == [0, 64, 128, 255, 255, 255, 0]
    assert dequantize(np.array([0, 128, 255])) == pytest.approx([-1, 0, 1 - 2 / 256])
    # anchors keep UniRig's half-bin-up reading, which the shipped spatial adapters were trained on
    assert anchor_point(np.array([0, 128, 255])) == pytest.approx([-1 + 1 / 256, 1 / 256, 1 - 1 / 256])


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-0.99, 0.99), min_size=1, max_size=20))
def test_read_back_is_unbiased_and_exact_on_bins(xs):
    # a decoded coordinate is the point its bin was rounded from, give or take half a bin, and re-encodes exactly
    x = np.asarray(xs)
    b = quantize(x)
    assert np.abs(dequantize(b) - x).max() <= 1 / 256 + 1e-6  # half a bin of the 2-wide frame
    assert quantize(dequantize(b)).tolist() == b.tolist()


def test_decode_reads_joints_at_their_sub_bin_offsets():
    # root -> a, and root -> c through BRANCH: the parent's bins carry offsets that must not reach any joint
    joints = np.array([[0, 0, 0], [0, 0.5, 0], [0.5, 0, 0.5]], np.float32)
    tokens = TOK.encode(Skeleton(joints, [-1, 0, 0]))  # BOS r a BRANCH r c EOS
    offsets = np.zeros(len(tokens))
    offsets[1:4] = [0.25, -0.25, 0.5]  # root
    offsets[8:11] = 0.4  # the root's bins written as c's parent: ignored
    offsets[11:14] = [-0.5, 0.0, 0.1]  # c
    dec = TOK.decode(tokens, offsets)
    plain = TOK.decode(tokens)
    moved = np.array([[0.25, -0.25, 0.5], [0, 0, 0], [-0.5, 0, 0.1]]) / 128  # bins of the 2-wide frame
    np.testing.assert_allclose(dec.joints - plain.joints, moved, atol=1e-6)
    assert dec.parents.tolist() == plain.parents.tolist() == [-1, 0, 0]
    with pytest.raises(RigError, match="offset"):
        TOK.decode(tokens, offsets[:5])


def test_chain_and_branch_layout():
    # root -> a -> b, and root -> c (c needs a branch back to the root)
    joints = np.array([[0, 0, 0], [0, 0.5, 0], [0, 1, 0], [0.5, 0, 0.5]], np.float32)
    sk = Skeleton(joints, [-1, 0, 1, 0])
    tokens, order = TOK.encode(sk, return_order=True)
    r, a, b, c = quantize(joints).tolist()
    # children of the root sorted by (z, x, y): a (z=0) before c (z=0.5)
    assert order == [0, 1, 2, 3]
    assert tokens == [BOS, *r, *a, *b, BRANCH, *r, *c, EOS]
    dec = TOK.decode(tokens)
    assert dec.parents.tolist() == [-1, 0, 1, 0]
    np.testing.assert_array_equal(dec.joints, dequantize(quantize(joints)))


def test_anchor_is_the_last_complete_joint():
    # root -> a -> b, and root -> c: while a joint's bins stream in, the anchor is the joint it grows from
    joints = np.array([[0, 0, 0], [0, 0.5, 0], [0, 1, 0], [0.5, 0, 0.5]], np.float32)
    tokens = TOK.encode(Skeleton(joints, [-1, 0, 1, 0]))  # BOS r a b BRANCH r c EOS
    points, known = anchor_points(tokens)
    r, a, b, c = anchor_point(quantize(joints))
    # the anchor after each token: none until the root's 3rd bin; b through BRANCH and the parent's bins
    expect = [None] * 3 + [r] * 3 + [a] * 3 + [b] * 4 + [r] * 3 + [c] * 2
    assert len(expect) == len(tokens) == 18
    assert known.tolist() == [e is not None for e in expect]
    for t, e in enumerate(expect):
        if e is not None:
            np.testing.assert_array_equal(points[t], e)
        else:
            assert (points[t] == 0).all()


def test_child_order_uses_zxy_key():
    joints = np.array([[0, 0, 0], [0.5, 0, 0.2], [-0.5, 0, 0.2], [0, 0, -0.4]], np.float32)
    sk = Skeleton(joints, [-1, 0, 0, 0])
    assert TOK.dfs_order(sk) == [0, 3, 2, 1]


def test_single_joint():
    sk = Skeleton(np.array([[0.1, 0.2, 0.3]]), [-1])
    tokens = TOK.encode(sk)
    assert len(tokens) == 5 and tokens[0] == BOS and tokens[-1] == EOS
    dec = TOK.decode(tokens)
    assert dec.num_joints == 1 and dec.parents.tolist() == [-1]


@settings(max_examples=80, deadline=None)
@given(trees())
def test_round_trip(sk: Skeleton):
    tokens, order = TOK.encode(sk, return_order=True)
    assert len(tokens) <= max_sequence_length(sk.num_joints)
    dec = TOK.decode(tokens)
    ref = sk.reindexed(order)
    assert dec.num_joints == sk.num_joints
    np.testing.assert_array_equal(dec.joints, dequantize(quantize(ref.joints)))
    bins = quantize(sk.joints)
    if len(np.unique(bins, axis=0)) == sk.num_joints:
        assert dec.parents.tolist() == ref.parents.tolist()


@settings(max_examples=60, deadline=None)
@given(trees(max_joints=40))
def test_every_prefix_accepted(sk: Skeleton):
    tokens = TOK.encode(sk)
    state = TOK.grammar()
    for i, t in enumerate(tokens):
        assert TOK.allowed_next(tokens[:i])[t]
        assert state.mask()[t]
        state.step(t)
    assert state.finished
    assert state.mask().tolist() == TOK.allowed_next(tokens).tolist()
    assert np.flatnonzero(state.mask()).tolist() == [PAD]


def test_grammar_masks():
    m = TOK.allowed_next([])
    assert np.flatnonzero(m).tolist() == [BOS]
    m = TOK.allowed_next([BOS])  # root: coordinates only
    assert m[:NUM_BINS].all() and not m[NUM_BINS:].any()
    m = TOK.allowed_next([BOS, 1, 2])
    assert m[:NUM_BINS].all() and not m[NUM_BINS:].any()
    m = TOK.allowed_next([BOS, 1, 2, 3])  # complete joint
    assert m[:NUM_BINS].all() and m[BRANCH] and m[EOS] and not m[BOS] and not m[PAD]
    assert not m[260:].any()  # reserved ids never allowed
    for k in range(6):  # after branch: 3 parent then 3 joint coordinates
        m = TOK.allowed_next([BOS, 1, 2, 3, BRANCH, *range(k)])
        assert m[:NUM_BINS].all() and not m[NUM_BINS:].any()


def test_max_joints_forces_eos():
    tok = SkeletonTokenizer(max_joints=2)
    m = tok.allowed_next([BOS, 1, 2, 3, 4, 5, 6])
    assert np.flatnonzero(m).tolist() == [EOS]
    m = tok.allowed_next([BOS, 1, 2, 3, BRANCH, 1, 2, 3])
    assert m[:NUM_BINS].all()  # a joint already under way may finish
    with pytest.raises(RigError):
        tok.decode([BOS, 1, 2, 3, 4, 5, 6, 7, 8, 9, EOS])
    big = Skeleton(np.zeros((3, 3)), [-1, 0, 1])
    with pytest.raises(RigError, match="at most 2"):
        tok.encode(big)


def test_grammar_state_copy_and_errors():
    s = GrammarState()
    s.step(BOS).step(1).step(2)
    c = s.copy()
    c.step(3)
    assert c.at_joint_boundary and not s.at_joint_boundary
    with pytest.raises(RigError, match="BRANCH"):
        s.step(BRANCH)
    with pytest.raises(RigError):
        GrammarState().step(5)  # must start with BOS
    with pytest.raises(RigError):
        GrammarState().step(VOCAB_SIZE + 3)


def test_decode_tolerances_and_errors():
    body = [BOS, 10, 20, 30, 40, 50, 60]
    assert TOK.decode(body).num_joints == 2  # missing EOS
    assert TOK.decode(body + [PAD, PAD]).num_joints == 2
    assert TOK.decode(body + [EOS, PAD, 7, 7]).num_joints == 2  # after EOS ignored
    assert TOK.decode(np.array(body + [EOS])).num_joints == 2
    bad = [
        ([], "empty"),
        ([10, 20, 30, EOS], "BOS"),
        ([BOS, EOS], "EOS"),
        ([BOS, BRANCH, 1, 2, 3, 4, 5, 6, EOS], "BRANCH"),
        ([BOS, 1, 2, EOS], "EOS"),
        ([BOS, 1, 2, 3, 4, 5], "inside a joint"),
        ([BOS, 1, 2, 3, BOS], "BOS"),
        ([BOS, 1, 2, 3, 262, EOS], "reserved"),
        ([BOS, 1, 2, 3, PAD, 4, 5, 6], "PAD"),
    ]
    for toks, msg in bad:
        with pytest.raises(RigError, match=msg):
            TOK.decode(toks)
    with pytest.raises(RigError):
        TOK.decode([[BOS, 1, 2, 3]])
    with pytest.raises(RigError, match="integers"):
        TOK.decode(np.array([257.0, 1.0, 2.0, 3.0]))


def test_branch_parent_is_nearest_earlier_joint():
    # root (0,0,0) -> a (100,...) -> b; then a branch whose parent bins are near a, not exactly a
    toks = [BOS, 0, 0, 0, 100, 100, 100, 200, 200, 200, BRANCH, 101, 99, 100, 50, 50, 50, EOS]
    dec = TOK.decode(toks)
    assert dec.parents.tolist() == [-1, 0, 1, 1]


def test_out_of_frame_joints_clipped():
    sk = Skeleton(np.array([[0, 0, 0], [3.0, -2.0, 0.5]]), [-1, 0])
    dec = TOK.decode(TOK.encode(sk))
    assert dec.joints[1, 0] == pytest.approx(1 - 2 / 256) and dec.joints[1, 1] == pytest.approx(-1)
