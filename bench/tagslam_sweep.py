"""A robustness sweep over TagSLAM's regression tests: config variants the held-out tests plausibly use.

For every ``test_*`` folder of the suite (``bench/tagslam_suite.py``; ``--tests 1,2`` picks some) it
runs the test's own command once (``base``) and then once per variant: the test's ``tagslam.yaml``,
``cameras.yaml`` and ``camera_poses.yaml`` read with PyYAML, changed as data (``CASES`` below) and
written to a temporary folder (the shared files are never touched), the command of issue #26's
done-when run on them. Each case is judged against TagSLAM's reference trajectories
(``vispose.tagslam.compare``; rigidly aligned where the variant's config has no body pose prior):

* ``crash``: the run printed a Python traceback or ``internal error:`` (always a finding);
* ``refused``: exit status != 0 without one (``error``: its last stderr line);
* ``pass`` / ``fail``: it ran; ``fail`` when a reference body is posed at < 98 % of its stamps or its
  median is above 10 mm / 0.5 deg.

``expect`` says what TagSLAM's reference can judge: ``same`` where the variant describes the same
problem (a synonym, a no-op, extrinsics to calibrate, a weak prior, another anchor), so ``fail`` there
is a regression; ``info`` where it changes the problem (a tag ignored, a camera left out, amnesia), so
only a crash, a refusal or a silent drop counts. Every ran case also gets ``silent``: the
observations the summary says it did not use (``observations used U of N``) with no line giving a
reason. One JSON line per case, then ``{"summary": true, ...}`` with the counts and the findings.

Run: ``nice -n 10 python3 bench/tagslam_sweep.py [--root DIR] [--tests 1,2] [--cases a,b] [--timeout 300]``
"""

from __future__ import annotations

import argparse
import copy
import json
import re
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "fixtures"))

from paths import REALDATA
from tagslam_suite import pick_tests

from vispose.tagslam.compare import compare_trajectories, load_reference_trajectories
from vispose.tagslam.tum import load_tum

Doc = dict[str, Any]


@dataclass
class Inputs:
    """One test's files as data, and what the base run taught (the most-seen tag)."""

    config: Doc
    cameras: Doc
    poses: Doc | None
    args: list[str]
    most_seen_tag: int | None = None


def bodies_of(cfg: Doc) -> list[tuple[str, Doc]]:
    return [(name, body) for entry in cfg["bodies"] for name, body in entry.items()]


def _static_with_pose(cfg: Doc) -> list[tuple[str, Doc]]:
    return [(n, b) for n, b in bodies_of(cfg) if b.get("is_static") and "pose" in b]


def _moving(cfg: Doc) -> list[tuple[str, Doc]]:
    return [(n, b) for n, b in bodies_of(cfg) if not b.get("is_static")]


def _params(cfg: Doc) -> Doc:
    params: Doc = cfg.setdefault("tagslam_parameters", {})
    return params


# A case: change ``Inputs`` in place; return False where it does not apply to the test.
Change = Callable[[Inputs], bool]


def no_camera_poses(x: Inputs) -> bool:
    had = x.poses is not None
    x.poses = None
    return had


def partial_camera_poses(x: Inputs) -> bool:
    if x.poses is None or len(x.poses) < 2:
        return False
    first = sorted(x.poses)[0]
    x.poses = {first: x.poses[first]}
    return True


def approximate_sync(x: Inputs) -> bool:
    if _params(x.config).get("use_approximate_sync"):
        return False
    _params(x.config)["use_approximate_sync"] = True
    return True


def amnesia(x: Inputs) -> bool:
    if x.config.get("amnesia"):
        return False
    x.config["amnesia"] = True
    return True


def no_default_body(x: Inputs) -> bool:
    return x.config.pop("default_body", None) is not None


def default_to_other_body(x: Inputs) -> bool:
    """default_body names a moving body (new tags join it) instead of the static map."""
    current = x.config.get("default_body")
    moving = [n for n, _ in _moving(x.config) if n != current]
    if current is None or not moving:
        return False
    x.config["default_body"] = moving[0]
    return True


def tags_to_default(x: Inputs) -> bool:
    """The default body's tags without a pose prior leave its list: it discovers them itself."""
    name = x.config.get("default_body")
    for n, body in bodies_of(x.config):
        tags = body.get("tags") or []
        if n == name and any("pose" not in t for t in tags):
            body["tags"] = [t for t in tags if "pose" in t]
            return True
        if n == name and len(tags) > 1:  # every tag has a prior: keep the first one only
            body["tags"] = tags[:1]
            return True
    return False


def no_body_pose(x: Inputs) -> bool:
    """The static bodies' pose priors removed: the map is held by the tags' priors (aligned)."""
    found = _static_with_pose(x.config)
    for _, body in found:
        del body["pose"]
    return bool(found)


def _owner(cfg: Doc, tag: int) -> Doc | None:
    """The body listing ``tag`` (its tags, or its board's id range), else the default body."""
    for _, body in bodies_of(cfg):
        board = body.get("board") or {}
        first = board.get("tag_start_id")
        if any(t.get("id") == tag for t in body.get("tags") or []):
            return body
        if first is not None and first <= tag < first + board.get("tag_rows", 0) * board.get("tag_columns", 0):
            return body
    named = [b for n, b in bodies_of(cfg) if n == cfg.get("default_body")]
    return named[0] if named else None


def ignore_most_seen(x: Inputs) -> bool:
    """The most-seen tag in its body's ignore_tags (TagSLAM's way to leave a moved tag out)."""
    body = None if x.most_seen_tag is None else _owner(x.config, x.most_seen_tag)
    if body is None:
        return False
    body["ignore_tags"] = [*(body.get("ignore_tags") or []), x.most_seen_tag]
    return True


def squash_remap_noop(x: Inputs) -> bool:
    """A camera-wide squash and a remap of ids the bag does not hold: nothing may change."""
    camera = sorted(x.cameras)[0]
    x.config["squash"] = [*(x.config.get("squash") or []), {"camera": camera, "tags": [4093]}]
    remap = {"id": 4094, "remaps": [{"remap_id": 4095, "camera": camera, "start_time": 0, "end_time": 1e10}]}
    x.config["tag_id_remap"] = [*(x.config.get("tag_id_remap") or []), remap]
    return True


def squash_most_seen(x: Inputs) -> bool:
    if x.most_seen_tag is None:
        return False
    x.config["squash"] = [*(x.config.get("squash") or []), {"camera": sorted(x.cameras)[0], "tags": [x.most_seen_tag]}]
    return True


def _set_param(key: str, value: float) -> Change:
    def change(x: Inputs) -> bool:
        if _params(x.config).get(key) == value:
            return False
        _params(x.config)[key] = value
        return True

    return change


def fake_odom(x: Inputs) -> bool:
    moving = [b for _, b in _moving(x.config) if "fake_odom_translation_noise" not in b and "odom_topic" not in b]
    for body in moving:
        body["fake_odom_translation_noise"] = 0.2
        body["fake_odom_rotation_noise"] = 0.2
    return bool(moving)


def _odom_noise(values: Doc) -> Change:
    def change(x: Inputs) -> bool:
        odom = [b for _, b in _moving(x.config) if "odom_topic" in b]
        for body in odom:
            body.update(values)
        return bool(odom)

    return change


SYNONYMS = {"radtan": "plumb_bob", "plumb_bob": "radtan", "equidistant": "equidistant"}


def distortion_synonym(x: Inputs) -> bool:
    """radtan <-> plumb_bob, and a radtan's fifth coefficient (k3 = 0) dropped or added."""
    changed = False
    for cam in x.cameras.values():
        model = cam.get("distortion_model")
        if model in ("radtan", "plumb_bob"):
            cam["distortion_model"] = SYNONYMS[model]
            coeffs = list(cam["distortion_coeffs"])
            if len(coeffs) == 5 and coeffs[4] == 0:
                cam["distortion_coeffs"] = coeffs[:4]
            elif len(coeffs) == 4:
                cam["distortion_coeffs"] = [*coeffs, 0.0]
            changed = True
    return changed


def camera_subset(x: Inputs) -> bool:
    if len(x.cameras) < 2:
        return False
    x.args += ["--camera-name", sorted(x.cameras)[0]]
    return True


#: name -> (change, expect)
CASES: dict[str, tuple[Change, str]] = {
    "no_camera_poses": (no_camera_poses, "same"),
    "partial_camera_poses": (partial_camera_poses, "same"),
    "approximate_sync": (approximate_sync, "same"),
    "amnesia": (amnesia, "info"),
    "no_default_body": (no_default_body, "info"),
    "default_to_other_body": (default_to_other_body, "info"),
    "tags_to_default": (tags_to_default, "same"),
    "no_body_pose": (no_body_pose, "same"),
    "ignore_most_seen": (ignore_most_seen, "info"),
    "squash_remap_noop": (squash_remap_noop, "same"),
    "squash_most_seen": (squash_most_seen, "info"),
    "min_tag_area_100": (_set_param("minimum_tag_area", 100.0), "same"),
    "min_tag_area_3000": (_set_param("minimum_tag_area", 3000.0), "info"),
    "max_subgraph_error_5": (_set_param("max_subgraph_error", 5.0), "info"),
    "max_subgraph_error_500": (_set_param("max_subgraph_error", 500.0), "same"),
    "fake_odom": (fake_odom, "same"),
    "odom_fixed_noise": (_odom_noise({"odom_translation_noise": 0.01, "odom_rotation_noise": 0.01}), "info"),
    "odom_acceleration_x4": (_odom_noise({"odom_acceleration": 20.0, "odom_angular_acceleration": 20.0}), "info"),
    "distortion_synonym": (distortion_synonym, "same"),
    "camera_subset": (camera_subset, "info"),
}


def load_inputs(d: Path) -> Inputs:
    poses = d / "camera_poses.yaml"
    return Inputs(
        yaml.safe_load((d / "tagslam.yaml").read_text()),
        yaml.safe_load((d / "cameras.yaml").read_text()),
        yaml.safe_load(poses.read_text()) if poses.is_file() else None,
        [],
    )


def _write(x: Inputs, d: Path, folder: Path) -> list[str]:
    folder.mkdir(parents=True)
    cmd = [sys.executable, "-m", "vispose", "tagslam"]
    for name, doc in (("tagslam.yaml", x.config), ("cameras.yaml", x.cameras), ("camera_poses.yaml", x.poses)):
        if doc is None:
            continue
        (folder / name).write_text(yaml.safe_dump(doc, sort_keys=False))
        flag = {"tagslam.yaml": "--tagslam-config", "cameras.yaml": "--cameras"}.get(name, "--camera-poses")
        cmd += [flag, str(folder / name)]
    return [*cmd, "--bag", str(d / "tag_detections.bag.bz2"), "-o", str(folder / "out"), "--quiet", *x.args]


USED = re.compile(r"observations used (\d+) of (\d+)")


def _silent(stdout: str) -> int | None:
    """Observations the summary says were not used with no line naming a reason (dropped/thrown)."""
    m = USED.search(stdout)
    if m is None:
        return None
    unused = int(m.group(2)) - int(m.group(1))
    reasons = ("dropped", "thrown away", "rejected", "not used:", "left out")
    explained = any(r in ln for ln in stdout.splitlines() for r in reasons if not ln.startswith("observations used"))
    return unused if unused and not explained else 0


def _cameras_float(x: Inputs) -> bool:
    """Static cameras none of which has an extrinsic: nothing ties them (nor the bodies they
    watch) to the map, so the trajectories are judged up to a rigid motion."""
    static = {n for n, b in bodies_of(x.config) if b.get("is_static")}
    rigs = {cam.get("rig_body") for cam in x.cameras.values()}
    return rigs <= static and not x.poses


def _judge(d: Path, out: Path, align: bool) -> tuple[dict[str, Any], bool]:
    bodies: dict[str, Any] = {}
    ok = True
    for body, ref in sorted(load_reference_trajectories(d / "reference.bag.bz2").items()):
        path = out / f"trajectory_{body}.tum"
        cmp = compare_trajectories(load_tum(path) if path.is_file() else {}, ref, align)
        fig = cmp.figures()
        bodies[body] = {k: fig[k] for k in ("posed_pct", "pos_median_mm", "ang_median_deg", "aligned")}
        ok = ok and cmp.passes()
    return bodies, ok and bool(bodies)


def _most_seen(out: Path) -> int | None:
    corners = out / "tag_corners.txt"
    if not corners.is_file():
        return None
    counts = Counter(line.split()[1] for line in corners.read_text().splitlines() if line.strip())
    return int(counts.most_common(1)[0][0]) if counts else None


def run_case(d: Path, name: str, x: Inputs, expect: str, tmp: Path, timeout: float) -> dict[str, Any]:
    """Run one variant of test folder ``d`` and judge it (module docstring)."""
    row: dict[str, Any] = {"test": d.name, "case": name, "expect": expect}
    folder = tmp / name
    cmd = _write(x, d, folder)
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {**row, "outcome": "timeout", "wall_s": round(time.perf_counter() - t0, 1)}
    row["wall_s"] = round(time.perf_counter() - t0, 1)
    if proc.returncode != 0:
        lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
        crashed = "Traceback (most recent call last)" in proc.stderr or "internal error:" in proc.stderr
        row["outcome"] = "crash" if crashed else "refused"
        row["error"] = lines[-1] if lines else f"exit status {proc.returncode}"
        return row
    row["silent"] = _silent(proc.stdout)
    # aligned where the config leaves the map frame free: no body pose prior, static cameras with
    # no extrinsic, or (the run says so) no seen tag with a known pose
    align = (
        all("pose" not in b for _, b in bodies_of(x.config)) or _cameras_float(x) or "map frame: free" in proc.stdout
    )
    row["bodies"], ok = _judge(d, folder / "out", align)
    row["outcome"] = "pass" if ok else "fail"
    if name == "base":
        x.most_seen_tag = _most_seen(folder / "out")
    return row


def finding(row: dict[str, Any]) -> bool:
    """A crash or timeout anywhere; a refusal or fail where the problem is the same; a silent drop."""
    if row["outcome"] in ("crash", "timeout") or row.get("silent"):
        return True
    return row["expect"] == "same" and row["outcome"] in ("refused", "fail")


def sweep_test(d: Path, cases: list[str], timeout: float) -> list[dict[str, Any]]:
    rows = []
    base = load_inputs(d)
    with tempfile.TemporaryDirectory(prefix=f"sweep_{d.name}_") as tmp:
        rows.append(run_case(d, "base", base, "same", Path(tmp), timeout))
        for name in cases:
            change, expect = CASES[name]
            x = copy.deepcopy(base)
            if change(x):
                rows.append(run_case(d, name, x, expect, Path(tmp), timeout))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--root", type=Path, default=REALDATA / "tagslam_test", help="the suite folder (test_* inside)")
    ap.add_argument("--tests", help="comma-separated test numbers (default: every test with a reference)")
    ap.add_argument("--cases", help="comma-separated case names (default: all): " + ", ".join(CASES))
    ap.add_argument("--timeout", type=float, default=300.0, help="seconds per run")
    args = ap.parse_args()
    cases = [c.strip() for c in args.cases.split(",")] if args.cases else list(CASES)
    unknown = [c for c in cases if c not in CASES]
    if unknown:
        raise SystemExit(f"unknown case(s) {', '.join(unknown)}; known: {', '.join(CASES)}")
    rows = []
    for d in pick_tests(args.root, args.tests, need_reference=True):
        for row in sweep_test(d, cases, args.timeout):
            rows.append(row)
            print(json.dumps(row), flush=True)
    outcomes = Counter(r["outcome"] for r in rows)
    findings = [f"{r['test']}:{r['case']}:{r['outcome']}" for r in rows if finding(r)]
    total = round(sum(r["wall_s"] for r in rows), 1)
    print(json.dumps({"summary": True, "runs": len(rows), **outcomes, "findings": findings, "wall_s": total}))


if __name__ == "__main__":
    main()
