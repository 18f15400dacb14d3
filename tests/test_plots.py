"""viprig.plots: figures carry the mesh, skeleton, weights and rigidity colours they are asked for."""

import numpy as np
import plotly.graph_objects as go
import pytest
import trimesh
from _toy import toy_mesh, toy_rig

from viprig import RigError, plots
from viprig.prompts.rigidity import RIGID, RIGIDITY_COLORS


def _traces(fig: go.Figure, kind: str) -> list:
    return [t for t in fig.data if t.type == kind]


def test_skeleton_figure_draws_every_bone_and_joint():
    rig = toy_rig()
    fig = plots.skeleton_figure(rig.mesh, rig.skeleton, title="t")
    (mesh,) = _traces(fig, "mesh3d")
    assert len(mesh.x) == len(rig.mesh.vertices) and len(mesh.i) == len(rig.mesh.faces)
    bones, joints = _traces(fig, "scatter3d")
    # One polyline, each bone two points and a None break.
    assert len(bones.x) == 3 * (rig.skeleton.num_joints - 1)
    assert list(joints.text) == rig.skeleton.names
    assert fig.layout.scene.aspectmode == "data"


def test_skeleton_figure_without_skeleton_is_just_the_mesh():
    fig = plots.skeleton_figure(toy_mesh())
    assert [t.type for t in fig.data] == ["mesh3d"]
    assert fig.data[0].opacity == 1.0


def test_weights_figure_shows_the_chosen_column():
    rig = toy_rig()
    fig = plots.weights_figure(rig.mesh, rig.weights, 1, rig.skeleton)
    (mesh,) = _traces(fig, "mesh3d")
    np.testing.assert_allclose(mesh.intensity, rig.weights[:, 1])
    assert (mesh.cmin, mesh.cmax) == (0.0, 1.0)
    assert "mid" in fig.layout.title.text


def test_weights_figure_rejects_bad_input():
    rig = toy_rig()
    with pytest.raises(RigError, match="Joint 7"):
        plots.weights_figure(rig.mesh, rig.weights, 7)
    with pytest.raises(RigError, match="do not match"):
        plots.weights_figure(rig.mesh, rig.weights[:-1], 0)


def test_rigidity_figure_colours_one_hot_weights_rigid():
    rig = toy_rig()
    one_hot = np.eye(3, dtype=np.float32)[rig.weights.argmax(1)]
    fig = plots.rigidity_figure(rig.mesh, one_hot, rig.skeleton)
    (mesh,) = _traces(fig, "mesh3d")
    red = "#{:02x}{:02x}{:02x}".format(*RIGIDITY_COLORS[RIGID])
    assert set(mesh.vertexcolor) == {red}
    legend = [t.name for t in _traces(fig, "scatter3d")]
    assert {"rigid", "transitional", "flexible"} <= set(legend)


def test_rigidity_figure_marks_the_blend_zone_flexible():
    rig = toy_rig()
    mesh = _traces(plots.rigidity_figure(rig.mesh, rig.weights), "mesh3d")[0]
    assert len(set(mesh.vertexcolor)) >= 2  # one-joint ends and the blended middle differ


def test_camera_follows_the_view_direction():
    fig = plots.skeleton_figure(toy_mesh(), direction=(1.0, 0.0, 0.0))
    eye = fig.layout.scene.camera.eye
    assert eye.x > 1.5 and abs(eye.y) < 1e-6 and abs(eye.z) < 1e-6
    top = plots.skeleton_figure(toy_mesh(), direction=(0.0, 1.0, 0.0)).layout.scene.camera
    assert top.up.z == -1  # looking down, image-up is -z as in View "top"


def test_large_meshes_are_thinned_for_the_browser():
    big = trimesh.creation.icosphere(subdivisions=6)  # 81,920 faces
    fig = plots.skeleton_figure(big)
    assert len(fig.data[0].i) <= plots.MAX_PLOT_FACES
    assert len(fig.data[0].x) == len(big.vertices)  # vertices stay, so weights still line up
