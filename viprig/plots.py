"""Plotly 3D figures of a rig: the mesh with its skeleton, one joint's weights, the rigidity field.

The app shows these beside the 2D drawing pads; notebooks and the docs use them too. Figures work in
the model frame of `viprig.load_mesh` (y up, [-1, 1] cube), so the camera looks down -z like the
"front" view of `viprig.View`.
"""

from __future__ import annotations

import numpy as np
import plotly.graph_objects as go
import trimesh

from .errors import RigError
from .skeleton import Skeleton

# Plotly ships every vertex and face as JSON to the browser; past this many faces a page gets
# sluggish, so larger meshes are shown with an evenly strided subset of their faces.
MAX_PLOT_FACES = 60_000
MESH_COLOR = "#b8c2cc"
BONE_COLOR = "#1a9c3c"
JOINT_COLOR = "#d62728"
ROOT_COLOR = "#ff9f1c"
# Zero weight stays the mesh's grey so the shape reads; influence runs through orange to dark red.
HEAT_SCALE = [[0.0, "#dfe3e8"], [0.25, "#f6c75b"], [0.6, "#ec6a2c"], [1.0, "#8f0d0d"]]


def skeleton_figure(
    mesh: trimesh.Trimesh, skeleton: Skeleton | None = None, *, title: str = "", direction=None
) -> go.Figure:
    """The mesh, translucent, with the skeleton's bones and joints on top.

    Args:
        mesh: the mesh in the model frame.
        skeleton: the joint tree in the same frame, or None to show the mesh alone.
        title: figure title.
        direction: where the camera starts, as a vector from the centre towards it (e.g. a
            `viprig.View`'s ``direction``, so the 3D view matches the drawing pad); default front.

    Returns:
        A plotly Figure.
    """
    traces: list = [_mesh_trace(mesh, color=MESH_COLOR, opacity=0.35 if skeleton is not None else 1.0)]
    if skeleton is not None:
        traces += _skeleton_traces(skeleton)
    return _layout(go.Figure(traces), title, direction)


def weights_figure(
    mesh: trimesh.Trimesh,
    weights: np.ndarray,
    joint: int,
    skeleton: Skeleton | None = None,
    *,
    title: str = "",
    direction=None,
) -> go.Figure:
    """One joint's skinning weights on the surface as a heat map (0 → dark, 1 → bright).

    Args:
        mesh: the mesh in the model frame.
        weights: (V, J) skinning weights.
        joint: index of the joint to show.
        skeleton: optional skeleton; the chosen joint is highlighted on it.
        title: figure title (defaults to the joint's name).
        direction: initial camera direction, as in `skeleton_figure`.

    Returns:
        A plotly Figure.

    Raises:
        RigError: when the weights do not match the mesh or the joint index is out of range.
    """
    w = _check(mesh, weights)
    if not 0 <= joint < w.shape[1]:
        raise RigError(f"Joint {joint} does not exist; the rig has joints 0 to {w.shape[1] - 1}.")
    trace = _mesh_trace(mesh, intensity=w[:, joint])
    trace.update(colorscale=HEAT_SCALE, cmin=0.0, cmax=1.0, colorbar=dict(title="weight", thickness=12, len=0.6))
    traces: list = [trace]
    if skeleton is not None:
        traces += _skeleton_traces(skeleton, opacity=0.8)
        p = skeleton.joints[joint]
        traces.append(
            go.Scatter3d(
                x=[p[0]], y=[p[1]], z=[p[2]], mode="markers", name=skeleton.names[joint],
                marker=dict(size=9, color="#00e5ff", line=dict(color="black", width=2)),
            )
        )  # fmt: skip
    name = skeleton.names[joint] if skeleton is not None else f"joint {joint}"
    return _layout(go.Figure(traces), title or f"weights of {name}", direction)


def rigidity_figure(
    mesh: trimesh.Trimesh,
    weights: np.ndarray,
    skeleton: Skeleton | None = None,
    *,
    title: str = "rigidity",
    direction=None,
) -> go.Figure:
    """The rigidity field of the weights: each vertex red (rigid), yellow (transitional) or blue (flexible).

    Levels are the normalized weight entropy cut in three (`viprig.prompts.rigidity.rigidity_levels`).

    Args:
        mesh: the mesh in the model frame.
        weights: (V, J) skinning weights.
        skeleton: optional skeleton drawn on top.
        title: figure title.
        direction: initial camera direction, as in `skeleton_figure`.

    Returns:
        A plotly Figure.
    """
    # The same entropy levels and colours as the rigidity prompt, so the 3D view and the 2D paint agree.
    from .prompts.rigidity import RIGIDITY_COLORS, RIGIDITY_NAMES, rigidity_levels

    levels = rigidity_levels(_check(mesh, weights))
    palette = {k: "#{:02x}{:02x}{:02x}".format(*c) for k, c in RIGIDITY_COLORS.items()}
    colors = np.array([palette[int(k)] for k in levels], dtype=object)
    traces: list = [_mesh_trace(mesh, vertexcolor=colors)]
    if skeleton is not None:
        traces += _skeleton_traces(skeleton, opacity=0.8)
    # Mesh3d has no per-colour legend, so three empty marker traces label the colours.
    for k, name in RIGIDITY_NAMES.items():
        traces.append(
            go.Scatter3d(x=[None], y=[None], z=[None], mode="markers", name=name, marker=dict(color=palette[k]))
        )
    return _layout(go.Figure(traces), title, direction)


def _check(mesh: trimesh.Trimesh, weights: np.ndarray) -> np.ndarray:
    w = np.asarray(weights, np.float32)
    if w.ndim != 2 or w.shape[0] != len(mesh.vertices):
        raise RigError(f"Weights of shape {w.shape} do not match a mesh of {len(mesh.vertices)} vertices.")
    return w


def _mesh_trace(mesh: trimesh.Trimesh, **style) -> go.Mesh3d:
    v = np.asarray(mesh.vertices, np.float32)
    f = np.asarray(mesh.faces, np.int64)
    if len(f) > MAX_PLOT_FACES:
        f = f[:: int(np.ceil(len(f) / MAX_PLOT_FACES))]
    # Rounding to 4 decimals (0.1 mm at 1 m scale) cuts the JSON sent to the browser by about half.
    v = np.round(v, 4)
    style.setdefault("color", MESH_COLOR if "intensity" not in style and "vertexcolor" not in style else None)
    return go.Mesh3d(
        x=v[:, 0], y=v[:, 1], z=v[:, 2], i=f[:, 0], j=f[:, 1], k=f[:, 2], name="mesh", hoverinfo="skip",
        flatshading=False, lighting=dict(ambient=0.55, diffuse=0.7, specular=0.15), **style,
    )  # fmt: skip


def _skeleton_traces(skeleton: Skeleton, *, opacity: float = 1.0) -> list:
    j = skeleton.joints
    xs, ys, zs = [], [], []
    for child, parent in enumerate(skeleton.parents):
        if parent >= 0:
            # None between segments breaks the polyline, so one trace draws every bone.
            for axis, out in zip(range(3), (xs, ys, zs)):
                out += [float(j[parent, axis]), float(j[child, axis]), None]
    root = skeleton.root
    colors = [ROOT_COLOR if i == root else JOINT_COLOR for i in range(len(j))]
    return [
        go.Scatter3d(
            x=xs, y=ys, z=zs, mode="lines", name="bones", hoverinfo="skip", opacity=opacity,
            line=dict(color=BONE_COLOR, width=6),
        ),
        go.Scatter3d(
            x=j[:, 0], y=j[:, 1], z=j[:, 2], mode="markers", name="joints", text=skeleton.names,
            hovertemplate="%{text}<extra></extra>", opacity=opacity, marker=dict(size=4, color=colors),
        ),
    ]  # fmt: skip


def _layout(fig: go.Figure, title: str, direction=None) -> go.Figure:
    axis = dict(visible=False)
    d = np.asarray(direction if direction is not None else (0.0, 0.2, 1.0), np.float64)
    # Plotly's eye is in units of the scene box; 2.6 keeps a long mesh in frame in a narrow panel.
    eye = 2.6 * d / max(float(np.linalg.norm(d)), 1e-9)
    up = (0, 0, -1) if abs(d[1]) > 0.99 else (0, 1, 0)  # looking straight down: image-up is -z, as View's top
    fig.update_layout(
        title=dict(text=title, x=0.5) if title else None,
        margin=dict(l=0, r=0, t=36 if title else 0, b=0),
        showlegend=True,
        legend=dict(orientation="h", x=0.0, y=0.0, bgcolor="rgba(255,255,255,0.6)"),
        scene=dict(
            aspectmode="data", xaxis=axis, yaxis=axis, zaxis=axis,
            # y is up in glTF and in the model frame (plotly's default is z-up).
            camera=dict(up=dict(zip("xyz", up)), eye=dict(zip("xyz", eye.tolist()))),
        ),
        uirevision="keep",  # keep the user's camera when the figure updates
    )  # fmt: skip
    return fig
