"""`hdr` against OpenCV (CalibrateDebevec + MergeDebevec) and an oracle on
the independent camera family of camera.py.

Per case: render a 7-JPEG bracket; run `hdr calibrate` + `hdr merge` the
documented way (and `--nominal` with the same curve); run OpenCV on the same
files with the same nominal times; run the oracle (`hdr merge` with the true
curve and the true times: the floor that JPEG noise leaves). Grade each by
the relative error after one scale per channel over the pixels some shot saw
well exposed. Prints one row per case and a summary; writes results.json.
"""

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import camera  # noqa: E402
import exr  # noqa: E402

import cv2  # noqa: E402


def grade(est, truth, mask):
    """(median, 90th percentile) relative error after one scale per channel."""
    errs = []
    for c in range(3):
        e, t = est[..., c][mask].astype(np.float64), truth[..., c][mask]
        ok = np.isfinite(e) & (e > 0)
        if ok.sum() < 0.5 * len(e):
            return float("inf"), float("inf")
        s = np.median(t[ok] / e[ok])
        errs.append(np.abs(np.where(ok, s * e, 0.0) - t) / t)
    errs = np.concatenate(errs)
    return float(np.median(errs)), float(np.percentile(errs, 90))


def run(cmd):
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True)
    dt = time.perf_counter() - t0
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)}\n{p.stderr[-2000:]}")
    return dt, p.stderr


def oracle_curve(path, name):
    tables = camera.inverse_tables(name)
    ch = {}
    for c, key in enumerate("RGB"):
        g = np.log(tables[c])
        ch[key] = [float(v) for v in g - g[-1]]
    doc = {
        "format": "hdr-response-curve", "version": 1, "id": f"oracle-{name}",
        "method": "given", "channels": ch,
        "observed": {k: [1] * 256 for k in "RGB"},
    }
    with open(path, "w") as f:
        json.dump(doc, f)


def opencv_merge(files):
    t0 = time.perf_counter()
    imgs = [cv2.imread(f, cv2.IMREAD_COLOR) for f in files]
    times = np.array(camera.NOMINAL, dtype=np.float32)
    resp = cv2.createCalibrateDebevec().process(imgs, times)
    out = cv2.createMergeDebevec().process(imgs, times, resp)
    dt = time.perf_counter() - t0
    return out[..., ::-1], dt


def one_case(i, hdr_bin, root, cal_args=()):
    params = camera.case(i)
    d = os.path.join(root, f"case{i:03d}")
    os.makedirs(d, exist_ok=True)
    radiance, true_t, files = camera.render(params, d)
    mask = camera.seen_mask(params, radiance, true_t)
    cam = os.path.join(d, "cam.json")
    t_cal, _ = run([hdr_bin, "calibrate", "--out", cam, *cal_args] + files)
    t_merge, log = run([hdr_bin, "merge", "--out", f"{d}/ours.exr", "--curve", cam] + files)
    run([hdr_bin, "merge", "--nominal", "--out", f"{d}/nominal.exr", "--curve", cam] + files)
    oracle_curve(f"{d}/oracle.json", params["response"])
    times = ",".join(repr(float(t)) for t in true_t)
    run([hdr_bin, "merge", "--nominal", "--times", times, "--out", f"{d}/oracle.exr",
         "--curve", f"{d}/oracle.json"] + files)
    ours, meta = exr.read(f"{d}/ours.exr")
    nominal, _ = exr.read(f"{d}/nominal.exr")
    oracle, _ = exr.read(f"{d}/oracle.exr")
    ocv, t_ocv = opencv_merge(files)
    row = dict(params)
    row["n_seen"] = int(mask.sum())
    for name, img in [("ours", ours), ("nominal", nominal), ("oracle", oracle), ("opencv", ocv)]:
        row[name] = grade(img, radiance, mask)
        row[name + "_finite"] = bool(np.isfinite(img).all())
    row["t_ours"] = t_cal + t_merge
    row["t_opencv"] = t_ocv
    row["true_stops"] = [float(np.log2(t / n)) for t, n in zip(true_t, camera.NOMINAL)]
    row["decision"] = meta.get("hdr.exposure_decision", "")
    row["corrections"] = meta.get("hdr.exposure_corrections_stops", "")
    return row


def summary(rows):
    r_cv = np.array([r["ours"][0] / r["opencv"][0] for r in rows])
    r_or = np.array([r["ours"][0] / r["oracle"][0] for r in rows])
    r_nom = np.array([r["ours"][0] / r["nominal"][0] - 1 for r in rows])
    finite = all(r["ours_finite"] and r["nominal_finite"] for r in rows)
    print()
    print(f"cases: {len(rows)}")
    print(f"ours / OpenCV median error: median {np.median(r_cv):.3f}, worst {r_cv.max():.3f} "
          f"(case {rows[int(r_cv.argmax())]['id']}), cases above 1: {(r_cv > 1).sum()}")
    print(f"ours / oracle median error: median {np.median(r_or):.3f}, worst {r_or.max():.3f} "
          f"(case {rows[int(r_or.argmax())]['id']}), cases above 1.25: {(r_or > 1.25).sum()}")
    print(f"ratio estimation vs nominal times: worst {100 * r_nom.max():+.2f} % "
          f"(case {rows[int(r_nom.argmax())]['id']}), cases worse than +2 %: {(r_nom > 0.02).sum()}")
    print(f"median error over cases: ours {100 * np.median([r['ours'][0] for r in rows]):.2f} %, "
          f"OpenCV {100 * np.median([r['opencv'][0] for r in rows]):.2f} %, "
          f"oracle {100 * np.median([r['oracle'][0] for r in rows]):.2f} %")
    print(f"time per case (calibrate + merge): ours median {np.median([r['t_ours'] for r in rows]):.3f} s, "
          f"OpenCV median {np.median([r['t_opencv'] for r in rows]):.3f} s")
    print(f"all outputs finite: {finite}")
    groups = {}
    for key in ("response", "scene", "shutter"):
        for r, q in zip(rows, r_cv):
            groups.setdefault((key, r[key]), []).append((q, r["ours"][0] / r["oracle"][0]))
    print("\nby group: median ours/OpenCV, worst ours/OpenCV, worst ours/oracle")
    for (key, val), v in sorted(groups.items()):
        a = np.array(v)
        print(f"  {key:9s} {val:19s} {np.median(a[:, 0]):6.3f} {a[:, 0].max():6.3f} {a[:, 1].max():6.3f}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--hdr", required=True, help="the hdr binary")
    ap.add_argument("--out", required=True, help="work folder")
    ap.add_argument("--cases", default="0-119", help="`A-B` or a comma list")
    ap.add_argument("--subset", choices=["all", "even", "odd"], default="all")
    ap.add_argument("--calibrate-args", default="", help="extra `hdr calibrate` options")
    args = ap.parse_args()
    if "-" in args.cases:
        a, b = map(int, args.cases.split("-"))
        ids = list(range(a, b + 1))
    else:
        ids = [int(x) for x in args.cases.split(",")]
    if args.subset != "all":
        ids = [i for i in ids if i % 2 == (0 if args.subset == "even" else 1)]
    os.makedirs(args.out, exist_ok=True)
    print("case response            scene     shutter q   noise | median err %: ours  nominal oracle opencv "
          "| p90 %: ours  opencv | ours/cv ours/or | t ours  t cv")
    rows = []
    for i in ids:
        r = one_case(i, args.hdr, args.out, args.calibrate_args.split())
        rows.append(r)
        print(f"{i:4d} {r['response']:18s} {r['scene']:9s} {r['shutter']:7s} {r['quality']:3d} {r['noise']:5d} | "
              f"{100 * r['ours'][0]:16.2f} {100 * r['nominal'][0]:7.2f} {100 * r['oracle'][0]:6.2f} "
              f"{100 * r['opencv'][0]:6.2f} | {100 * r['ours'][1]:11.2f} {100 * r['opencv'][1]:7.2f} | "
              f"{r['ours'][0] / r['opencv'][0]:7.3f} {r['ours'][0] / r['oracle'][0]:7.3f} | "
              f"{r['t_ours']:6.3f} {r['t_opencv']:5.3f}", flush=True)
    with open(os.path.join(args.out, "results.json"), "w") as f:
        json.dump(rows, f, indent=1)
    summary(rows)


if __name__ == "__main__":
    main()
