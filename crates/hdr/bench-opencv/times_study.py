"""What each set of exposure times gives a merge, case by case: the true
times, the nominal ones, and the true ones less their part linear in ln t
(the most an 8-bit bracket can know: a curve and times fit 8-bit data
equally well after g -> a g, ln t -> a ln t), each merged with the true
curve and with the case's own calibrated curve.

Run after bench.py has written the cases (it reuses their files, curves and
the hdr binary), e.g.

    target/bench-opencv/venv/bin/python crates/hdr/bench-opencv/times_study.py \\
        --hdr target/release/hdr --out target/bench-opencv/cases 25 34 58 109

Prints, per case and curve, the median and 90th-percentile relative error
(graded as bench.py grades).
"""

import argparse
import os
import subprocess
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import bench  # noqa: E402
import camera  # noqa: E402
import exr  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--hdr", required=True, help="the hdr binary")
    ap.add_argument("--out", required=True, help="bench.py's work folder")
    ap.add_argument("cases", nargs="+", type=int)
    args = ap.parse_args()
    x = np.log2(camera.NOMINAL)
    for i in args.cases:
        d = os.path.join(args.out, f"case{i:03d}")
        params = camera.case(i)
        radiance, true_t, files = camera.render(params, d)
        mask = camera.seen_mask(params, radiance, true_t)
        errors = np.log2(np.array(true_t) / np.array(camera.NOMINAL))
        line = np.polyval(np.polyfit(x, errors, 1), x)
        bench.oracle_curve(f"{d}/oracle.json", params["response"])
        for curve in ("oracle.json", "cam.json"):
            row = []
            for name, stops in (("true", errors), ("nominal", 0 * errors),
                                ("true less its line", errors - line)):
                t = np.array(camera.NOMINAL) * 2.0 ** stops
                out = f"{d}/study.exr"
                subprocess.run(
                    [args.hdr, "merge", "--nominal", "--times",
                     ",".join(repr(float(v)) for v in t), "--out", out,
                     "--curve", f"{d}/{curve}"] + files,
                    check=True, capture_output=True)
                img, _ = exr.read(out)
                med, p90 = bench.grade(img, radiance, mask)
                row.append(f"{name} {100 * med:.2f} / {100 * p90:.2f} %")
            print(f"case {i:3d} {params['shutter']:7s} curve {curve:11s} " + "; ".join(row))


if __name__ == "__main__":
    main()
