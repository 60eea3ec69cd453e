#!/usr/bin/env python3
"""The plain-OpenCV reference on a real nadir flight, scored the way `vouch eval` scores.

ORB with 4000 features on the full-size gray frames, cross-checked brute-force Hamming matches,
a RANSAC homography (3 px), at least 15 inliers; the displacement is the image centre's shift
through the homography times height / focal, turned into north/east by the earlier frame's
logged heading (image up = the heading, as `vouch eval` predicts the shift). No attitude
compensation, no tuning. Pairs, the overlap rule (GPS-predicted shift at most 0.8 of the frame)
and the error figures are vouch eval's, so the two are compared on the same pairs and the same
metric:

    python3 scripts/survey-reference.py ../shared/data/real/seneca_swinglet [--json]

Needs `pip install "opencv-python-headless<5" numpy`.
"""
import csv
import json
import math
import statistics
import sys
import time

import cv2
import numpy as np

EARTH_RADIUS_M = 6378137.0
OVERLAP_SHIFT = 0.8
MIN_INLIERS = 15


def height(r):
    rng = r.get("range_m") or ""
    return float(rng) if rng.strip() and float(rng) > 0 else float(r["rel_alt_m"])


def local_ne(r, lat0, lon0):
    n = math.radians(float(r["lat_deg"]) - lat0) * EARTH_RADIUS_M
    e = math.radians(float(r["lon_deg"]) - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
    return np.array([n, e])


def yaw(r):
    for k in ("flight_yaw_deg", "gimbal_yaw_deg"):
        if (r.get(k) or "").strip():
            return math.radians(float(r[k]))
    return 0.0


def percentile(v, q):
    v = sorted(v)
    if not v:
        return None
    x = q * (len(v) - 1)
    i = int(math.floor(x))
    j = min(i + 1, len(v) - 1)
    return v[i] + (v[j] - v[i]) * (x - i)


def main():
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    if len(args) != 1:
        sys.exit(__doc__)
    d = args[0]
    rows = list(csv.DictReader(open(f"{d}/frames.csv")))
    lat0, lon0 = float(rows[0]["lat_deg"]), float(rows[0]["lon_deg"])
    orb = cv2.ORB_create(4000)
    bf = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True)
    cv2.setNumThreads(1)

    def features(r):
        img = cv2.imread(f"{d}/images/{r['file']}", cv2.IMREAD_GRAYSCALE)
        if img is None:
            sys.exit(f"cannot read images/{r['file']}")
        k, desc = orb.detectAndCompute(img, None)
        return k, desc, img.shape

    prev = features(rows[0])
    overlapping = estimated = 0
    rel, length, direction, ms = [], [], [], []
    for a, b in zip(rows, rows[1:]):
        t0 = time.perf_counter()
        cur = features(b)
        (ka, da, shape), (kb, db, _) = prev, cur
        prev = cur
        gps = local_ne(b, lat0, lon0) - local_ne(a, lat0, lon0)
        psi = yaw(a)
        along = math.cos(psi) * gps[0] + math.sin(psi) * gps[1]
        across = -math.sin(psi) * gps[0] + math.cos(psi) * gps[1]
        f, h = float(a["focal_px"]), height(a)
        shift = max(abs(across) * f / h / shape[1], abs(along) * f / h / shape[0])
        v = None
        if da is not None and db is not None:
            m = bf.match(da, db)
            if len(m) >= 8:
                pa = np.float32([ka[x.queryIdx].pt for x in m])
                pb = np.float32([kb[x.trainIdx].pt for x in m])
                H, mask = cv2.findHomography(pa, pb, cv2.RANSAC, 3.0)
                if H is not None and int(mask.sum()) >= MIN_INLIERS:
                    c = np.array([shape[1] / 2, shape[0] / 2, 1.0])
                    p = H @ c
                    s = p[:2] / p[2] - c[:2]
                    # the scene moves down the image when the camera moves forward (image up)
                    fwd, right = s[1] * h / f, -s[0] * h / f
                    v = np.array(
                        [fwd * math.cos(psi) - right * math.sin(psi),
                         fwd * math.sin(psi) + right * math.cos(psi)]
                    )
        ms.append((time.perf_counter() - t0) * 1e3)
        if shift > OVERLAP_SHIFT:
            continue
        overlapping += 1
        g = float(np.linalg.norm(gps))
        if v is None or g <= 0:
            continue
        estimated += 1
        rel.append(float(np.linalg.norm(v - gps)) / g * 100)
        length.append(abs(float(np.linalg.norm(v)) - g) / g * 100)
        ang = math.atan2(gps[0] * v[1] - gps[1] * v[0], float(gps @ v))
        direction.append(abs(math.degrees(ang)))
    out = {
        "pairs": len(rows) - 1,
        "pairs_overlapping": overlapping,
        "estimated_overlapping": estimated,
        "median_rel_error_pct": percentile(rel, 0.5),
        "p90_rel_error_pct": percentile(rel, 0.9),
        "median_length_error_pct": percentile(length, 0.5),
        "median_direction_error_deg": percentile(direction, 0.5),
        "ms_per_pair_median": percentile(ms, 0.5),
    }
    if "--json" in sys.argv:
        print(json.dumps(out, indent=2))
        return
    print(f"plain OpenCV (ORB-4000 + cross-checked BF + RANSAC homography), {d}")
    print(f"  estimated {estimated} of {overlapping} overlapping pairs ({len(rows) - 1} in all)")
    for k in ("median_rel_error_pct", "p90_rel_error_pct", "median_length_error_pct",
              "median_direction_error_deg", "ms_per_pair_median"):
        print(f"  {k}: {out[k]:.1f}" if out[k] is not None else f"  {k}: none")


if __name__ == "__main__":
    main()
