"""bench/tagslam_bench.py --quick: both trees (this one and the baseline commit, exported with
git archive) solve the small synthetic TagSLAM problem, and the JSON line has the ratios."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from paths import ROOT

BENCH = ROOT / "bench" / "tagslam_bench.py"


def _bench(*args: str) -> dict:
    got = subprocess.run(
        [sys.executable, str(BENCH), "--quick", "--quick-stamps", "6", *args],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=ROOT,
    )
    assert got.returncode == 0, got.stderr[-2000:]
    lines = got.stdout.strip().splitlines()
    assert len(lines) == 1  # one JSON line
    return json.loads(lines[0])


def _has_baseline() -> bool:
    got = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--verify", "4ccfa20^{commit}"], capture_output=True)
    return got.returncode == 0


@pytest.mark.slow
def test_quick_bench_measures_both_trees_and_their_ratios() -> None:
    out = _bench()
    assert out["bench"] == "tagslam_solve" and out["quick"] is True
    for case in ("one_camera", "rig"):
        cur = out[case]["current"]
        assert "error" not in cur, cur
        assert cur["solve_s"] > 0 and cur["cpu_s"] > 0 and set(cur["stages_s"]) >= {"read", "solve"}
        if not _has_baseline():  # a checkout without the history: noted, no ratio
            assert "error" in out["baseline"] and "ratio_cpu" not in out[case]
            continue
        base = out[case]["baseline"]
        assert "error" not in base, base
        assert out[case]["ratio_cpu"] == pytest.approx(cur["cpu_s"] / base["cpu_s"], abs=2e-3)
        assert out[case]["ratio_solve"] == pytest.approx(cur["solve_s"] / base["solve_s"], abs=2e-3)
    assert out["baseline"].get("commit", "").startswith("4ccfa20") or not _has_baseline()


@pytest.mark.slow
def test_a_baseline_that_is_no_commit_is_noted_and_the_tree_still_measured() -> None:
    out = _bench("--baseline", "no-such-rev-h6")
    assert out["baseline"]["error"].startswith("no commit no-such-rev-h6")
    assert "error" not in out["rig"]["current"] and "ratio_cpu" not in out["rig"]


@pytest.mark.slow
def test_current_may_be_a_commit_instead_of_the_working_tree() -> None:
    if not _has_baseline():
        pytest.skip("no git history in this checkout")
    out = _bench("--current", "4ccfa20", "--cases", "rig")
    assert out["current"]["commit"].startswith("4ccfa20") and "one_camera" not in out
    assert "error" not in out["rig"]["current"] and out["rig"]["ratio_cpu"] > 0
