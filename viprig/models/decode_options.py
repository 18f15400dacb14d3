"""`DecodeOptions`: how one skeleton is decoded, in one object (torch-free, so the pipeline imports it lightly)."""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

from ..errors import RigError


@dataclass(frozen=True)
class DecodeOptions:
    """How one skeleton is decoded (the same options and seed give the same skeleton).

    Attributes:
        greedy: take the most likely allowed token; otherwise sample.
        temperature: softmax temperature when sampling.
        top_k: keep the k most likely allowed tokens when sampling (0: all).
        top_p: nucleus mass kept when sampling (1: all).
        seed: seeds a private CPU `torch.Generator`.
        max_joints: joint budget (None: `viprig.skeleton.MAX_JOINTS`); at the budget the tree is closed with EOS.
        use_cache: KV-cache decoding; False recomputes the full sequence every step (the reference).
    """

    greedy: bool = True
    temperature: float = 1.0
    top_k: int = 0
    top_p: float = 1.0
    seed: int = 0
    max_joints: int | None = None
    use_cache: bool = True

    @classmethod
    def of(cls, options: DecodeOptions | None = None, **overrides) -> DecodeOptions:
        """``options`` (default: the defaults) with some fields replaced.

        Raises:
            RigError: for a field `DecodeOptions` does not have.
        """
        unknown = sorted(set(overrides) - DECODE_FIELDS)
        if unknown:
            raise RigError(f"Unknown decoding option(s) {unknown}; use {[f.name for f in fields(cls)]}.")
        return replace(options if options is not None else cls(), **overrides)


DECODE_FIELDS = frozenset(f.name for f in fields(DecodeOptions))
