"""Cameras for prompts: `View` (orthographic or perspective look-at) and projection with visibility.

Coordinate conventions (shared by rendering, prompts and drawing readers):

- The mesh frame is Y-up, the model's [-1, 1] cube. A character faces +Z, so the **front** view sits on
  +Z and looks along -Z; **right** sits on +X (the viewer's right when standing in front), **left** on -X,
  **back** on -Z, the 3/4 views halfway between (e.g. ``front_right`` at +X+Z), **top** on +Y looking
  down with image-up = -Z (the character's front at the bottom of the image).
- Image coordinates are pixels: ``u`` to the right, ``v`` downwards, pixel ``(row r, col c)`` covers
  ``[c, c+1) x [r, r+1)``, so ``floor(uv)`` indexes the pixel and pixel centres are at ``+0.5``.
- Depth is the distance from the camera along the viewing axis (not along the ray), in mesh units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np

from .errors import RigError

_S = 1.0 / math.sqrt(2.0)
# name -> (direction from the target towards the camera, image-up vector)
_CANONICAL: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    "front": ((0.0, 0.0, 1.0), (0.0, 1.0, 0.0)),
    "back": ((0.0, 0.0, -1.0), (0.0, 1.0, 0.0)),
    "left": ((-1.0, 0.0, 0.0), (0.0, 1.0, 0.0)),
    "right": ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0)),
    "front_left": ((-_S, 0.0, _S), (0.0, 1.0, 0.0)),
    "front_right": ((_S, 0.0, _S), (0.0, 1.0, 0.0)),
    "back_left": ((-_S, 0.0, -_S), (0.0, 1.0, 0.0)),
    "back_right": ((_S, 0.0, -_S), (0.0, 1.0, 0.0)),
    "top": ((0.0, 1.0, 0.0), (0.0, 0.0, -1.0)),
}
ORTHO_DISTANCE = 5.0  # camera distance for orthographic views: outside the [-1, 1] cube from any target inside it
ZNEAR, ZFAR = 0.05, 20.0


@dataclass(frozen=True)
class View:
    """A square camera looking at ``target`` from ``direction``.

    Args:
        direction: vector from the target towards the camera (normalized on construction).
        up: approximate image-up vector (made orthogonal to ``direction``).
        target: the point at the image centre.
        extent: half-width of the visible square at the target, in mesh units (orthographic ``xmag``;
            for perspective the camera distance is ``extent / tan(fov/2)``).
        size: image width = height in pixels.
        projection: ``"orthographic"`` (default) or ``"perspective"``.
        fov_deg: vertical field of view of a perspective camera.
        name: a label (the canonical name, or ``"custom"``).
    """

    direction: tuple[float, float, float] = (0.0, 0.0, 1.0)
    up: tuple[float, float, float] = (0.0, 1.0, 0.0)
    target: tuple[float, float, float] = (0.0, 0.0, 0.0)
    extent: float = 1.1
    size: int = 224
    projection: str = "orthographic"
    fov_deg: float = 40.0
    name: str = "custom"

    CANONICAL = tuple(_CANONICAL)  # class attribute (not a field): the candidate names

    def __post_init__(self) -> None:
        d = np.asarray(self.direction, np.float64)
        u = np.asarray(self.up, np.float64)
        if d.shape != (3,) or u.shape != (3,) or np.asarray(self.target).shape != (3,):
            raise RigError("View direction, up and target must be 3-vectors.")
        if not (np.isfinite(d).all() and np.isfinite(u).all()) or np.linalg.norm(d) < 1e-9:
            raise RigError("View direction must be a finite, non-zero vector.")
        d = d / np.linalg.norm(d)
        if np.linalg.norm(np.cross(u, d)) < 1e-6:
            raise RigError("View up vector must not be parallel to the viewing direction.")
        if self.projection not in ("orthographic", "perspective"):
            raise RigError(f"View projection must be 'orthographic' or 'perspective'; got {self.projection!r}.")
        if not (int(self.size) >= 8 and float(self.extent) > 0 and 1.0 < float(self.fov_deg) < 170.0):
            raise RigError("View needs size >= 8 px, extent > 0 and 1 < fov_deg < 170.")
        object.__setattr__(self, "direction", tuple(float(x) for x in d))
        object.__setattr__(self, "up", tuple(float(x) for x in u))
        object.__setattr__(self, "target", tuple(float(x) for x in self.target))
        object.__setattr__(self, "size", int(self.size))
        object.__setattr__(self, "extent", float(self.extent))

    # ----------------------------------------------------------------- construction
    @classmethod
    def canonical(cls, name: str, size: int = 224, projection: str = "orthographic", **kw) -> View:
        """One of `View.CANONICAL` (see the module docstring for the directions).

        Raises:
            RigError: for an unknown name.
        """
        if name not in _CANONICAL:
            raise RigError(f"Unknown view {name!r}; choose one of: {', '.join(_CANONICAL)}.")
        d, u = _CANONICAL[name]
        return cls(direction=d, up=u, size=size, projection=projection, name=name, **kw)

    @classmethod
    def look_at(cls, direction, up=(0.0, 1.0, 0.0), **kw) -> View:
        """A view from an arbitrary direction (the camera sits at ``target + distance * direction``)."""
        return cls(direction=tuple(direction), up=tuple(up), **kw)

    def fitted(self, points: np.ndarray, margin: float = 0.06) -> View:
        """The same direction, re-centred and zoomed so that ``points`` fill the image up to ``margin``.

        Args:
            points: (N, 3) points that must stay inside the image (mesh vertices, joints).
            margin: free border as a fraction of the half-width.
        """
        p = np.asarray(points, np.float64).reshape(-1, 3)
        view = self
        for _ in range(3 if self.projection == "perspective" else 1):  # perspective: fixed-point iteration
            R = view.rotation
            c = (p - np.asarray(view.target)) @ R.T  # camera-aligned offsets from the target
            if view.projection == "orthographic":
                lo, hi = c[:, :2].min(0), c[:, :2].max(0)
                mid = (lo + hi) / 2
                half = float((hi - lo).max()) / 2
            else:
                uv, _ = view.project_pixels(p)
                ndc = uv / view.size * 2 - 1
                lo, hi = ndc.min(0), ndc.max(0)
                mid = (lo + hi) / 2 * view.extent * np.array([1.0, -1.0])
                half = float((hi - lo).max()) / 2 * view.extent
            target = np.asarray(view.target) + R[0] * mid[0] + R[1] * mid[1]
            view = replace(view, target=tuple(target), extent=max(half * (1 + margin), 1e-3))
        return view

    # ----------------------------------------------------------------- camera geometry
    @cached_property  # a frozen instance never changes; read-only so no caller can alter the cached value
    def rotation(self) -> np.ndarray:
        """(3, 3) rows = camera x (image right), y (image up), z (towards the camera) in mesh coordinates."""
        z = np.asarray(self.direction)
        x = np.cross(np.asarray(self.up), z)
        x /= np.linalg.norm(x)
        R = np.stack([x, np.cross(z, x), z])
        R.setflags(write=False)
        return R

    @property
    def distance(self) -> float:
        """Camera distance from the target."""
        if self.projection == "orthographic":
            return ORTHO_DISTANCE + float(np.linalg.norm(self.target))
        return self.extent / math.tan(math.radians(self.fov_deg) / 2)

    @property
    def eye(self) -> np.ndarray:
        return np.asarray(self.target) + self.distance * np.asarray(self.direction)

    @property
    def pose(self) -> np.ndarray:
        """(4, 4) camera-to-world matrix (OpenGL convention: the camera looks along its local -Z)."""
        T = np.eye(4)
        T[:3, :3] = self.rotation.T
        T[:3, 3] = self.eye
        return T

    def project_pixels(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates ``uv`` (N, 2) and view depths (N,) of mesh-frame points (N, 3), no visibility test."""
        c = (np.asarray(points, np.float64).reshape(-1, 3) - self.eye) @ self.rotation.T
        depth = -c[:, 2]
        if self.projection == "orthographic":
            x, y = c[:, 0] / self.extent, c[:, 1] / self.extent
        else:
            t = math.tan(math.radians(self.fov_deg) / 2)
            safe = np.where(depth > 1e-9, depth, 1e-9)
            x, y = c[:, 0] / (safe * t), c[:, 1] / (safe * t)
        uv = np.stack([(x + 1) / 2 * self.size, (1 - y) / 2 * self.size], axis=1)
        return uv, depth

    def project(
        self, points: np.ndarray, depth_map=None, *, back_depth: np.ndarray | None = None, tolerance: float = 0.03
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Project mesh-frame points to pixels and test their visibility.

        Visibility rules (``tol = tolerance * depth range of the front surface``):

        - ``depth_map`` None: visible = inside the image and in front of the camera (no occlusion).
        - ``depth_map`` an (H, W) front-surface depth (inf on background): **surface points** are visible
          when ``depth <= front + tol`` at their pixel.
        - ``back_depth`` given too (or ``depth_map`` a `RenderBuffers`): **interior points** such as joints
          are visible when they lie in front of, or inside, the *first solid interval* along their pixel's
          ray, i.e. ``depth <= back + tol`` where ``back`` is the first back-facing surface (rendered with
          reversed culling). A joint inside a front limb passes; one inside a limb hidden behind it
          does not. Points over background pixels are visible.

        Args:
            points: (N, 3) mesh-frame points.
            depth_map: None, an (H, W) depth image at this view's size, or a `viprig.render.RenderBuffers`.
            back_depth: (H, W) first back-surface depth for the interior rule.
            tolerance: fraction of the front surface's depth range allowed as slack.

        Returns:
            ``uv`` (N, 2) float pixel coordinates, ``depth`` (N,), ``visible`` (N,) bool.
        """
        uv, depth = self.project_pixels(points)
        S = self.size
        visible = (depth > ZNEAR) & (uv >= 0).all(1) & (uv < S).all(1) & np.isfinite(uv).all(1)
        if depth_map is not None and hasattr(depth_map, "back_depth"):  # RenderBuffers
            depth_map, back_depth = depth_map.depth, depth_map.back_depth
        if depth_map is None:
            return uv, depth, visible
        front = np.asarray(depth_map, np.float64)
        if front.shape != (S, S):
            raise RigError(f"Depth map shape {front.shape} does not match the view size {S}x{S}.")
        fg = np.isfinite(front)
        rng = float(front[fg].max() - front[fg].min()) if fg.any() else 1.0
        tol = tolerance * max(rng, 1e-3)
        ij = np.clip(np.floor(uv).astype(np.int64), 0, S - 1)
        f = front[ij[:, 1], ij[:, 0]]
        if back_depth is None:
            limit = f
        else:
            b = np.asarray(back_depth, np.float64)[ij[:, 1], ij[:, 0]]
            # An open sheet has no back face behind it; an inside view can put a back face first: use the larger.
            limit = np.where(np.isfinite(f), np.fmax(b, f), np.inf)
        return uv, depth, visible & (depth <= limit + tol)
