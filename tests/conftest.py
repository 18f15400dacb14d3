import os

# EGL must be chosen before pyrender or PyOpenGL are imported anywhere (DESIGN §9).
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
# MKL chooses kernels by memory alignment, so two identical calls can differ in the last bits (and a γ-scaled
# softmax shows it at 1e-4). The exactness invariants (fresh adapters = the backbone) need bitwise-stable
# numerics; this costs about 40 % matmul speed, so only the tests ask for it. Set before torch loads MKL.
os.environ.setdefault("MKL_CBWR", "AVX2,STRICT")

from pathlib import Path  # noqa: E402

import pytest  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
REAL_RIGS = SHARED / "real-rigs"


@pytest.fixture(scope="session")
def real_rigs_dir() -> Path:
    if not REAL_RIGS.is_dir():
        pytest.skip("../shared/real-rigs is not present on this machine")
    return REAL_RIGS
