"""Prompt-conditioned skeleton generator (paper §3.1): frozen backbone + `R_skel` + gated skeleton adapters.

The skeletal prompt's dense visual tokens ``E_vis(I_skel)`` are compressed by the Perceiver Resampler
`R_skel` into K tokens ``Z_skel``; Visual-Guided Skeleton Adapters inject them after backbone layers:
``H + tanh(α)·CrossAttn(H, Z, Z)`` then ``+ tanh(β)·FFN``. Fusion variants (paper ablation):

- ``full``: an adapter after every layer (the method);
- ``ca2`` / ``ca4``: after every 2nd / 4th layer;
- ``prefix``: no adapters; ``Z`` is placed after the shape prefix, and only the resampler trains.

Two deviations ship (why, and what they measured: docs/DEVIATIONS.md). ``spatial``: each token's adapter
query carries the ``(u, v, visible)`` of its *anchor* (`viprig.tokenizer.AnchorTracker`, the parent of the
joint being emitted) in the prompt view, so it can attend to the strokes around it; training takes the
ground truth's anchors, decoding projects its own. ``sketch_read`` (with ``spatial``): every adapter also
gets an `ImageRead` of the prompt image around the anchor.

With ``prompt_tokens=None`` the generator is exactly the backbone (the paper's UniRig row and the app's
"auto rig"); fresh adapters are the identity too. Decoding lives in `viprig.models.skeleton_decoding`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import ClassVar

import torch
from torch import nn

from ..errors import RigError
from ..skeleton import MAX_JOINTS, Skeleton
from ..tokenizer import SkeletonTokenizer
from .adapters import GatedAdapter, ImageRead, PerceiverResampler, SpatialAdapter
from .decode_options import DECODE_FIELDS, DecodeOptions
from .skeleton_backbone import SkeletonBackbone, SkeletonBackboneConfig, next_token_loss
from .skeleton_decoding import decode_tokens
from .sketch_pointer import SketchPointer

FUSIONS = ("full", "ca2", "ca4", "prefix")


@dataclass
class SkeletonGeneratorConfig:
    """Backbone plus the prompt-conditioning parts that train in the adapter stage (architecture only).

    Attributes:
        backbone: the frozen backbone's config.
        fusion: how ``Z_skel`` enters the backbone, one of ``FUSIONS`` (the paper's ablation).
        media_dim: width C of the visual encoder's tokens.
        num_queries: K, resampler output tokens.
        resampler_depth: resampler layers.
        resampler_heads: resampler attention heads.
        adapter_heads: adapter cross-attention heads.
        adapter_ff_mult: adapter feed-forward expansion.
        spatial: spatial resampler and adapters, with anchor positions on the token queries (module
            docstring); False is the paper's global version.
        pos_freqs: Fourier octaves of the position encodings (spatial only).
        sketch_read: the adapters also read the prompt image around each token's anchor (spatial only):
            ``read_size`` samples per side at each half-width of ``read_radii`` (image frame).
        pointer: also the learned token-frame path over the lifted drawing (`viprig.models.sketch_pointer`),
            a bias on the logits trained in its own stage after the adapters; ``pointer_hidden`` is its width.
        pointer_sharpness: how much sharper the pointer's copy is when decoding, never in training (across the
            coordinate bins only, after the root: `viprig.models.sketch_pointer`); chosen on SynthRig val after
            training (`viprig.train.pointer_sharpness`).
    """

    backbone: SkeletonBackboneConfig = field(default_factory=SkeletonBackboneConfig)
    fusion: str = "full"
    media_dim: int = 128
    num_queries: int = 32
    resampler_depth: int = 2
    resampler_heads: int = 4
    adapter_heads: int = 4
    adapter_ff_mult: int = 2
    spatial: bool = False
    pos_freqs: int = 4
    sketch_read: bool = False
    read_size: int = 9
    read_radii: tuple[float, ...] = (0.08, 0.3)
    pointer: bool = False
    pointer_hidden: int = 32
    pointer_sharpness: float = 1.0

    # Written by earlier versions: decoding options now in `viprig.pipeline.PipelineConfig`, and variants
    # measured and not shipped (docs/DEVIATIONS.md); loading drops them, or refuses a variant that was on.
    RETIRED: ClassVar[dict[str, object]] = {
        "sketch_guidance": None, "guide_sigma_uv": None, "guide_sigma_depth": None, "guide_eps": None,
        "resample_shape": False, "coverage": False,
    }  # fmt: skip


def adapter_layers(fusion: str, depth: int) -> list[int]:
    """Backbone layers followed by an adapter for a fusion variant (ca-k: layers k-1, 2k-1, …)."""
    if fusion not in FUSIONS:
        raise RigError(f"Unknown fusion variant {fusion!r}; choose one of {FUSIONS}.")
    every = {"full": 1, "ca2": 2, "ca4": 4}.get(fusion)
    return [] if every is None else [i for i in range(depth) if (i + 1) % every == 0]


class SkeletonGenerator(nn.Module):
    """`SkeletonBackbone` + `R_skel` + adapters, with grammar-constrained decoding.

    Args:
        config: see `SkeletonGeneratorConfig`.
    """

    kind = "skeleton-generator"
    config_class = SkeletonGeneratorConfig

    def __init__(self, config: SkeletonGeneratorConfig) -> None:
        super().__init__()
        self.config = config
        c, b = config, config.backbone
        if c.sketch_read and not c.spatial:
            raise RigError("sketch_read needs spatial=True: it reads the sketch around each token's anchor")
        self.backbone = SkeletonBackbone(b)
        self.resampler = PerceiverResampler(
            dim=b.dim,
            media_dim=c.media_dim,
            num_queries=c.num_queries,
            depth=c.resampler_depth,
            heads=c.resampler_heads,
            spatial=c.spatial,
            pos_freqs=c.pos_freqs,
        )
        self.image_read = (
            ImageRead(dim=b.dim, size=c.read_size, radii=tuple(c.read_radii), hidden=b.dim) if c.sketch_read else None
        )
        self.pointer = SketchPointer(hidden=c.pointer_hidden, sharpness=c.pointer_sharpness) if c.pointer else None
        block = {"dim": b.dim, "context_dim": b.dim, "heads": c.adapter_heads, "ff_mult": c.adapter_ff_mult}
        self.adapters = nn.ModuleDict(
            {
                str(i): SpatialAdapter(**block, pos_freqs=c.pos_freqs, local=c.sketch_read)
                if c.spatial
                else GatedAdapter(**block)
                for i in adapter_layers(c.fusion, b.depth)
            }
        )

    @classmethod
    def from_backbone(cls, backbone: SkeletonBackbone, **fields) -> SkeletonGenerator:
        """A generator holding a copy of ``backbone``'s weights, with fresh (identity) resampler and adapters.

        Args:
            backbone: a trained backbone.
            **fields: other `SkeletonGeneratorConfig` fields (``fusion``, ``media_dim``, …).

        Returns:
            The generator; until its adapters are trained it decodes exactly like the backbone.
        """
        gen = cls(SkeletonGeneratorConfig(backbone=backbone.config, **fields))
        gen.backbone.load_state_dict(backbone.state_dict())
        return gen

    # ----------------------------------------------------------------------------------------- parts

    def freeze_backbone(self) -> SkeletonGenerator:
        """Freeze the backbone (and its shape encoder) once, for adapter training; returns self."""
        self.backbone.requires_grad_(False)
        return self

    def trainable_parameters(self) -> list[nn.Parameter]:
        """The parameters of the adapter stage: resampler, adapters (and the image read)."""
        mods = [self.resampler, self.adapters] + ([self.image_read] if self.image_read is not None else [])
        return [p for m in mods for p in m.parameters()]

    def pointer_parameters(self) -> list[nn.Parameter]:
        """The parameters of the pointer stage (none without a pointer)."""
        return [] if self.pointer is None else list(self.pointer.parameters())

    def set_pointer_sharpness(self, sharpness: float) -> None:
        """Decode with the pointer's copy sharpened by ``sharpness``, and save it so: config and pointer agree."""
        if self.pointer is None:
            raise RigError("This generator has no sketch pointer to sharpen.")
        self.config = replace(self.config, pointer_sharpness=float(sharpness))
        self.pointer.sharpness = float(sharpness)

    def encode_prompt(self, prompt_tokens: torch.Tensor) -> torch.Tensor:
        """``Z_skel = R_skel(E_vis(I))``: (B, M, media_dim) visual tokens of the skeletal prompt → (B, K, D)."""
        return self.resampler(prompt_tokens)

    def _prefix(self, shape_latents: torch.Tensor, z: torch.Tensor | None) -> torch.Tensor:
        prefix = self.backbone.embed_prefix(shape_latents)  # (B, L, D)
        if z is not None and self.config.fusion == "prefix":
            prefix = torch.cat([prefix, z], dim=1)  # (B, L + K, D)
        return prefix

    def _hook(
        self, z: torch.Tensor | None, pos: torch.Tensor | None = None, *, cached: bool = False,
        image: torch.Tensor | None = None,
    ) -> _AdapterHook | None:  # fmt: skip
        """Adapters after their layers; ``pos`` (B, N, 3) are the positions of the rows ``h`` holds.

        With ``cached`` (token-by-token decoding) each adapter's keys/values of ``Z`` are computed once, and
        the positions move between calls through ``hook.at``. ``image`` (B, 3, H, W) is the prompt a
        ``sketch_read`` model reads.
        """
        if z is None or len(self.adapters) == 0:
            return None
        hook = _AdapterHook(self, z, image, cached)
        hook.at(pos)
        return hook

    def _positions(self, prefix_len: int, anchor_pos: torch.Tensor | None) -> torch.Tensor | None:
        """(B, P + T, 3) query positions: none (zeros) on the prefix, the anchors' on the tokens."""
        if anchor_pos is None or not self.config.spatial:
            return None
        B = anchor_pos.shape[0]
        return torch.cat([anchor_pos.new_zeros(B, prefix_len, 3), anchor_pos], dim=1)

    # ------------------------------------------------------------------------------------- training

    def forward(
        self,
        shape_latents: torch.Tensor,
        tokens: torch.Tensor,
        prompt_tokens: torch.Tensor | None = None,
        anchor_pos: torch.Tensor | None = None,
        prompt_image: torch.Tensor | None = None,
        pointer_inputs: dict[str, torch.Tensor] | None = None,
    ) -> torch.Tensor:
        """Teacher-forced logits.

        Args:
            shape_latents: (B, L, Ds) shape latents F_G.
            tokens: (B, T) input tokens (BOS …), PAD at the end.
            prompt_tokens: (B, M, media_dim) E_vis tokens, or None for the backbone alone.
            anchor_pos: (B, T, 3) ``(u, v, visible)`` of each token's anchor in the prompt view (spatial
                models; without it their adapters attend by content alone).
            prompt_image: (B, 3, H, W) prompt images in [0, 1], read by a ``sketch_read`` model.
            pointer_inputs: `viprig.models.sketch_pointer.collate` of the lifted drawing over the same (B, T),
                read by a ``pointer`` model (ignored by others).

        Returns:
            (B, T, V) logits; position t predicts token t + 1.
        """
        z = None if prompt_tokens is None else self.encode_prompt(prompt_tokens)
        prefix = self._prefix(shape_latents, z)
        x = torch.cat([prefix, self.backbone.embed_tokens(tokens)], dim=1)  # (B, P + T, D)
        h = self.backbone.run(x, hook=self._hook(z, self._positions(prefix.shape[1], anchor_pos), image=prompt_image))
        logits = self.backbone.logits(h[:, prefix.shape[1] :])
        if self.pointer is not None and pointer_inputs is not None:
            logits = logits + self.pointer(logits, pointer_inputs)
        return logits

    def loss(
        self,
        shape_latents: torch.Tensor,
        tokens: torch.Tensor,
        prompt_tokens: torch.Tensor | None = None,
        anchor_pos: torch.Tensor | None = None,
        prompt_image: torch.Tensor | None = None,
        pointer_inputs: dict[str, torch.Tensor] | None = None,
    ) -> torch.Tensor:
        """Next-token cross-entropy of full sequences (B, T) ``[BOS … EOS PAD…]``, PAD ignored.

        ``anchor_pos`` (B, T, 3) is aligned with ``tokens``; ``prompt_image`` as in `forward`;
        ``pointer_inputs`` covers the T - 1 predicting steps.
        """
        pos = None if anchor_pos is None else anchor_pos[:, :-1]
        logits = self.forward(shape_latents, tokens[:, :-1], prompt_tokens, pos, prompt_image, pointer_inputs)
        return next_token_loss(logits, tokens[:, 1:], self.config.backbone.pad_id)

    # ------------------------------------------------------------------------------------- decoding

    def generate_tokens(
        self, shape_latents: torch.Tensor, prompt_tokens: torch.Tensor | None = None,
        options: DecodeOptions | None = None, **inputs,
    ) -> list[int]:  # fmt: skip
        """Decode one token sequence ``[BOS, …, EOS]``; see `generate` for the arguments."""
        overrides = {k: inputs.pop(k) for k in DECODE_FIELDS if k in inputs}
        return decode_tokens(self, shape_latents, prompt_tokens, DecodeOptions.of(options, **overrides), **inputs)

    def generate(
        self, shape_latents: torch.Tensor, prompt_tokens: torch.Tensor | None = None,
        options: DecodeOptions | None = None, **inputs,
    ) -> Skeleton:  # fmt: skip
        """Generate a skeleton in the [-1, 1] frame.

        Args:
            shape_latents: (1, L, Ds) or (L, Ds) shape latents of the mesh.
            prompt_tokens: (1, M, media_dim) E_vis tokens of the skeletal prompt; None runs the
                backbone alone (adapters off).
            options: greedy or sampled, seed, joint budget, KV cache (`DecodeOptions`).
            **inputs: single `DecodeOptions` fields to override (``seed=3``, ``max_joints=12``, …), and what the
                prompt path reads: ``project``, ``(N, 3) points -> (N, 3) (u, v, visible)`` in the prompt's view
                (`viprig.prompts.positions.view_positions` bound to it; a ``spatial`` model with a prompt needs
                it); ``prompt_image``, the (1, 3, H, W) prompt in [0, 1] (a ``sketch_read`` model with a prompt
                needs it, others ignore it); ``guide``, a fresh `viprig.models.sketch_guidance.SketchGuide`
                whose log-potentials are added to the logits at every step (with or without a prompt);
                ``pointer``, a fresh `viprig.models.sketch_pointer.PointerState` of the lifted drawing, read by a
                ``pointer`` model (others ignore it).

        Returns:
            A valid `Skeleton` (joints numbered in sequence order, root 0).

        Raises:
            RigError: for bad arguments, or when decoding cannot close the tree.
        """
        overrides = {k: inputs.pop(k) for k in DECODE_FIELDS if k in inputs}
        opts = DecodeOptions.of(options, **overrides)
        offsets: list[float] = []  # where within each bin: joints are read back finer than the tokens
        tokens = self.generate_tokens(shape_latents, prompt_tokens, opts, offsets=offsets, **inputs)
        return SkeletonTokenizer(opts.max_joints or MAX_JOINTS).decode(tokens, offsets)


class _AdapterHook:
    """The backbone hook of one prompt: the adapter after each of its layers, at the rows' positions."""

    def __init__(self, gen: SkeletonGenerator, z: torch.Tensor, image: torch.Tensor | None, cached: bool) -> None:
        self.gen, self.z, self.image = gen, z, image
        self.token_pos = gen.resampler.token_positions()
        self.kv = {key: ad.attn.context_kv(z) for key, ad in gen.adapters.items()} if cached else {}
        self.spatial = gen.config.spatial
        self.pos = self.local = None
        read = gen.image_read
        self.pyramid = None if read is None or image is None else read.pyramid(image)

    def at(self, pos: torch.Tensor | None) -> None:
        """Set the rows' positions (B, N, 3), and read the sketch around them."""
        self.pos = pos
        self.local = None if self.pyramid is None or pos is None else self.gen.image_read(self.image, pos, self.pyramid)

    def __call__(self, i: int, h: torch.Tensor) -> torch.Tensor:
        key = str(i)
        if key not in self.gen.adapters:
            return h
        ad, kv = self.gen.adapters[key], self.kv.get(key)
        if not self.spatial:
            return ad(h, self.z, kv=kv)
        return ad(h, self.z, kv=kv, pos=self.pos, token_pos=self.token_pos, local=self.local)
