"""`generate_character`: one deterministic SynthRig character (mesh, rig variants, styled skinning)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

from ..errors import RigError
from ..mesh import Normalization, prepare_mesh
from ..skeleton import Skeleton
from . import creatures, families
from .anatomy import Anatomy, random_rotation
from .sdf import mesh_primitives, union_sdf
from .skinning import (
    NUM_STYLES,
    VariantGeometry,
    chain_sdf,
    joint_distances,
    one_hot,
    sample_style,
    skin_weights,
    variant_geometry,
)
from .variants import RigVariant, build_variants

FAMILIES: tuple[str, ...] = ("biped", "quadruped", "bird", "snake", "spider", "fish", "robot", "dragon")
ZERO_SHOT_FAMILIES: tuple[str, ...] = ("centaur", "octopus")
BUILDERS = {
    "biped": lambda rng: families.biped(rng, "biped"),
    "robot": lambda rng: families.biped(rng, "robot"),
    "quadruped": lambda rng: families.quadruped(rng, "quadruped"),
    "dragon": lambda rng: families.quadruped(rng, "dragon"),
    "centaur": lambda rng: families.quadruped(rng, "centaur"),
    "bird": creatures.bird,
    "snake": creatures.snake,
    "spider": creatures.spider,
    "fish": creatures.fish,
    "octopus": creatures.octopus,
}
SPLITS = {"train": 0, "val": 1_000_000, "test": 2_000_000, "zeroshot": 3_000_000}
SPLIT_SIZE = 1_000_000
MAX_TILT_DEG = 15.0
FACE_RANGE = (5000, 30000)


def split_seeds(split: str, n: int) -> list[int]:
    """The first ``n`` seeds of a split (train 0.., val 1e6.., test 2e6.., zeroshot 3e6..)."""
    if split not in SPLITS:
        raise RigError(f"Unknown split '{split}'; use one of {', '.join(SPLITS)}.")
    if not 0 <= n <= SPLIT_SIZE:
        raise RigError(f"A split holds at most {SPLIT_SIZE:,} seeds; asked for {n}.")
    return list(range(SPLITS[split], SPLITS[split] + n))


def split_of_seed(seed: int) -> str:
    for name, base in SPLITS.items():
        if base <= seed < base + SPLIT_SIZE:
            return name
    raise RigError(f"Seed {seed} is outside every split (0 .. {4 * SPLIT_SIZE - 1}).")


def family_for_seed(seed: int) -> str:
    """The family a seed draws when none is given: held-out families only for zero-shot seeds."""
    pool = ZERO_SHOT_FAMILIES if split_of_seed(seed) == "zeroshot" else FAMILIES
    return pool[int(np.random.default_rng([seed, 1]).integers(len(pool)))]


@dataclass(eq=False)
class Character:
    """A procedurally generated rigged character in the [-1, 1] model frame.

    Attributes:
        seed, family: what generated it.
        mesh: ``trimesh.Trimesh`` (process=False), AABB centre 0, longest side 2; body surface first,
            then the accessories.
        variants, variant_names: the valid rigs of this mesh (`Skeleton` in the mesh frame).
        rigid_mask: (V,) True for accessory vertices.
        num_styles: number of rigidity styles `skin` accepts.
    """

    seed: int
    family: str
    mesh: trimesh.Trimesh
    variants: list[Skeleton]
    variant_names: list[str]
    rigid_mask: np.ndarray
    num_styles: int
    anatomy: Anatomy = field(repr=False)
    _world_vertices: np.ndarray = field(repr=False)
    _region: np.ndarray = field(repr=False)
    _gap: np.ndarray = field(repr=False)
    _accessory: np.ndarray = field(repr=False)  # (V,) accessory index or -1
    _acc_points: np.ndarray = field(repr=False)  # (A, 3) attach points
    _acc_gap: np.ndarray = field(repr=False)
    _rig_variants: list[RigVariant] = field(repr=False)
    _rotation: np.ndarray = field(repr=False)
    _cache: dict = field(default_factory=dict, repr=False)

    @property
    def num_body_faces(self) -> int:
        """Faces of the single organic surface (the accessories' faces follow them)."""
        return int(self.mesh.metadata["synthrig_body_faces"])

    def _geometry(self, variant: int) -> tuple[VariantGeometry, np.ndarray, np.ndarray]:
        if variant not in self._cache:
            var = self._rig_variants[variant]
            g = variant_geometry(self.anatomy, var)
            body = self._accessory < 0
            d = joint_distances(self._world_vertices[body], g)
            e_acc = joint_distances(self._acc_points, g) + 4.0 * self._acc_gap[:, var.chain]
            self._cache[variant] = (g, d, np.argmin(e_acc, 1) if len(e_acc) else np.zeros(0, int))
        return self._cache[variant]

    def skin(self, variant: int, style: int) -> np.ndarray:
        """Ground-truth weights (V, J) float32 for rig ``variant`` under rigidity ``style``; rows sum to 1.

        Raises:
            RigError: for a variant or style index out of range.
        """
        if not 0 <= variant < len(self.variants):
            raise RigError(f"Variant {variant} does not exist; this character has {len(self.variants)}.")
        if not 0 <= style < self.num_styles:
            raise RigError(f"Style {style} does not exist; use 0 .. {self.num_styles - 1}.")
        var = self._rig_variants[variant]
        g, d, acc_owner = self._geometry(variant)
        st = sample_style(self.seed, style, self.anatomy)
        body = self._accessory < 0
        J = var.skeleton.num_joints
        w = np.zeros((len(body), J), np.float32)
        w[body] = skin_weights(d, self._gap, self._region, var, g, st)
        w[~body] = one_hot(acc_owner[self._accessory[~body]], J)
        return w

    def body_sdf(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (building units, < 0 inside) of mesh-frame points to the body's primitives."""
        norm: Normalization = self.mesh.metadata["normalization"]
        world = norm.to_user(np.asarray(points, np.float32)) @ self._rotation  # undo the tilt (R orthonormal)
        return union_sdf(self.anatomy.prims, world.astype(np.float32))


def generate_character(seed: int, family: str | None = None) -> Character:
    """Build character ``seed`` deterministically.

    Args:
        seed: any seed of a split (see `split_seeds`); the same seed always gives the same bytes.
        family: one of ``FAMILIES + ZERO_SHOT_FAMILIES``; None draws it from the seed (training
            families, or the zero-shot families for zero-shot seeds).

    Returns:
        A `Character`.
    """
    seed = int(seed)
    family = family_for_seed(seed) if family is None else family
    if family not in BUILDERS:
        raise RigError(f"Unknown family '{family}'; use one of {', '.join(BUILDERS)}.")
    rng = np.random.default_rng([seed, 2])
    anat = BUILDERS[family](rng)
    acc_faces = sum(len(a.faces) for a in anat.accessories)
    target = rng.uniform(7000, 13000)
    body_v, body_f = mesh_primitives(anat.prims, target, anat.min_radius, (FACE_RANGE[0], FACE_RANGE[1] - acc_faces))
    verts, faces, acc_id = [body_v], [body_f], [np.full(len(body_v), -1)]
    offset = len(body_v)
    for k, acc in enumerate(anat.accessories):
        verts.append(acc.vertices)
        faces.append(acc.faces + offset)
        acc_id.append(np.full(len(acc.vertices), k))
        offset += len(acc.vertices)
    world = np.concatenate(verts).astype(np.float32)
    accessory = np.concatenate(acc_id)
    rot = random_rotation(rng, MAX_TILT_DEG)
    raw = trimesh.Trimesh(world @ rot.T, np.concatenate(faces), process=False, validate=False)
    mesh = prepare_mesh(raw, source=f"synthrig:{family}:{seed}")
    mesh.metadata["synthrig_body_faces"] = len(body_f)
    norm: Normalization = mesh.metadata["normalization"]

    s_body = chain_sdf(anat, body_v)
    region = np.argmin(s_body, 1)
    gap = np.maximum(s_body - s_body[np.arange(len(body_v)), region][:, None], 0.0)
    acc_pts = np.array([anat.chains[a.chain].point_at(a.t)[0] for a in anat.accessories], np.float32).reshape(-1, 3)
    s_acc = chain_sdf(anat, acc_pts)
    acc_chain = np.array([a.chain for a in anat.accessories], int)
    acc_gap = np.maximum(s_acc - s_acc[np.arange(len(acc_pts)), acc_chain][:, None], 0.0)

    rig_vars = build_variants(anat, np.random.default_rng([seed, 3]), body_v.mean(0))
    skeletons = [
        Skeleton(norm.to_model(v.skeleton.joints @ rot.T), v.skeleton.parents, v.skeleton.names) for v in rig_vars
    ]
    return Character(
        seed=seed,
        family=family,
        mesh=mesh,
        variants=skeletons,
        variant_names=[v.name for v in rig_vars],
        rigid_mask=accessory >= 0,
        num_styles=NUM_STYLES,
        anatomy=anat,
        _world_vertices=world,
        _region=region,
        _gap=gap,
        _accessory=accessory,
        _acc_points=acc_pts,
        _acc_gap=acc_gap,
        _rig_variants=rig_vars,
        _rotation=rot,
    )
