"""TagSLAM's regression suite, end to end: one JSON line per test, then a summary line.

For every ``test_*`` folder under the suite root (default ``REALDATA/tagslam_test``, the shared
real data as the tests find it, ``tests/fixtures/paths.py``; ``--tests 1,2,8`` picks some), it runs
exactly the command of issue #26's done-when, in a fresh output folder::

    vispose tagslam --tagslam-config tagslam.yaml --cameras cameras.yaml \
        [--camera-poses camera_poses.yaml] --bag tag_detections.bag.bz2 -o OUT

(``--camera-poses`` where the folder has one; ``--timeout`` seconds per test, wall time
recorded), then compares every reference body trajectory of ``reference.bag.bz2``
(``/tagslam/odom/body_<name>``, nav_msgs/Odometry in the ``map`` frame) with the run's
``OUT/trajectory_<name>.tum`` through :func:`vispose.tagslam.compare.compare_trajectories`:
at each reference stamp (exact nanoseconds) present in ours, the position difference (mm) and
the rotation angle between the two orientations (degrees); ``posed_pct`` = reference stamps
present in ours. No alignment where any body of ``tagslam.yaml`` has a pose prior (the config
fixes the map frame); otherwise ours is rigidly aligned (rotation + translation, no scale) onto
the reference first. A body with no trajectory file counts as 0 % posed. A test passes when
every reference body reaches posed >= 98 %, median position <= 10 mm and median angle <= 0.5°.
A test without ``reference.bag.bz2`` (test_20) is timed only.

Per test: ``test``, ``rc``, ``wall_s``, ``bodies`` (per reference body: the figures),
``passes`` (``null`` without a reference), ``error`` (the run's last stderr line when it
failed) and ``summary`` (the run's summary lines, less the ignored settings and the files
written). The last line: ``{"summary": true, "passed": [...], "failed": [...], ...}``.

Run: ``nice -n 10 python3 bench/tagslam_suite.py [--root DIR] [--tests 1,2,8] [--timeout 900]``
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "fixtures"))

from paths import REALDATA

from vispose.tagslam.compare import compare_trajectories, load_reference_trajectories, map_frame_free
from vispose.tagslam.tagslam_config import load_tagslam_config
from vispose.tagslam.tum import load_tum


def _command(d: Path, out: Path) -> list[str]:
    cmd = [sys.executable, "-m", "vispose", "tagslam", "--tagslam-config", str(d / "tagslam.yaml")]
    cmd += ["--cameras", str(d / "cameras.yaml")]
    if (d / "camera_poses.yaml").is_file():
        cmd += ["--camera-poses", str(d / "camera_poses.yaml")]
    return [*cmd, "--bag", str(d / "tag_detections.bag.bz2"), "-o", str(out), "--quiet"]


def _summary_lines(stdout: str) -> list[str]:
    skip = ("ignored settings:", "wrote ")
    return [ln for ln in stdout.splitlines() if ln.strip() and not ln.startswith(skip)]


def _compare(d: Path, out: Path) -> tuple[dict[str, Any], bool]:
    align = map_frame_free(load_tagslam_config(d / "tagslam.yaml"))
    bodies: dict[str, Any] = {}
    ok = True
    for body, ref in sorted(load_reference_trajectories(d / "reference.bag.bz2").items()):
        path = out / f"trajectory_{body}.tum"
        ours = load_tum(path) if path.is_file() else {}
        cmp = compare_trajectories(ours, ref, align)
        bodies[body] = {**cmp.figures(), "passes": cmp.passes()}
        if not path.is_file():
            bodies[body]["missing"] = path.name
        ok = ok and cmp.passes()
    return bodies, ok and bool(bodies)


def run_test(d: Path, timeout: float) -> dict[str, Any]:
    """Run one test folder and compare it (module docstring)."""
    row: dict[str, Any] = {"test": d.name}
    with tempfile.TemporaryDirectory(prefix=f"suite_{d.name}_") as tmp:
        out = Path(tmp) / "out"
        t0 = time.perf_counter()
        try:
            proc = subprocess.run(_command(d, out), capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            row.update(rc=None, wall_s=round(time.perf_counter() - t0, 1), passes=False)
            row["error"] = f"timed out after {timeout:.0f} s"
            return row
        row.update(rc=proc.returncode, wall_s=round(time.perf_counter() - t0, 1))
        row["summary"] = _summary_lines(proc.stdout)
        if proc.returncode != 0:
            lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
            row["error"] = lines[-1] if lines else f"exit status {proc.returncode}"
        if not (d / "reference.bag.bz2").is_file():
            row["passes"] = None
            return row
        row["bodies"], ok = _compare(d, out)
        row["passes"] = ok and proc.returncode == 0
    return row


def pick_tests(root: Path, picked: str | None, need_reference: bool = False) -> list[Path]:
    """The suite's ``test_*`` folders under ``root`` by number (``picked``: "1,2", else all;
    ``need_reference``: only those with a ``reference.bag.bz2``); a picked one not there stops."""
    folders = sorted(
        (p for p in root.glob("test_*") if p.is_dir() and (not need_reference or (p / "reference.bag.bz2").is_file())),
        key=lambda p: int(p.name.split("_")[1]),
    )
    if picked:
        want = {f"test_{n.strip()}" for n in picked.split(",") if n.strip()}
        missing = want - {p.name for p in folders}
        if missing:
            what = " with a reference" if need_reference else ""
            raise SystemExit(f"no {', '.join(sorted(missing))}{what} under {root}")
        folders = [p for p in folders if p.name in want]
    return folders


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--root", type=Path, default=REALDATA / "tagslam_test", help="the suite folder (test_* inside)")
    ap.add_argument("--tests", help="comma-separated test numbers (default: all)")
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds per test")
    args = ap.parse_args()
    rows = []
    for d in pick_tests(args.root, args.tests):
        row = run_test(d, args.timeout)
        rows.append(row)
        print(json.dumps(row), flush=True)
    judged = [r for r in rows if r.get("passes") is not None]
    print(
        json.dumps(
            {
                "summary": True,
                "passed": [r["test"] for r in judged if r["passes"]],
                "failed": [r["test"] for r in judged if not r["passes"]],
                "timed_only": [r["test"] for r in rows if r.get("passes") is None],
                "wall_s": round(sum(r["wall_s"] for r in rows), 1),
            }
        )
    )


if __name__ == "__main__":
    main()
