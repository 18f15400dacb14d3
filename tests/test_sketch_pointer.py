"""The learned sketch pointer (`viprig.models.sketch_pointer`): identity when fresh or blank, gradients only into
the pointer, teacher forcing and decoding reading the same inputs, and a pointer that learns to copy the drawing."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from _tiny_models import tiny_generator
from _toy import cross

from viprig.models.decode_options import DecodeOptions
from viprig.models.sketch_pointer import (
    PHASE_BOUNDARY,
    PHASE_JOINT,
    PHASE_PARENT,
    PointerState,
    SketchPointer,
    collate,
    count_feature,
    sequence_inputs,
)
from viprig.tokenizer import BOS, BRANCH, EOS, NUM_BINS, SkeletonTokenizer

torch.set_num_threads(1)
FRONT = np.array([0.0, 0.0, -1.0])


def _state(sk) -> PointerState:
    edges = np.array([(j, int(p)) for j, p in enumerate(sk.parents) if p >= 0]).reshape(-1, 2)
    return PointerState(sk.joints, edges, np.tile(FRONT, (sk.num_joints, 1)))


def _open(pointer: SketchPointer, seed: int = 0) -> SketchPointer:
    """Non-zero gates and boundary head, as after training."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        pointer.gate.fill_(0.7)
        for p in pointer.boundary[2].parameters():
            p.copy_(torch.randn(p.shape, generator=g) * 0.3)
    return pointer


def _gen():
    return tiny_generator("ca4", pointer=True, pointer_hidden=8)


def _inputs(gen, sk):
    tokens = SkeletonTokenizer().encode(sk)
    t = torch.tensor(tokens)[None]
    lat = torch.randn(1, gen.config.backbone.shape.num_latents, gen.config.backbone.shape.dim)
    return tokens, t, lat, collate([sequence_inputs(_state(sk), tokens)], len(tokens) - 1)


def test_state_phases_follow_the_grammar():
    _, sk = cross()
    tokens = SkeletonTokenizer().encode(sk)
    x = sequence_inputs(_state(sk), tokens)
    nxt = np.array(tokens[1:])
    assert (x.phase[nxt == BRANCH] == PHASE_BOUNDARY).all()  # a BRANCH is only ever taken at a boundary
    assert (x.phase[nxt == EOS] == PHASE_BOUNDARY).all()
    after_branch = np.flatnonzero(np.array(tokens[:-1]) == BRANCH)
    assert (x.phase[after_branch] == PHASE_PARENT).all()  # the parent's bins: candidates at decoded joints
    assert x.phase[0] == PHASE_BOUNDARY and x.phase[1] == PHASE_JOINT
    # drawn exactly, every drawn joint is covered by the end, and none before the first joint
    assert x.feats[0, :, 0].max() == 0 and x.feats[-1, :, 0].min() > 0.9


def test_count_feature_is_the_ratio_up_to_twice_the_drawing_and_keeps_growing_past_it():
    assert [count_feature(n, 4) for n in (0, 2, 4, 8)] == [0.0, 0.5, 1.0, 2.0]
    assert count_feature(9, 4) == pytest.approx(2.0 + np.log(9 / 8))
    assert count_feature(82, 2) == pytest.approx(2 + np.log(20.5))  # 82 joints for 2 drawn: no longer read as 4
    grid = [count_feature(n, 2) for n in range(200)]
    assert all(b > a for a, b in zip(grid, grid[1:]))  # a run-on decode never reads as a shorter one
    # the state feeds it to the pointer at every step with a say: 6 joints decoded over a 2-joint drawing
    state = PointerState(np.array([[0.0, 0.0, 0.0], [0.0, 0.5, 0.0]]), np.array([[0, 1]]), np.tile(FRONT, (2, 1)))
    for tok in [BOS] + [100, 100, 100] * 3 + [120, 130, 140] * 3:
        state.step(tok)
    assert state.inputs()[0] == PHASE_BOUNDARY and state.inputs()[2][5] == pytest.approx(2 + np.log(1.5))


def test_fresh_pointer_leaves_the_generator_unchanged():
    gen, (_, sk) = _gen(), cross()
    tokens, t, lat, inputs = _inputs(gen, sk)
    with torch.no_grad():
        torch.testing.assert_close(gen(lat, t[:, :-1], pointer_inputs=inputs), gen(lat, t[:, :-1]), rtol=0, atol=0)


def test_no_drawn_joint_adds_nothing_whatever_the_weights():
    gen, (_, sk) = _gen(), cross()
    _open(gen.pointer)
    tokens, t, lat, _ = _inputs(gen, sk)
    empty = PointerState(np.zeros((0, 3)), np.zeros((0, 2), int), np.zeros((0, 3)))
    inputs = collate([sequence_inputs(empty, tokens)], len(tokens) - 1)
    with torch.no_grad():
        torch.testing.assert_close(gen(lat, t[:, :-1], pointer_inputs=inputs), gen(lat, t[:, :-1]), rtol=0, atol=0)


def test_gradient_reaches_every_pointer_parameter_and_nothing_else():
    gen, (_, sk) = _gen(), cross()
    gen.requires_grad_(False)
    gen.pointer.requires_grad_(True)
    _open(gen.pointer)
    tokens, t, lat, inputs = _inputs(gen, sk)
    gen.loss(lat, t, pointer_inputs=inputs).backward()
    for name, p in gen.pointer.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name
    assert all(p.grad is None for n, p in gen.named_parameters() if not n.startswith("pointer."))


def _teacher_forced(gen, sk):
    """An opened pointer's tokens, the backbone's logits on them and the pointer's teacher-forced bias (T, V)."""
    _open(gen.pointer)
    tokens, t, lat, inputs = _inputs(gen, sk)
    with torch.no_grad():
        logits = gen.backbone(lat, t[:, :-1])
        return tokens, logits, inputs, gen.pointer(logits, inputs)[0]


def test_decoding_reads_what_teacher_forcing_reads():
    """The bias of each decoding step equals the teacher-forced bias at that position (same state, same logits)."""
    gen, (_, sk) = _gen(), cross()
    tokens, logits, _, full = _teacher_forced(gen, sk)
    state = _state(sk)
    for i, tok in enumerate(tokens[:-1]):
        state.step(tok)
        torch.testing.assert_close(gen.pointer.step_bias(logits[0, i], state), full[i])


def test_sharpness_sharpens_where_among_bins_in_decoding_only():
    """Sharpness multiplies the copy's bias across coordinate bins at decoding, after the root, keeping the odds of
    a bin against BRANCH and EOS; teacher forcing never sees it."""
    gen, (_, sk) = _gen(), cross()
    tokens, logits, inputs, full = _teacher_forced(gen, sk)
    gen.pointer.sharpness = 3.0
    with torch.no_grad():
        torch.testing.assert_close(gen.pointer(logits, inputs)[0], full)  # the training loss never sees it
    state, bins = _state(sk), slice(0, NUM_BINS)
    for i, tok in enumerate(tokens[:-1]):
        state.step(tok)
        net, plain, sharp = logits[0, i], full[i], gen.pointer.step_bias(logits[0, i], state)
        torch.testing.assert_close(sharp[[BRANCH, EOS]], plain[[BRANCH, EOS]])
        if not state.joints:  # the root's bins: unchanged
            torch.testing.assert_close(sharp, plain)
            continue
        offset = sharp[bins] - 3.0 * plain[bins]
        torch.testing.assert_close(offset, offset[:1].expand_as(offset))  # 3x across bins, up to one constant
        mass = [torch.logsumexp(net[bins] + b[bins], 0) for b in (plain, sharp)]
        torch.testing.assert_close(mass[1], mass[0])  # a bin as likely against BRANCH / EOS as before
    assert tiny_generator("ca4", pointer=True, pointer_sharpness=2.5).pointer.sharpness == 2.5  # from the config


def test_decoding_with_a_pointer_is_seeded_and_fresh_pointers_change_nothing():
    gen, (_, sk) = _gen(), cross()
    lat = torch.randn(1, gen.config.backbone.shape.num_latents, gen.config.backbone.shape.dim)
    opts = DecodeOptions(greedy=False, temperature=1.0, seed=3, max_joints=12)
    plain = gen.generate_tokens(lat, None, opts)
    assert gen.generate_tokens(lat, None, opts, pointer=_state(sk)) == plain  # fresh: identity
    _open(gen.pointer)
    a = gen.generate_tokens(lat, None, opts, pointer=_state(sk))
    assert a == gen.generate_tokens(lat, None, opts, pointer=_state(sk))


def test_a_trained_pointer_copies_the_drawing_into_free_decoding():
    """Trained on one drawn rig over a random (untrained) backbone, greedy decoding reproduces the drawing's joints."""
    from viprig.metrics import skeleton_cd

    gen, (_, sk) = _gen(), cross()
    gen.requires_grad_(False)
    gen.pointer.requires_grad_(True)
    tokens, t, lat, inputs = _inputs(gen, sk)
    before = gen.generate(lat, None, DecodeOptions(max_joints=12), pointer=_state(sk))
    opt = torch.optim.Adam(gen.pointer_parameters(), lr=0.05)
    for _ in range(150):
        loss = gen.loss(lat, t, pointer_inputs=inputs)
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = gen.generate(lat, None, DecodeOptions(max_joints=12), pointer=_state(sk))
    assert skeleton_cd(after, sk)["j2j"] < 1.0 < skeleton_cd(before, sk)["j2j"]
    assert after.num_joints == sk.num_joints and tokens[0] == BOS
