"""The benchmark harness on a tiny scale: real cases, a real method, failures counted, report written."""

import json

import numpy as np
import pytest

from viprig import RigError
from viprig.bench import skeleton as bench_skeleton
from viprig.bench import skinning as bench_skinning
from viprig.bench.cases import synth_cases
from viprig.bench.report import record, record_rows, render_markdown
from viprig.sketch import sketch_skeleton


def test_skeleton_harness_counts_failures_and_follows_prompts():
    cases = [c.prepare() for c in synth_cases("test", 2)]

    def failing(case):
        raise RigError("no skeleton")

    res = bench_skeleton.evaluate(
        {"sketch lift": lambda c: sketch_skeleton(c.mesh, c.skeleton_prompt, c.view), "broken": failing}, cases, "t"
    )
    broken = {"n": 0, "failures": 2, "follow": 0.0, "over": None, "joints": None, "seconds": res["broken"]["seconds"]}
    assert res["broken"] == broken
    lift = res["sketch lift"]
    assert lift["n"] == 2 and lift["failures"] == 0
    assert lift["over"] == 0.0 and 0.5 < lift["joints"] <= 1.5  # the lift of a clean drawing keeps its joints
    assert 0 <= lift["j2j"] < 10  # lifting the clean GT sketch lands near the GT skeleton
    table = bench_skeleton.table(res)
    assert table["rows"][0][0] == "sketch lift" and len(table["rows"][0]) == len(table["columns"])
    counts = bench_skeleton.count_table(res)
    assert counts["rows"][0][:2] == ["sketch lift", 0.0] and counts["rows"][1][1:3] == [None, None]


def test_skinning_harness_scores_ground_truth_perfectly():
    cases = [c.prepare() for c in synth_cases("test", 1)]
    res = bench_skinning.evaluate({"oracle": lambda c: c.weights}, cases, "t")["oracle"]
    assert res["precision"] == 1.0 and res["recall"] == 1.0 and res["l1"] == 0.0 and res["owner"] == 1.0
    region, before, after = bench_skinning.repaint_rigid(cases[0], cases[0].weights)
    assert region.any() and before.size == after.size == (cases[0].view.size,) * 2
    # the repaint turns pixels red and touches nothing else: every changed pixel is red afterwards
    a, b = np.asarray(before, int), np.asarray(after, int)
    changed = np.abs(a - b).max(-1) > 0
    red = (b[..., 0] > 100) & (b[..., 1:] == 0).all(-1)  # red paint, shaded
    assert changed.sum() > 20 and red[changed].all()


def test_report_round_trip(tmp_path):
    tables = {"t": {"columns": ["a", "b"], "rows": [["x", 1.23456], ["y", None]]}}
    record("speed", tables, notes=["a note"], docs=tmp_path)
    data = json.loads((tmp_path / "results.json").read_text())
    assert data["speed"]["tables"] == tables and data["speed"]["command"].startswith("python -m viprig.bench")
    md = (tmp_path / "RESULTS.md").read_text()
    assert "| x | 1.235 |" in md and "| y | — |" in md and "- a note" in md
    assert md == render_markdown(data)


def test_record_rows_replaces_only_the_re_measured_rows(tmp_path):

    cols = ["method", "CD %"]
    record("skeleton", {"t": {"columns": cols, "rows": [["a", 1.0], ["b", 2.0]]}}, notes=["first"], docs=tmp_path)
    before = json.loads((tmp_path / "results.json").read_text())["skeleton"]
    record_rows("skeleton", {"t": {"columns": cols, "rows": [["b", 3.0], ["c", 4.0]]}}, docs=tmp_path)
    after = json.loads((tmp_path / "results.json").read_text())["skeleton"]
    assert after["tables"]["t"]["rows"] == [["a", 1.0], ["b", 3.0], ["c", 4.0]]
    assert {k: after[k] for k in ("command", "commit", "date")} == {k: before[k] for k in ("command", "commit", "date")}
    assert after["notes"][0] == "first" and "'b', 'c' re-measured" in after["notes"][1]
    with pytest.raises(SystemExit):
        record_rows("skeleton", {"t": {"columns": ["method", "other"], "rows": [["a", 0.0]]}}, docs=tmp_path)
    with pytest.raises(SystemExit):
        record_rows("speed", {"t": {"columns": cols, "rows": []}}, docs=tmp_path)


def test_record_rows_keys_a_per_kind_table_by_kind_and_method(tmp_path):
    cols = ["kind", "method", "CD-J2J %"]
    record("s", {"t, per kind": {"columns": cols, "rows": [["fish", "a", 1.0], ["fish", "b", 2.0]]}}, docs=tmp_path)
    entry = record_rows("s", {"t, per kind": {"columns": cols, "rows": [["fish", "c", 3.0], ["fish", "b", 4.0]]}},
                        docs=tmp_path)  # fmt: skip
    assert entry["tables"]["t, per kind"]["rows"] == [["fish", "a", 1.0], ["fish", "b", 4.0], ["fish", "c", 3.0]]
    assert "'c', 'b'" in entry["notes"][-1]
