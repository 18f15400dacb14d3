import os

# EGL must be chosen before pyrender or PyOpenGL are imported anywhere (DESIGN §9).
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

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
