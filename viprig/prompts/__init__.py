"""Visual prompts: skeletal sketches and rigidity maps, made from rigs and read from drawings (DESIGN §4)."""

from .drawing import lift_rigidity, read_rigidity_drawing, read_skeleton_drawing, rigidity_strokes
from .parsed import RigidityPaint, SkeletonSketch
from .rigidity import (
    DEFAULT_THRESHOLDS,
    RIGIDITY_COLORS,
    RIGIDITY_NAMES,
    RigidityPerturbation,
    rigidity_entropy,
    rigidity_levels,
    rigidity_prompt,
)
from .skeletal import BONE_COLOR, JOINT_COLOR, SKELETON_PALETTE, Perturbation, skeleton_prompt, strokes_from_skeleton

__all__ = [
    "BONE_COLOR",
    "DEFAULT_THRESHOLDS",
    "JOINT_COLOR",
    "RIGIDITY_COLORS",
    "RIGIDITY_NAMES",
    "SKELETON_PALETTE",
    "Perturbation",
    "RigidityPaint",
    "RigidityPerturbation",
    "SkeletonSketch",
    "lift_rigidity",
    "read_rigidity_drawing",
    "read_skeleton_drawing",
    "rigidity_entropy",
    "rigidity_levels",
    "rigidity_prompt",
    "rigidity_strokes",
    "skeleton_prompt",
    "strokes_from_skeleton",
]
