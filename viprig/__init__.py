"""ViP-Rig: visual-prompted controllable rigging (skeleton generation + skinning prediction).

import viprig
rigger = viprig.load()
mesh = viprig.load_mesh("character.glb")
view = rigger.select_view(mesh)
skel = rigger.generate_skeleton(mesh, prompt=viprig.skeleton_prompt(mesh, skeleton, view), view=view)
w = rigger.predict_skinning(mesh, skel, prompt=viprig.rigidity_prompt(mesh, weights, view), view=view)
viprig.Rig(mesh=mesh, skeleton=skel, weights=w).export_glb("out.glb")
"""

from . import metrics, tokenizer
from .errors import RigError
from .mesh import Normalization, load_mesh
from .pipeline import PipelineConfig, Rigger, load
from .prompts import (
    Perturbation,
    RigidityPaint,
    RigidityPerturbation,
    SkeletonSketch,
    rigidity_levels,
    rigidity_prompt,
    skeleton_prompt,
)
from .prompts.drawing import lift_rigidity, read_rigidity_drawing, read_skeleton_drawing
from .render import RenderBuffers, render, render_buffers
from .rig import Rig
from .rig_io import load_rig
from .skeleton import Skeleton
from .tokenizer import SkeletonTokenizer
from .view import View
from .view_select import select_view

__all__ = [
    "Normalization",
    "Perturbation",
    "PipelineConfig",
    "RenderBuffers",
    "Rig",
    "RigError",
    "Rigger",
    "RigidityPaint",
    "RigidityPerturbation",
    "Skeleton",
    "SkeletonSketch",
    "SkeletonTokenizer",
    "View",
    "lift_rigidity",
    "load",
    "load_mesh",
    "load_rig",
    "metrics",
    "read_rigidity_drawing",
    "read_skeleton_drawing",
    "render",
    "render_buffers",
    "rigidity_levels",
    "rigidity_prompt",
    "select_view",
    "skeleton_prompt",
    "tokenizer",
]
