"""SynthRig: procedural rigged characters with several valid rigs and rigidity styles per mesh (DESIGN §3)."""

from .character import FAMILIES, SPLITS, ZERO_SHOT_FAMILIES, Character, family_for_seed, generate_character, split_seeds

__all__ = [
    "FAMILIES",
    "SPLITS",
    "ZERO_SHOT_FAMILIES",
    "Character",
    "family_for_seed",
    "generate_character",
    "split_seeds",
]
