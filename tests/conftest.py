import os

# EGL must be chosen before pyrender or PyOpenGL are imported anywhere (DESIGN §9).
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402

import pytest  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
REAL_RIGS = SHARED / "real-rigs"

# MKL chooses kernels by memory alignment, so two identical calls can differ in the last bits (and a γ-scaled
# softmax shows it at 1e-4). Tests marked `exact` assert bitwise equality of two float computations (fresh
# adapters = the backbone, save → load, exact resume), so they need MKL's bitwise-stable mode; it costs about
# 40 % matmul speed, so the rest of the suite goes without. MKL reads MKL_CBWR once, when torch loads it, so
# the exact tests run together in one child pytest started with it (the first exact test starts it), and each
# reports the child's outcome. Run pytest with MKL_CBWR set to run them in-process instead.
EXACT_CBWR = "AVX2,STRICT"
CBWR_PINNED = os.environ.get("MKL_CBWR", "AUTO").upper() not in ("", "AUTO")  # as MKL will see it
_REPORT_ENV = "VIPRIG_EXACT_REPORT"  # set in the child: where it writes each test's outcome
_exact_results: dict[str, dict] | None = None


def pytest_configure(config):
    config.addinivalue_line(
        "markers", f"exact: asserts bitwise-equal float results; runs under MKL_CBWR={EXACT_CBWR} (conftest.py)"
    )


@pytest.fixture(scope="session")
def real_rigs_dir() -> Path:
    if not REAL_RIGS.is_dir():
        pytest.skip("../shared/real-rigs is not present on this machine")
    return REAL_RIGS


def pytest_runtest_logreport(report):
    """In the child: one JSON line per test phase, for the parent to report as that test's outcome."""
    path = os.environ.get(_REPORT_ENV)
    if not path or (report.when != "call" and report.outcome == "passed"):
        return
    if isinstance(report.longrepr, tuple):  # a skip: (file, line, reason)
        text = report.longrepr[2]
    else:  # a failure, with what the test printed
        text = "\n".join([report.longreprtext, *(f"--- {name}\n{body}" for name, body in report.sections)])
    row = {"nodeid": report.nodeid, "outcome": report.outcome, "text": text}
    with open(path, "a", encoding="utf-8") as f:
        f.write(json.dumps(row) + "\n")


def _run_exact_tests(session) -> dict[str, dict]:
    """Every selected `exact` test, in one child pytest under MKL_CBWR; their outcomes by node id."""
    ids = [item.nodeid for item in session.items if item.get_closest_marker("exact")]
    with tempfile.TemporaryDirectory() as tmp:
        report = Path(tmp) / "exact.jsonl"
        env = {**os.environ, "MKL_CBWR": EXACT_CBWR, _REPORT_ENV: str(report)}
        cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-o", "addopts=", *ids]
        proc = subprocess.run(cmd, cwd=session.config.rootpath, env=env, capture_output=True, text=True)
        rows = [json.loads(line) for line in report.read_text().splitlines()] if report.exists() else []
    results: dict[str, dict] = {"": {"text": (proc.stdout[-6000:] + proc.stderr[-3000:]).strip()}}
    rank = {"passed": 0, "skipped": 1, "failed": 2}  # a test's outcome is its worst phase's
    for row in rows:
        seen = results.get(row["nodeid"])
        if seen is None or rank[row["outcome"]] > rank[seen["outcome"]]:
            results[row["nodeid"]] = row
    return results


@pytest.hookimpl(tryfirst=True)
def pytest_pyfunc_call(pyfuncitem):
    if CBWR_PINNED or pyfuncitem.get_closest_marker("exact") is None:
        return None  # run here as usual
    global _exact_results
    if _exact_results is None:
        _exact_results = _run_exact_tests(pyfuncitem.session)
    row = _exact_results.get(pyfuncitem.nodeid)
    where = f"in the MKL_CBWR={EXACT_CBWR} child pytest"
    if row is None:
        pytest.fail(f"no outcome {where}; its output:\n{_exact_results['']['text']}", pytrace=False)
    if row["outcome"] == "failed":
        pytest.fail(f"failed {where}:\n{row['text']}", pytrace=False)
    if row["outcome"] == "skipped":
        pytest.skip(row["text"].removeprefix("Skipped: "))
    return True
