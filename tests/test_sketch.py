"""Sketch parsing and lifting: a drawn skeleton comes back as the same tree inside the mesh."""

import _toy
import numpy as np
import pytest
from PIL import Image

from viprig import RigError, Skeleton
from viprig.metrics import skeleton_cd
from viprig.prompts.skeletal import JOINT_COLOR, skeleton_prompt
from viprig.sketch import lift_sketch, parse_sketch, sketch_skeleton, unproject
from viprig.view import View


@pytest.fixture(scope="module")
def cross():
    return _toy.cross()


def _edge_set(skel: Skeleton) -> set:
    return {tuple(sorted(b)) for b in skel.bones.tolist()}


def test_unproject_inverts_project():
    pts = np.random.default_rng(0).uniform(-0.8, 0.8, (20, 3))
    for view in [View.canonical("front"), View.canonical("front_left", projection="perspective")]:
        uv, depth, _ = view.project(pts)
        np.testing.assert_allclose(unproject(view, uv, depth), pts, atol=1e-4)


def test_parse_and_lift_recover_the_drawn_tree(cross):
    mesh, skel = cross
    view = View.canonical("front")
    uv, edges = parse_sketch(skeleton_prompt(mesh, skel, view))
    assert len(uv) == skel.num_joints and len(edges) == skel.num_joints - 1
    lifted = lift_sketch(mesh, view, uv, edges)
    # match lifted joints to the drawn ones and compare the bone sets
    d = np.linalg.norm(lifted.joints[:, None] - skel.joints[None], axis=-1)
    match = d.argmin(1)
    assert sorted(match.tolist()) == list(range(skel.num_joints))
    assert {tuple(sorted((match[a], match[b]))) for a, b in lifted.bones.tolist()} == _edge_set(skel)
    assert d.min(1).max() < 0.05  # joints land inside the limbs, at the medial depth
    assert skeleton_cd(lifted, skel)["j2j"] < 1.0


def test_sketch_skeleton_reads_a_larger_canvas(cross):
    mesh, skel = cross
    view = View.canonical("front")
    big = skeleton_prompt(mesh, skel, View.canonical("front", size=448))
    lifted = sketch_skeleton(mesh, big, view)
    assert lifted.num_joints == skel.num_joints


def test_empty_sketch_is_a_clear_error(cross):
    with pytest.raises(RigError, match="No joints found"):
        parse_sketch(Image.new("RGB", (224, 224), "white"))


def _dots(centres, radius: float, size: int = 224) -> Image.Image:
    """Red dots on white, drawn as exact discs."""
    yy, xx = np.mgrid[0:size, 0:size] + 0.5
    ink = np.zeros((size, size), bool)
    for u, v in centres:
        ink |= (xx - u) ** 2 + (yy - v) ** 2 <= radius**2
    img = np.full((size, size, 3), 255, np.uint8)
    img[ink] = JOINT_COLOR
    return Image.fromarray(img)


def test_dots_drawn_into_each_other_read_as_several():
    singles = [(30, 30), (190, 30), (30, 190), (190, 190)]
    chain = [(80, 110), (85, 110), (90, 110), (95, 110)]  # 5 px apart, radius 3: one elongated blob
    uv, edges = parse_sketch(_dots(singles + chain, 3.0))
    assert len(uv) == len(singles) + len(chain) and len(edges) == len(uv) - 1
    along = np.sort(uv[(uv[:, 1] > 100) & (uv[:, 1] < 120)][:, 0])
    assert len(along) == len(chain)
    np.testing.assert_allclose(along, [c[0] + 0.5 for c in chain], atol=1.5)  # +0.5: pixel centres
    np.testing.assert_allclose(uv[(uv[:, 1] > 100) & (uv[:, 1] < 120)][:, 1], 110.5, atol=1.0)


def test_a_big_round_dot_stays_one_joint():
    uv, _ = parse_sketch(_dots([(30, 30), (190, 30), (30, 190), (110, 110)], 3.0).copy())
    assert len(uv) == 4
    big = np.asarray(_dots([(30, 30), (190, 30), (30, 190)], 3.0)).copy()
    big[np.asarray(_dots([(110, 110)], 9.0))[..., 1] == 0] = JOINT_COLOR  # a disc 9× a dot's area
    uv, _ = parse_sketch(Image.fromarray(big))
    assert len(uv) == 4
