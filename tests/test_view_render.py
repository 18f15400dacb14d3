"""Views, projection and rendering: the projection agrees with pyrender, depth tests hide what they should."""

import threading

import numpy as np
import pytest
import trimesh

from viprig.errors import RigError
from viprig.prompts.gallery import biped, capsule_character, snake
from viprig.render import render, render_buffers, render_many
from viprig.view import View
from viprig.view_select import select_view


@pytest.fixture(scope="module")
def ball():
    m = trimesh.creation.icosphere(3, radius=0.6)
    m.apply_translation([0.15, -0.1, 0.05])
    return m


def test_canonical_names_and_frame():
    assert len(View.CANONICAL) == 9 and "front_left" in View.CANONICAL and "top" in View.CANONICAL
    front = View.canonical("front")
    assert front.direction == (0.0, 0.0, 1.0) and front.size == 224
    uv, depth, vis = front.project(np.array([[0.0, 0, 0], [0.5, 0, 0], [0, 0.5, 0], [0, 0, 0.5]]))
    assert np.allclose(uv[0], [112, 112])
    assert uv[1, 0] > 112 and uv[2, 1] < 112  # +X to the right, +Y up
    assert depth[3] < depth[0] and vis.all()  # +Z is towards the front camera
    with pytest.raises(RigError, match="Unknown view"):
        View.canonical("diagonal")
    with pytest.raises(RigError):
        View(direction=(0, 1, 0), up=(0, 1, 0))


@pytest.mark.parametrize("projection", ["orthographic", "perspective"])
@pytest.mark.parametrize("name", ["front", "front_right", "top"])
def test_projection_agrees_with_renderer(ball, name, projection):
    view = View.canonical(name, projection=projection)
    buf = render_buffers(ball, view)
    sil = (buf.color.astype(int).sum(-1) < 3 * 250).astype(bool)  # pyrender's foreground
    uv, _, _ = view.project(ball.vertices)
    rows, cols = np.nonzero(sil)
    # Silhouette extremes of the projected vertices land on pyrender's extreme pixels within 1 px.
    assert abs(uv[:, 0].min() - cols.min()) <= 1 and abs(uv[:, 0].max() - (cols.max() + 1)) <= 1
    assert abs(uv[:, 1].min() - rows.min()) <= 1 and abs(uv[:, 1].max() - (rows.max() + 1)) <= 1
    assert (sil & buf.mask).sum() / (sil | buf.mask).sum() > 0.97
    # Every face-id pixel's centre lies in the projected triangle of its face (ids index mesh.faces).
    rows, cols = np.nonzero(buf.mask)
    tri = uv[ball.faces[buf.face_id[rows, cols]]]
    p = np.stack([cols + 0.5, rows + 0.5], 1)
    e, q = [tri[:, (k + 1) % 3] - tri[:, k] for k in range(3)], [p - tri[:, k] for k in range(3)]
    cross = [e[k][:, 0] * q[k][:, 1] - e[k][:, 1] * q[k][:, 0] for k in range(3)]
    cross = np.stack(cross, 1)
    assert ((cross >= -1e-6).all(1) | (cross <= 1e-6).all(1)).all()


def test_depth_buffers_of_a_sphere():
    m = trimesh.creation.icosphere(4, radius=0.5)
    view = View.canonical("front")
    buf = render_buffers(m, view, color=False)
    assert buf.color is None
    c = view.size // 2
    assert buf.depth[c, c] == pytest.approx(view.distance - 0.5, abs=0.01)
    assert buf.back_depth[c, c] == pytest.approx(view.distance + 0.5, abs=0.01)
    assert np.isinf(buf.depth[0, 0]) and np.isinf(buf.back_depth[0, 0]) and buf.face_id[0, 0] == -1
    assert buf.depth.dtype == np.float32 and buf.face_id.dtype == np.int32


def _two_limbs():
    # Two parallel vertical limbs, one in front (z = +0.4) of the other (z = -0.4), joined at the top.
    joints = [(0, 0.8, 0), (0, 0.8, 0.4), (0, -0.8, 0.4), (0, 0.8, -0.4), (0, -0.8, -0.4)]
    return capsule_character(joints, [-1, 0, 1, 0, 3], [0, 0.05, 0.15, 0.05, 0.15], max_edge=0.2)


def test_interior_joint_visibility():
    mesh, skel, _ = _two_limbs()
    front = View.canonical("front")
    buf = render_buffers(mesh, front, color=False)
    mid_front = (skel.joints[1] + skel.joints[2]) / 2  # inside the front limb
    mid_back = (skel.joints[3] + skel.joints[4]) / 2  # inside the hidden limb, straight behind it
    ahead = mid_front + np.array([0, 0, 0.5], np.float32)  # in front of everything
    pts = np.stack([mid_front, mid_back, ahead])
    _, _, vis = front.project(pts, buf)
    assert vis.tolist() == [True, False, True]
    _, _, vis_naive = front.project(pts, buf.depth)  # a surface depth test hides even the front joint
    assert not vis_naive[0]
    side = View.canonical("right")
    _, _, vis_side = side.project(pts, render_buffers(mesh, side, color=False))
    assert vis_side[:2].all()


def test_surface_points_visibility(ball):
    view = View.canonical("front")
    buf = render_buffers(ball, view, color=False)
    c = ball.vertices.mean(0)
    pts = np.array([c + [0, 0, 0.6], c - [0, 0, 0.6]])
    _, _, vis = view.project(pts, buf.depth)
    assert vis.tolist() == [True, False]


def test_fitted_view_keeps_points_inside(ball):
    view = View.canonical("front_left", projection="perspective").fitted(ball.vertices)
    uv, _, vis = view.project(ball.vertices)
    assert vis.all() and uv.min() > 0 and uv.max() < view.size
    assert uv.max() - uv.min() > 0.8 * view.size  # it zoomed in


def test_select_view_snake_and_biped():
    mesh, skel, _ = snake(max_edge=0.15)
    view, scores = select_view(mesh, skel)
    assert view.name in ("left", "right"), scores
    assert select_view(mesh)[0].name not in ("front", "back")  # mesh only: never the end-on view
    mesh, skel, _ = biped(max_edge=0.15)
    view, scores = select_view(mesh, skel)
    assert view.name == "front", scores
    assert set(scores) == set(View.CANONICAL) and "score" in scores["front"]


def test_render_is_rgb_and_thread_safe(ball):
    view = View.canonical("front", size=96)
    ref = np.asarray(render(ball, view))
    assert ref.shape == (96, 96, 3) and ref[0, 0].tolist() == [255, 255, 255] and ref[48, 48].max() < 250
    out, errors = [None] * 4, []

    def work(i):
        try:
            out[i] = np.asarray(render(ball, view))
        except Exception as exc:  # pragma: no cover - reported below
            errors.append(exc)

    threads = [threading.Thread(target=work, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    for img in out:
        assert np.abs(img.astype(int) - ref).max() <= 2
    many = render_many(ball, [view, View.canonical("back", size=96)])
    assert np.abs(many[0].astype(int) - ref).max() <= 2 and len(many) == 2


def test_render_rejects_non_meshes():
    with pytest.raises(RigError):
        render_buffers(object(), View())
