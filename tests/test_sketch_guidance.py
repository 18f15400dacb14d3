"""Sketch-guided decoding: potentials on hand-computed cases, bookkeeping in step with the tokenizer, and
decoding that draws the sketch whatever the backbone (`viprig.models.sketch_guidance`)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from _tiny_models import MEDIA_DIM, tiny_generator
from _toy import cross

from viprig.errors import RigError
from viprig.models.sketch_guidance import SketchGuide, to_bin_space
from viprig.skeleton import Skeleton
from viprig.tokenizer import BOS, BRANCH, EOS, NUM_BINS, SkeletonTokenizer, dequantize

torch.set_num_threads(1)
FRONT = np.array([0.0, 0.0, -1.0])


def _guide(points, edges, direction=FRONT, **kw) -> SketchGuide:
    points = np.asarray(points, np.float64)
    return SketchGuide(points, edges, np.tile(direction, (len(points), 1)), **kw)


def test_to_bin_space_inverts_dequantize():
    b = np.array([0, 7, 128, 255])
    np.testing.assert_allclose(to_bin_space(dequantize(b)), b, atol=1e-4)


def test_one_drawn_joint_peaks_where_drawn_and_then_ends():
    p = dequantize(np.array([[40, 200, 100]]))
    g = _guide(p, np.zeros((0, 2), int), eps=1e-3)
    g.step(BOS)
    for axis, b in enumerate((40, 200, 100)):
        lp = g.log_potential()
        assert int(np.argmax(lp[:NUM_BINS])) == b, axis
        g.step(b)
    assert g.claimed.all() and g.owner == [0]
    lp = g.log_potential()
    assert lp[EOS] == pytest.approx(0.0) and lp[BRANCH] == pytest.approx(np.log(1e-3))
    np.testing.assert_allclose(lp[:NUM_BINS], np.log(1e-3 / NUM_BINS), rtol=1e-6)


def test_conditioning_moves_depth_along_the_view_ray():
    """With a ray at 45° in x-z, a joint drawn δ bins right of the lift sits deeper by the Gaussian's regression."""
    su, sd, delta = 1.0, 8.0, 4
    p = dequantize(np.array([[128, 128, 128]]))
    ray = np.array([1.0, 0.0, 1.0]) / np.sqrt(2)
    g = _guide(p, np.zeros((0, 2), int), direction=ray, sigma_uv=su, sigma_depth=sd)
    g.step(BOS)
    g.log_potential()
    g.step(128 + delta)
    g.log_potential()
    g.step(128)
    cov_xz, cov_xx = (sd**2 - su**2) / 2, (su**2 + sd**2) / 2
    expect = 128 + cov_xz / cov_xx * delta  # hand-computed E[z | x]
    assert int(np.argmax(g.log_potential()[:NUM_BINS])) == round(expect)


def test_a_claim_can_be_measured_across_the_view_alone():
    """A joint placed 10 bins deeper than drawn claims the drawn joint only when the claim ignores depth."""
    p = dequantize(np.array([[40, 200, 100]]))
    for claim_depth, claimed in ((None, False), (64.0, True)):
        g = _guide(p, np.zeros((0, 2), int), sigma_uv=0.7, sigma_depth=0.7, claim_sigma_depth=claim_depth)
        g.step(BOS)
        for b in (40, 200, 110):  # the front view's ray is the z axis
            g.log_potential()
            g.step(b)
        assert bool(g.claimed[0]) is claimed, claim_depth


def _tree() -> Skeleton:
    j = [[0, -0.5, 0], [0, 0, 0], [0, 0.4, 0], [-0.5, 0.4, 0], [-0.8, 0.4, 0.1], [0.5, 0.4, 0], [0, 0.7, 0.05]]
    return Skeleton(dequantize(np.rint(to_bin_space(np.array(j)))), [-1, 0, 1, 2, 3, 2, 2])


def test_the_guide_keeps_step_with_the_tokenizer_on_a_drawn_tree():
    """Stepping the encoded rig itself claims every drawn joint, once each, and only then allows the end."""
    sk = _tree()
    tokens, order = SkeletonTokenizer().encode(sk, return_order=True)
    g = _guide(sk.joints, sk.bones)
    g.step(tokens[0])
    for t in tokens[1:]:
        lp = g.log_potential()
        if t == EOS:
            assert lp[EOS] == pytest.approx(0.0)
        else:
            assert lp[t] > np.log(g.eps / NUM_BINS) + 5  # the drawn rig's next token is well supported
            if t < NUM_BINS:
                assert lp[EOS] == pytest.approx(np.log(g.eps)) or not g.claimed.all()
        g.step(t)
    assert g.claimed.all() and g.owner == list(order)


def test_bad_guides_are_clear_errors():
    with pytest.raises(RigError, match="view ray"):
        SketchGuide(np.zeros((2, 3)), [[0, 1]], np.zeros((1, 3)))
    with pytest.raises(RigError, match="outside"):
        _guide(np.zeros((2, 3)), [[0, 5]])
    with pytest.raises(RigError, match="positive"):
        _guide(np.zeros((1, 3)), np.zeros((0, 2), int), sigma_uv=0.0)


@pytest.mark.exact
def test_guided_decoding_draws_the_sketch_with_an_untrained_backbone():
    """A random backbone under the guide returns the drawn tree: same joints (to a bin), same bones."""
    sk = _tree()
    gen = tiny_generator("prefix")
    lat = gen.backbone.encode_shape(torch.randn(1, 128, 6, generator=torch.Generator().manual_seed(0)))
    drawn = {tuple(sorted(b)) for b in sk.bones.tolist()}
    outs = []
    for seed in (0, 0, 1):
        guide = _guide(sk.joints, sk.bones, sigma_uv=0.7, sigma_depth=2.0)
        out = gen.generate(lat, None, greedy=seed == 1, seed=seed, guide=guide)
        d = np.linalg.norm(out.joints[:, None] - sk.joints[None], axis=-1)
        match = d.argmin(1)
        assert out.num_joints == sk.num_joints and sorted(match.tolist()) == list(range(sk.num_joints))
        assert d.min(1).max() < 8 * 2 / NUM_BINS  # within 4 σ along the ray, sampling included
        assert {tuple(sorted((match[a], match[b]))) for a, b in out.bones.tolist()} == drawn
        outs.append(out)
    np.testing.assert_array_equal(outs[0].joints, outs[1].joints)  # same seed, same skeleton
    unguided = gen.generate(lat, None, max_joints=sk.num_joints + 3)
    assert unguided.num_joints != sk.num_joints or not np.allclose(unguided.joints, outs[2].joints, atol=0.02)


def test_rigger_decodes_under_the_guide_when_the_config_asks():
    from viprig.bench.skeleton import backbone_with_guidance
    from viprig.metrics import skeleton_cd
    from viprig.models.visual_encoder import VisualEncoder, VisualEncoderConfig
    from viprig.pipeline import PipelineConfig, Rigger
    from viprig.prompts import skeleton_prompt
    from viprig.view import View

    mesh, sk = cross()
    view = View.canonical("front")
    prompt = skeleton_prompt(mesh, sk, view)
    vis = VisualEncoder(VisualEncoderConfig(hidden_size=MEDIA_DIM, num_layers=1, heads=2)).eval()
    gen = tiny_generator("full")
    for model in (gen, backbone_with_guidance(gen)):
        out = Rigger(skeleton_model=model, visual_encoder=vis).generate_skeleton(mesh, prompt, view)
        assert out.num_joints == sk.num_joints and skeleton_cd(out, sk)["j2j"] < 2.0
    off = Rigger(skeleton_model=gen, visual_encoder=vis, config=PipelineConfig(sketch_guidance=False))
    unguided = off.generate_skeleton(mesh, prompt, view, max_joints=sk.num_joints + 3)
    assert unguided.num_joints != sk.num_joints or skeleton_cd(unguided, sk)["j2j"] >= 2.0
    guided = off.generate_skeleton(mesh, prompt, view, guidance=True)  # the call's choice wins over the config's
    assert guided.num_joints == sk.num_joints and skeleton_cd(guided, sk)["j2j"] < 2.0


def test_the_end_waits_for_every_drawn_joint():
    """EOS is all but forbidden while a drawn joint is left and reachable, up to twice the drawn count."""
    from viprig.models.sketch_guidance import STOP_BLOCKED

    p = dequantize(np.array([[100, 100, 128], [100, 160, 128]]))
    g = _guide(p, [[0, 1]], eps=1e-5)
    g.step(BOS)
    for b in (100, 100, 128):  # the first drawn joint
        g.log_potential()
        g.step(b)
    assert g.log_potential()[EOS] == STOP_BLOCKED
    for _ in range(3):  # three joints the drawing does not explain, far from the second one
        g.log_potential()
        g.step(BRANCH)
        for b in (100, 100, 128):  # hang them from the first joint
            g.log_potential()
            g.step(b)
        for b in (20, 20, 20):
            g.log_potential()
            g.step(b)
    assert len(g.joints) == 4 and not g.claimed[1]
    assert g.log_potential()[EOS] == pytest.approx(np.log(1e-5))  # 2 × drawn reached: the decoder may stop


def test_a_completing_guide_steps_aside_once_the_drawing_is_placed():
    """``complete``: the same potentials while drawn joints are left, none at all (the decoder's choice) after."""
    p = dequantize(np.array([[100, 100, 128], [100, 160, 128]]))
    plain, completing = _guide(p, [[0, 1]]), _guide(p, [[0, 1]], complete=True)
    for g in (plain, completing):
        g.step(BOS)
    for b in (100, 100, 128, 100, 160, 128):  # both drawn joints, chained
        np.testing.assert_array_equal(plain.log_potential(), completing.log_potential())
        plain.step(b)
        completing.step(b)
    assert plain.claimed.all() and completing.claimed.all()
    after = plain.log_potential()
    assert after[EOS] == 0.0 and after[:NUM_BINS].max() == pytest.approx(np.log(1e-5 / NUM_BINS))
    np.testing.assert_array_equal(completing.log_potential(), 0.0)  # an undrawn joint costs nothing now
    for b in (100, 200, 128):  # a joint the drawing leaves out, chained on
        completing.step(b)
        np.testing.assert_array_equal(completing.log_potential(), 0.0)
    completing.step(BRANCH)  # a BRANCH parent still resolves onto a decoded joint, as the tokenizer does
    lp = completing.log_potential()
    assert int(np.argmax(lp[:NUM_BINS])) == 100 and lp[:NUM_BINS].min() < -10
    assert len(completing.joints) == 3 and completing.owner == [0, 1, None]


@pytest.mark.exact
def test_backbone_with_guidance_is_the_bare_backbone_under_the_guide():
    """The bench's "nothing learned" row: with a prompt it decodes token for token as the backbone alone."""
    from viprig.bench.skeleton import backbone_with_guidance
    from viprig.sketch import sketch_guide
    from viprig.view import View

    mesh, sk = cross()
    view = View.canonical("front")
    gen = tiny_generator("full")
    bare = backbone_with_guidance(gen)
    lat = torch.randn(1, gen.config.backbone.shape.num_latents, gen.config.backbone.shape.dim)
    z = torch.randn(1, 9, MEDIA_DIM)  # any prompt tokens: the fresh gates are shut

    def guide():
        from viprig.prompts import skeleton_prompt

        return sketch_guide(mesh, skeleton_prompt(mesh, sk, view), view)

    with torch.inference_mode():
        assert bare.generate_tokens(lat, z, max_joints=12) == gen.generate_tokens(lat, None, max_joints=12)
        assert bare.generate_tokens(lat, z, guide=guide()) == gen.generate_tokens(lat, None, guide=guide())
    assert all(
        torch.equal(a, b) for a, b in zip(bare.backbone.state_dict().values(), gen.backbone.state_dict().values())
    )
