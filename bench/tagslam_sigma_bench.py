"""How honest tag SLAM's per-frame position sigmas are where a pose rests on one tag. Prints ONE JSON line.

On the synthetic scene of ``tests/fixtures/ambiguity_fixtures.py`` (80 independent frames over 9
floor tags, about a fifth of them seeing a single tag; exact ground truth), per seed: the share
of posed frames whose true position error lies within 2 sigma, single-tag frames and the others,
with today's covariances (the other IPPE minimum mixed in, vispose/tagslam/ambiguity.py) and, in
the same run on the same observations, without that mixture (the baseline); the median
error/sigma and the median sigma of each. Target: >= 0.9 within 2 sigma, single-tag frames
included (issue #26).

    python3 bench/tagslam_sigma_bench.py [--seeds 8] [--frames 80]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "fixtures"))

from ambiguity_fixtures import solve_scene


def _figures(cov, single: bool) -> dict[str, float]:
    m = (cov.n_tags == 1) == single
    return {
        "frames": int(m.sum()),
        "within_2sigma": round(cov.within(2.0, single=single), 3),
        "median_error_over_sigma": round(float(np.median(cov.ratio[m])), 3),
        "median_sigma_mm": round(1e3 * float(np.median(cov.sigma_m[m])), 1),
        "max_error_mm": round(1e3 * float(np.max(cov.error_m[m])), 1),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--frames", type=int, default=80)
    args = ap.parse_args()
    per_seed: list[dict[str, object]] = []
    pooled: dict[bool, dict[str, list[bool]]] = {m: {"single": [], "several": []} for m in (True, False)}
    worst = 1.0
    cpu = {True: 0.0, False: 0.0}
    for seed in range(args.seeds):
        row: dict[str, object] = {"seed": seed}
        for mixture in (True, False):
            c0 = time.process_time()
            cov = solve_scene(seed, mixture=mixture, n=args.frames)
            cpu[mixture] += time.process_time() - c0
            key = "mixture" if mixture else "baseline"
            row[key] = {"single_tag": _figures(cov, True), "several_tags": _figures(cov, False)}
            worst = min(worst, cov.within(2.0, single=True)) if mixture else worst
            pooled[mixture]["single"].extend((cov.ratio[cov.n_tags == 1] <= 2.0).tolist())
            pooled[mixture]["several"].extend((cov.ratio[cov.n_tags > 1] <= 2.0).tolist())
        per_seed.append(row)
    out = {
        "bench": "tagslam_sigma",
        "seeds": args.seeds,
        "frames": args.frames,
        "target_within_2sigma": 0.9,
        "single_tag_within_2sigma": round(float(np.mean(pooled[True]["single"])), 3),
        "single_tag_within_2sigma_baseline": round(float(np.mean(pooled[False]["single"])), 3),
        "several_tags_within_2sigma": round(float(np.mean(pooled[True]["several"])), 3),
        "several_tags_within_2sigma_baseline": round(float(np.mean(pooled[False]["several"])), 3),
        "worst_seed_single_tag_within_2sigma": round(worst, 3),
        "solve_cpu_s": round(cpu[True], 2),
        "solve_cpu_s_baseline": round(cpu[False], 2),
        "per_seed": per_seed,
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
