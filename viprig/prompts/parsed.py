"""Prompts parsed once, at the edge: `SkeletonSketch` and `RigidityPaint`.

Whoever receives a person's drawing (the app session, the command line, `viprig.Rigger`) reads it once
into one of these, with the view it was drawn in; the models, the sketch guide, the lift and level
matching then take what they need from it. Nothing below the edge parses a drawing again.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from PIL import Image

from ..view import View
from .drawing import _read_rigidity_levels, read_skeleton_drawing
from .rigidity import paint_levels


@dataclass(frozen=True, eq=False)
class SkeletonSketch:
    """A skeletal prompt as drawn in one view.

    Attributes:
        image: RGB at ``view.size``: the strokes in exact palette colours over the rendering (what `E_vis` reads).
        joints: (N, 2) float pixel centres of the drawn joint dots at ``view.size``.
        bones: (N - 1, 2) int joint-index pairs forming a spanning tree.
        view: the view it was drawn in.
    """

    image: Image.Image
    joints: np.ndarray
    bones: np.ndarray
    view: View

    @classmethod
    def read(cls, drawing, view: View, background=None) -> SkeletonSketch:
        """Read a drawing (stroke layer, composite, the app's editor dict, or a prompt image).

        Args:
            drawing: any form `viprig.prompts.read_skeleton_drawing` accepts, or a `SkeletonSketch` (returned).
            view: the view it was drawn in (the canvas may be larger: strokes are scaled to ``view.size``).
            background: the rendering it was drawn on, when the drawing is only strokes.

        Returns:
            The parsed sketch.

        Raises:
            RigError: nothing drawn, colours outside the palette, or no joint dot.
        """
        if isinstance(drawing, SkeletonSketch):
            return drawing
        from ..sketch import parse_sketch  # here, not at the top: viprig.sketch imports this package

        image = read_skeleton_drawing(drawing, background=background, size=view.size)
        joints, bones = parse_sketch(image)
        return cls(image=image, joints=joints, bones=bones, view=view)


@dataclass(frozen=True, eq=False)
class RigidityPaint:
    """A rigidity prompt as painted in one view.

    Attributes:
        image: RGB at ``view.size``, painted like `viprig.rigidity_prompt` (what `E_vis` reads).
        levels: (S, S) int8 level of each pixel: -1 unpainted, 0 rigid, 1 transitional, 2 flexible.
        view: the view it was painted in.
    """

    image: Image.Image
    levels: np.ndarray
    view: View

    @classmethod
    def read(cls, drawing, view: View, background=None, *, allow_empty: bool = False) -> RigidityPaint:
        """Read a painting (stroke layer, composite, the app's editor dict, or a prompt image).

        Args:
            drawing: any form `viprig.prompts.read_rigidity_drawing` accepts, or a `RigidityPaint` (returned).
            view: the view it was painted in.
            background: the rendering it was painted on, when the painting is only strokes.
            allow_empty: accept a painting with nothing painted (all levels -1).

        Returns:
            The parsed painting.

        Raises:
            RigError: nothing painted (unless allowed), or colours outside the palette.
        """
        if isinstance(drawing, RigidityPaint):
            return drawing
        levels, bg = _read_rigidity_levels(drawing, background, view.size, allow_empty=allow_empty)
        return cls(image=Image.fromarray(paint_levels(bg, levels)), levels=levels, view=view)
