"""`Rigger`: the two-stage pipeline behind `viprig.load()` — mesh + prompts in, skeleton + weights out.

This module joins the pieces (shape/visual encoders, the two stage models, views and prompts); the
models themselves live in `viprig.models` and do no I/O. Disk ↔ model is `viprig.hub`.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, fields
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import trimesh
from PIL import Image

if TYPE_CHECKING:  # torch loads only when a model runs, so `import viprig` stays light
    import torch

    from .models.skeleton_generator import SkeletonGenerator
    from .models.skinning_backbone import SkinningBackbone
    from .models.skinning_predictor import SkinningPredictor
    from .models.visual_encoder import VisualEncoder

from .bone_names import with_bone_names
from .errors import RigError
from .models.decode_options import DecodeOptions
from .models.level_match import LEVEL_BANDS
from .prompts.parsed import RigidityPaint, SkeletonSketch
from .prompts.positions import view_positions
from .rig import Rig, check_weights
from .skeleton import Skeleton
from .view import View

ASSETS = Path(__file__).resolve().parent.parent / "assets"
DEFAULT_CHECKPOINTS = ASSETS / "checkpoints"
PIPELINE_CONFIG = "pipeline.json"  # beside the model folders: how the Rigger uses them
SHAPE_SEED = 0  # surface samples for the shape encoder: fixed, so a mesh always gets the same latents
# Up to this many vertices the skinning prior is computed on a worker thread while the network runs (above it, alone
# first: the two peaks would add up; 164k vertices would need 1.1 GB instead of 0.9)
PRIOR_BESIDE_MAX_VERTICES = 50_000

Progress = Callable[[float, str], None]


def _no_progress(fraction: float, message: str) -> None:
    pass


@dataclass
class PipelineConfig:
    """How the `Rigger` uses its models: inference options, nothing that changes a weight.

    Saved as ``pipeline.json`` beside the model folders (`viprig.hub.save_config_file`); the defaults are the
    shipped settings.

    Attributes:
        sketch_guidance: with a drawing, decode under `viprig.models.sketch_guidance` by default (the drawn
            joints and bones as a product of experts with the logits; nothing learned).
        guide_sigma_uv: the guide's candidate spread across the view, in bins.
        guide_sigma_depth: its spread along the view ray, in bins.
        guide_eps: the mass it leaves to everything the drawing does not ask for.
        guide_completes: once every drawn joint is placed, the guide steps aside and the learned decoder decides
            whether to add joints the drawing leaves out or stop (`SketchGuide` ``complete``); off, the drawing
            is the whole rig.
        max_joints: decoding stops there (above every rig we know of: SynthRig ≤ 92, the artist rigs ≤ 51).
        level_match: with a painting, put each painted vertex's entropy in its level's band
            (`viprig.models.level_match`; nothing learned).
        level_bands: the ``(low, high)`` normalized-entropy band of each level, rigid to flexible.
        skin_prune: drop weights below ``skin_prune · rowmax`` and renormalize (Puppeteer's filter_thre).
    """

    sketch_guidance: bool = True
    guide_sigma_uv: float = 0.5
    guide_sigma_depth: float = 1.0
    guide_eps: float = 1e-5
    guide_completes: bool = False
    max_joints: int = 128
    level_match: bool = True
    level_bands: tuple[tuple[float, float], ...] = LEVEL_BANDS
    skin_prune: float = 0.15


@dataclass
class Rigger:
    """Holds the loaded models; every method validates its input and raises `RigError`.

    Attributes:
        skeleton_model: stage 1, a `SkeletonGenerator` (backbone + R_skel + adapters), or None.
        skinning_model: stage 2, a `SkinningPredictor` or a bare `SkinningBackbone`, or None (skinning falls
            back to bone heat).
        visual_encoder: the frozen `E_vis` shared by both stages' prompts, or None.
        config: how the models are used (`PipelineConfig`).
        info: what was loaded from where (shown in the app header).
    """

    skeleton_model: SkeletonGenerator | None = None
    skinning_model: SkinningPredictor | SkinningBackbone | None = None
    visual_encoder: VisualEncoder | None = None
    config: PipelineConfig = field(default_factory=PipelineConfig)
    info: dict = field(default_factory=dict)
    _prior_memo: tuple = field(default=(), init=False, repr=False, compare=False)

    @property
    def description(self) -> str:
        """One line naming the weights in use, for the app header and the CLI."""
        skel = self.info.get("skeleton", "no weights (sketches are lifted geometrically)")
        skin = self.info.get("skinning", "bone-heat baseline (no trained weights)")
        return f"skeleton: {skel} · skinning: {skin}"

    # ------------------------------------------------------------------ views
    def select_view(self, mesh: trimesh.Trimesh, skeleton: Skeleton | None = None) -> View:
        """The canonical view that best shows the mesh (and skeleton); see `viprig.view_select.select_view`."""
        from .view_select import select_view

        _check_mesh(mesh)
        view, _scores = select_view(mesh, skeleton)
        return view

    # ------------------------------------------------------------------ stage 1
    def generate_skeleton(
        self,
        mesh: trimesh.Trimesh,
        prompt=None,
        view: View | None = None,
        seed: int = 0,
        *,
        temperature: float = 0.0,
        top_k: int = 0,
        top_p: float = 1.0,
        max_joints: int | None = None,
        method: str = "model",
        guidance: bool | None = None,
        progress: Progress = _no_progress,
    ) -> Skeleton:
        """Stage 1: a skeleton for ``mesh`` that follows the skeletal ``prompt``.

        Args:
            mesh: a mesh in the model frame (`viprig.load_mesh`).
            prompt: None for the backbone alone (auto rig), or a skeletal prompt — a `SkeletonSketch`, a PIL
                image / array (composite over the rendering or an RGBA stroke layer) or the app's editor dict.
            view: the view the prompt was drawn in (a `SkeletonSketch` carries its own; chosen
                automatically when None).
            seed: decoding seed (used when ``temperature > 0``) — same inputs and seed, same skeleton.
            temperature: 0 decodes greedily; > 0 samples with ``top_k`` / ``top_p``.
            max_joints: stop after this many joints (None: the pipeline config's).
            method: ``"model"`` (the learned stage 1; a generator with a sketch pointer also reads the drawn joints,
                lifted, through it: `viprig.models.sketch_pointer`) or ``"lift"`` (lift the drawn joints into the mesh
                geometrically, `viprig.sketch`; needs a prompt, ignores the decoding options).
            guidance: with a prompt, hold the learned model to the drawn joints and bones
                (`viprig.models.sketch_guidance`); None takes the pipeline config's setting (on when shipped).
            progress: ``progress(fraction, message)`` callback.

        Returns:
            A `Skeleton` in the model frame, its joints named by topology and symmetry (`viprig.bone_names`).
        """
        _check_mesh(mesh)
        if method not in ("model", "lift"):
            raise RigError(f"Unknown skeleton method {method!r}; use 'model' or 'lift'.")
        sketch = buffers = None
        if prompt is not None:
            progress(0.1, "reading the sketch")
            sketch, buffers = self._read(prompt, view, mesh, SkeletonSketch)
        if self.skeleton_model is None or method == "lift":
            if sketch is None:
                raise RigError("Auto rig needs the skeleton weights, which are not installed; draw a skeleton instead.")
            from .sketch import sketch_skeleton

            progress(0.5, "lifting the sketch into the mesh")
            return with_bone_names(sketch_skeleton(mesh, sketch, buffers=buffers))
        import torch

        model, c = self.skeleton_model, self.config
        options = DecodeOptions(
            greedy=temperature <= 0, temperature=max(float(temperature), 1e-6), top_k=int(top_k), top_p=float(top_p),
            seed=int(seed), max_joints=c.max_joints if max_joints is None else max_joints,
        )  # fmt: skip
        guide = pointer = None
        guided = sketch is not None and (c.sketch_guidance if guidance is None else guidance)
        if guided or (sketch is not None and model.pointer is not None):
            from .models.sketch_guidance import SketchGuide
            from .models.sketch_pointer import PointerState
            from .sketch import lifted_drawing

            drawing = lifted_drawing(mesh, sketch, buffers=buffers)  # lifted once for the guide and the pointer
            opts = {"sigma_uv": c.guide_sigma_uv, "sigma_depth": c.guide_sigma_depth, "eps": c.guide_eps,
                    "complete": c.guide_completes}  # fmt: skip
            guide = SketchGuide(*drawing, **opts) if guided else None
            pointer = PointerState(*drawing) if model.pointer is not None else None
        progress(0.2, "encoding the shape")
        with torch.inference_mode():
            latents = _shape_latents(model.backbone, mesh)
            pixels = None if sketch is None else _image_tensor(sketch.image)
            tokens = self._prompt_tokens(pixels)
            progress(0.4, "generating joints")
            skeleton = model.generate(
                latents, tokens, options, guide=guide, pointer=pointer, prompt_image=pixels,
                project=None if sketch is None else partial(view_positions, sketch.view),
            )  # fmt: skip
        progress(0.95, "naming the bones")
        return with_bone_names(skeleton)  # by topology and symmetry, .L / .R for Blender's mirror tools

    # ------------------------------------------------------------------ stage 2
    def predict_skinning(
        self,
        mesh: trimesh.Trimesh,
        skeleton: Skeleton,
        prompt=None,
        view: View | None = None,
        progress: Progress = _no_progress,
    ) -> np.ndarray:
        """Stage 2: per-vertex weights for ``skeleton`` that follow the rigidity ``prompt``.

        Args:
            mesh: a mesh in the model frame.
            skeleton: a `Skeleton` in the same frame.
            prompt: None for the backbone alone, or a rigidity painting (a `RigidityPaint`, an image, a stroke
                layer or the app's editor dict).
            view: the view the painting was made in (a `RigidityPaint` carries its own; chosen
                automatically when None).
            progress: ``progress(fraction, message)`` callback.

        Returns:
            (V, J) float32 weights; rows sum to 1.
        """
        _check_mesh(mesh)
        if not isinstance(skeleton, Skeleton):
            raise RigError(f"predict_skinning needs a viprig.Skeleton; got {type(skeleton).__name__}.")
        paint = buffers = None
        if prompt is not None:
            progress(0.1, "reading the rigidity painting")
            paint, buffers = self._read(prompt, view, mesh, RigidityPaint, skeleton)
        vertices = np.asarray(mesh.vertices, np.float32)
        if self.skinning_model is None:
            from .baselines import bone_heat_weights

            progress(0.3, "bone heat (no trained skinning weights)")
            w = bone_heat_weights(vertices, np.asarray(mesh.faces), skeleton)
            return check_weights(w, len(vertices), skeleton.num_joints)
        import torch

        from .models.level_match import spread_levels
        from .models.skinning_predictor import SkinningPredictor, predict_weights
        from .prompts.drawing import lift_rigidity

        model, c = self.skinning_model, self.config
        predictor = model if isinstance(model, SkinningPredictor) else None
        backbone = predictor.backbone if predictor is not None else model
        prior, beside = None, False
        if backbone.config.prior:
            progress(0.2, "geometric prior (beside the network)")
            prior, beside = self._prior(vertices, np.asarray(mesh.faces), skeleton, backbone.config.prior_kind)
        progress(0.3, "encoding the shape")
        with torch.inference_mode(), _one_core_for_the_prior(beside):
            latents = _shape_latents(backbone, mesh)
            tokens = self._prompt_tokens(None if paint is None or predictor is None else _image_tensor(paint.image))
            progress(0.5, "predicting weights")
            normals = np.asarray(mesh.vertex_normals, np.float32)
            net = model if tokens is not None else backbone
            positions = levels = None
            if tokens is not None:
                positions = predictor.prepare(mesh, skeleton, paint, buffers)
                if c.level_match:  # the level painted over each vertex, and over the hidden ones the nearest visible
                    painted = lift_rigidity(paint, mesh, buffers=buffers)
                    levels = spread_levels(vertices, painted, buffers.visible_vertices(mesh.faces, len(vertices)))
            w = predict_weights(
                net, vertices, normals, skeleton, latents[0], tokens, prune=c.skin_prune, positions=positions,
                levels=levels, level_bands=c.level_bands, prior=prior,
            )  # fmt: skip
        return check_weights(w, len(vertices), skeleton.num_joints)

    def rig(self, mesh: trimesh.Trimesh, skeleton_prompt=None, rigidity_prompt=None, view=None, seed: int = 0) -> Rig:
        """Both stages in one call; returns a `Rig`."""
        view = view if view is not None else self.select_view(mesh)
        skeleton = self.generate_skeleton(mesh, prompt=skeleton_prompt, view=view, seed=seed)
        weights = self.predict_skinning(mesh, skeleton, prompt=rigidity_prompt, view=view)
        return Rig(mesh=mesh, skeleton=skeleton, weights=weights)

    def _prior(
        self, vertices: np.ndarray, faces: np.ndarray, skeleton: Skeleton, kind: str
    ) -> tuple[Callable[[], np.ndarray], bool]:
        """`viprig.baselines.skinning_prior`, kept for the last mesh and skeleton: a repaint changes neither, and
        the prior (bone heat) is half of a skinning call.

        Returns a zero-argument callable that gives the (V, J) prior, read-only, and whether it is being computed
        beside the caller. For a new mesh (of up to `PRIOR_BESIDE_MAX_VERTICES` vertices) or skeleton the prior is
        computed on a worker thread from now on, while the network encodes the shape and the points (torch and
        SuperLU release the GIL); `predict_weights` calls it once it needs the prior.
        """
        from concurrent.futures import ThreadPoolExecutor

        from .baselines import skinning_prior
        from .baselines.priors import prior_digest

        key = prior_digest(kind, vertices, faces, skeleton)
        if self._prior_memo and self._prior_memo[0] == key:
            kept = self._prior_memo[1]
            return (lambda: kept), False

        def keep(prior: np.ndarray) -> np.ndarray:
            prior = np.asarray(prior, np.float32)  # what the network reads
            prior.setflags(write=False)
            self._prior_memo = (key, prior)  # one entry, swapped whole: a caller never sees another mesh's prior
            return prior

        if len(vertices) > PRIOR_BESIDE_MAX_VERTICES:  # both at once would add their peaks: the prior first, alone
            prior = keep(skinning_prior(vertices, faces, skeleton, kind))
            return (lambda: prior), False
        pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="viprig-prior")
        future = pool.submit(skinning_prior, vertices, faces, skeleton, kind)
        pool.shutdown(wait=False)  # the worker ends with its one job
        return (lambda: keep(future.result())), True  # raises what the prior raised

    def _read(self, prompt, view: View | None, mesh: trimesh.Trimesh, kind: type, skeleton: Skeleton | None = None):
        """A prompt as ``kind`` (`SkeletonSketch` or `RigidityPaint`), and the render buffers of its view.

        A drawing is read here, once, over the rendering of ``view`` (the background its strokes go on).
        """
        from .render import render_buffers

        if isinstance(prompt, kind):
            return prompt, render_buffers(mesh, prompt.view, color=False)
        view = view if view is not None else self.select_view(mesh, skeleton)
        buffers = render_buffers(mesh, view)
        return kind.read(prompt, view, background=Image.fromarray(buffers.color)), buffers

    def _prompt_tokens(self, pixels: torch.Tensor | None) -> torch.Tensor | None:
        """E_vis tokens of a prompt read by `_image_tensor` (None for no prompt)."""
        if pixels is None:
            return None
        if self.visual_encoder is None:
            raise RigError("Prompts need the visual encoder weights, which are not installed.")
        return self.visual_encoder.encode(pixels)


@contextmanager
def _one_core_for_the_prior(beside: bool) -> Iterator[None]:
    """While the prior's worker thread runs, torch uses one thread fewer: its threads would take every core and
    slow bone heat down (2 cores: 0.5-0.65 s for a 20k-vertex skinning call at one torch thread, 0.65-1.0 s at two)."""
    import torch

    n = torch.get_num_threads()
    if not beside or n < 2:
        yield
        return
    torch.set_num_threads(n - 1)
    try:
        yield
    finally:
        torch.set_num_threads(n)


def _image_tensor(image: Image.Image) -> torch.Tensor:
    """A prompt image as the models read it: (1, 3, H, W) float in [0, 1]."""
    import torch

    arr = np.asarray(image.convert("RGB"), np.float32) / 255.0
    return torch.from_numpy(arr).permute(2, 0, 1)[None]


def _shape_latents(backbone, mesh: trimesh.Trimesh) -> torch.Tensor:
    """(1, L, D) shape latents of a mesh from a backbone's own shape encoder (fixed surface samples)."""
    import torch

    from .models.sampling import surface_features

    pts = surface_features(mesh, backbone.config.shape.num_points, SHAPE_SEED)
    return backbone.encode_shape(torch.from_numpy(pts)[None])


def _check_mesh(mesh) -> None:
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise RigError("Expected a triangle mesh from viprig.load_mesh(path).")


def load_skeleton_model(directory: str | os.PathLike, *, device: str = "cpu"):
    """A saved stage-1 model as a `SkeletonGenerator`: a generator folder as saved, a backbone folder without adapters.

    Args:
        directory: a folder `viprig.hub.save_pretrained` wrote for a `SkeletonGenerator` or a `SkeletonBackbone`.
        device: torch device.

    Returns:
        The generator, in eval mode (a backbone's adapters are fresh: exactly the backbone).
    """
    from .hub import load_pretrained, read_config
    from .models.skeleton_backbone import SkeletonBackbone
    from .models.skeleton_generator import SkeletonGenerator

    if read_config(directory)["kind"] == SkeletonGenerator.kind:
        return load_pretrained(SkeletonGenerator, directory, map_location=device)
    return SkeletonGenerator.from_backbone(load_pretrained(SkeletonBackbone, directory, map_location=device)).eval()


def load(path: str | os.PathLike | None = None, *, device: str = "cpu") -> Rigger:
    """Load the ViP-Rig pipeline (CLIP-style single entry point).

    Looks in the folder for ``skeleton-generator/`` (or ``skeleton-backbone/``), ``skinning-predictor/``
    (or ``skinning-backbone/``) and ``visual-encoder/``, each holding config.json + model.safetensors, and
    for ``pipeline.json`` (a `PipelineConfig`; without it, the defaults, with any inference options that
    older model configs still carry). Parts that are missing are reported in `Rigger.description` and fall
    back as documented there.

    Args:
        path: a checkpoints folder; defaults to the weights embedded in ``assets/checkpoints``.
        device: torch device.

    Returns:
        A `Rigger`.
    """
    from .hub import config_from_dict, load_config_file, load_pretrained, read_config
    from .models.skeleton_generator import SkeletonGenerator
    from .models.skinning_backbone import SkinningBackbone
    from .models.skinning_predictor import SkinningPredictor
    from .models.visual_encoder import VisualEncoder

    root = Path(path) if path is not None else DEFAULT_CHECKPOINTS
    if path is not None and not root.is_dir():
        raise RigError(f"No checkpoint folder at '{root}'.")
    info: dict = {"root": str(root)}

    def find(*names: str) -> Path | None:
        return next((root / n for n in names if (root / n / "model.safetensors").is_file()), None)

    def label(d: Path) -> str:
        card = read_config(d).get("card", {}) or {}
        return str(card.get("summary", d.name))

    skeleton = skinning = visual = None
    legacy: dict = {}  # inference options older model configs carried
    if d := find("skeleton-generator"):
        skeleton, info["skeleton"] = load_pretrained(SkeletonGenerator, d, map_location=device), label(d)
        legacy.update(read_config(d)["config"])
    elif d := find("skeleton-backbone"):
        skeleton, info["skeleton"] = load_skeleton_model(d, device=device), label(d) + " (no adapters)"
    if d := find("skinning-predictor"):
        skinning, info["skinning"] = load_pretrained(SkinningPredictor, d, map_location=device), label(d)
        legacy.update(read_config(d)["config"])
    elif d := find("skinning-backbone"):
        skinning, info["skinning"] = load_pretrained(SkinningBackbone, d, map_location=device), label(d)
    if d := find("visual-encoder"):
        visual = load_pretrained(VisualEncoder, d, map_location=device)
        info["visual"] = label(d)
    if (root / PIPELINE_CONFIG).is_file():
        config = load_config_file(PipelineConfig, root / PIPELINE_CONFIG)
    else:
        names = {f.name for f in fields(PipelineConfig)}
        config = config_from_dict(PipelineConfig, {k: v for k, v in legacy.items() if k in names})
    return Rigger(skeleton_model=skeleton, skinning_model=skinning, visual_encoder=visual, config=config, info=info)
