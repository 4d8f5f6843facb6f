#!/usr/bin/env python3
"""Compare a PnP solver's results with PoseLib and with the oracle least-squares pose.

  python tools/pnp_oracle.py PROBLEMS RESULTS.jsonl [--shared ../shared]

PROBLEMS is a file written by `../shared/bench/pnp_problems.py gen`, RESULTS.jsonl the solver's output on
it (e.g. `renderloc bench pnp PROBLEMS > RESULTS.jsonl`). The oracle is the reprojection least squares
(OpenCV's solvePnPRefineLM from the ground truth) on the points within 4 px of their ground-truth
projection: with Gaussian pixel noise the maximum-likelihood pose given the true inliers. Prints the median
and mean camera-centre errors of the solver, PoseLib (run here, as the script's `ref` runs it) and the
oracle, and how far each one's centre error is from the oracle's, per problem, on average. Why: at 1 px noise a robust solver that
reaches the oracle can still have a higher median than PoseLib on one draw of 100 problems; this tells
"worse estimator" from "same estimator, other noise".
"""
import argparse, json, math, sys
from pathlib import Path

import numpy as np


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("problems")
    ap.add_argument("results")
    ap.add_argument("--shared", default=str(Path(__file__).resolve().parents[1] / ".." / "shared"))
    a = ap.parse_args()
    sys.path.insert(0, str(Path(a.shared) / "bench"))
    import cv2
    import pnp_problems as pp

    probs = pp.read_problems(a.problems)
    ours = [json.loads(l) for l in open(a.results) if l.strip().startswith("{")]
    if len(ours) != len(probs):
        sys.exit(f"{a.results}: {len(ours)} results for {len(probs)} problems")
    err = {"ours": [], "poselib": [], "oracle": []}
    for p, r in zip(probs, ours):
        c_gt = -p["R"].T @ p["t"]

        def centre_err(R, t):
            return float(np.linalg.norm(-R.T @ np.asarray(t, float).ravel() - c_gt))

        err["ours"].append(centre_err(pp.quat_to_rot(np.array(r["q"], float)), r["t"]) if r.get("ok") else math.inf)
        rp = pp.solve_poselib(p)
        err["poselib"].append(centre_err(pp.quat_to_rot(np.array(rp["q"], float)), rp["t"]))
        K = p["K"]
        xc = p["X"] @ p["R"].T + p["t"]
        uv = xc[:, :2] / xc[:, 2:] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
        m = np.linalg.norm(uv - p["uv"], axis=1) < pp.RANSAC_THRESHOLD_PX
        rv, _ = cv2.Rodrigues(p["R"])
        crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-12)
        rv, tv = cv2.solvePnPRefineLM(p["X"][m], p["uv"][m], K, None, rv, p["t"].reshape(3, 1).copy(), crit)
        err["oracle"].append(centre_err(cv2.Rodrigues(rv)[0], tv))
    e = {k: np.array(v) for k, v in err.items()}
    print("median centre error mm: " + ", ".join(f"{k} {1e3 * np.median(v):.4f}" for k, v in e.items()))
    print("mean centre error mm:   " + ", ".join(f"{k} {1e3 * np.mean(v):.4f}" for k, v in e.items()))
    print(f"mean |error − oracle's| mm: ours {1e3 * np.mean(abs(e['ours'] - e['oracle'])):.4f}, "
          f"poselib {1e3 * np.mean(abs(e['poselib'] - e['oracle'])):.4f}; "
          f"ours below poselib on {100 * np.mean(e['ours'] < e['poselib']):.0f} % of problems")


if __name__ == "__main__":
    main()
