#!/usr/bin/env python3
"""vouch's front end beside the pipeline a user writes with plain OpenCV, on the same frames in
the same run, one OpenCV thread each.

    scripts/bench-frontend.py --make-frames out/bench-frames      # 40 1080p frames from a photo
    scripts/bench-frontend.py out/bench-frames                    # the comparison

The peer: Shi-Tomasi corners (GFTT, 300) detected on every earlier frame at full size, pyramidal
KLT (21 px window, 3 levels) into the later one, RANSAC homography (2 px). vouch's: `vouch bench
frontend --frames DIR --json` (its default configuration). Needs opencv-python (< 5) for the
peer and the frame maker; `vouch` from target/release or PATH.
"""
import argparse
import json
import math
import os
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PHOTO = ROOT.parent / "shared/data/textures/caliterra_IMG_9400.jpg"


def cv():
    try:
        import cv2  # noqa: PLC0415
    except ImportError:
        sys.exit("bench-frontend: needs opencv-python (pip install 'opencv-python-headless<5')")
    return cv2


def make_frames(out: Path, photo: Path, n: int) -> None:
    """n 1920x1080 views of the photo along a smooth path: 12 px per frame east, 5 px north, the
    heading turning 0.3 degrees per frame (a nadir camera over flat ground)."""
    cv2 = cv()
    img = cv2.imread(str(photo), cv2.IMREAD_COLOR)
    if img is None:
        sys.exit(f"bench-frontend: cannot read {photo}")
    out.mkdir(parents=True, exist_ok=True)
    h, w = img.shape[:2]
    truth = []
    for k in range(n):
        cx, cy = w / 2 - 300 + 12 * k, h / 2 + 100 - 5 * k
        a = math.radians(0.3 * k)
        # the frame's pixel (u, v) comes from the photo at centre + R(a)·(u − 960, v − 540)
        m = [
            [math.cos(a), -math.sin(a), cx - 960 * math.cos(a) + 540 * math.sin(a)],
            [math.sin(a), math.cos(a), cy - 960 * math.sin(a) - 540 * math.cos(a)],
        ]
        import numpy as np  # noqa: PLC0415

        frame = cv2.warpAffine(img, np.array(m), (1920, 1080), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
        cv2.imwrite(str(out / f"frame_{k:03d}.png"), frame)
        truth.append(m)
    # the true motion: each frame's pixel -> photo pixel map, for the disparity error
    (out / "motion.json").write_text(json.dumps({"frame_to_photo": truth}))
    print(f"bench-frontend: wrote {n} frames and motion.json to {out}")


def true_pair_map(motion: list, i: int, j: int):
    """The 3x3 map from frame i's pixels to frame j's (both frame-to-photo maps are rigid)."""
    import numpy as np  # noqa: PLC0415

    def full(m):
        return np.vstack([np.array(m, dtype=float), [0.0, 0.0, 1.0]])

    return np.linalg.inv(full(motion[j])) @ full(motion[i])


def disparity_error(h, t, w: int, hgt: int) -> float:
    """RMS distance (px) between where homography h and the true map t send a 16x9 grid of
    the earlier frame's pixels: the error of the measured image motion."""
    import numpy as np  # noqa: PLC0415

    xs, ys = np.meshgrid(np.linspace(0.05 * w, 0.95 * w, 16), np.linspace(0.05 * hgt, 0.95 * hgt, 9))
    g = np.stack([xs.ravel(), ys.ravel(), np.ones(xs.size)])
    a, b = np.asarray(h, dtype=float) @ g, t @ g
    d = a[:2] / a[2] - b[:2] / b[2]
    return float(np.sqrt((d**2).sum(axis=0).mean()))


def peer(frames: list, passes: int) -> dict:
    cv2 = cv()
    cv2.setNumThreads(1)
    gray = [cv2.imread(str(f), cv2.IMREAD_GRAYSCALE) for f in frames]
    times, failed, hs = [], 0, {}
    for p in range(passes):
        for k, (a, b) in enumerate(zip(gray, gray[1:])):
            t0 = time.perf_counter()
            pts = cv2.goodFeaturesToTrack(a, 300, 0.01, 8)
            ok = pts is not None and len(pts) >= 12
            if ok:
                nxt, st, _ = cv2.calcOpticalFlowPyrLK(a, b, pts, None, winSize=(21, 21), maxLevel=3)
                good = st.ravel() == 1
                ok = good.sum() >= 12
                if ok:
                    hmat, mask = cv2.findHomography(pts[good], nxt[good], cv2.RANSAC, 2.0)
                    ok = hmat is not None and mask.sum() >= 12
            ms = (time.perf_counter() - t0) * 1e3
            if p == 0:
                failed += 0 if ok else 1
                if ok:
                    hs[k] = hmat
            if p > 0 or passes == 1:
                times.append(ms)
    return {"ms_median": statistics.median(times), "failed": failed, "homographies": hs}


def vouch_bin() -> str:
    local = ROOT / "target/release/vouch"
    if local.exists():
        return str(local)
    found = shutil.which("vouch")
    if not found:
        sys.exit("bench-frontend: no vouch binary (cargo build --release)")
    return found


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("frames", nargs="?", type=Path, help="folder of frames (png, jpg)")
    ap.add_argument("--make-frames", type=Path, help="write 40 1080p frames from a photo here and stop")
    ap.add_argument("--photo", type=Path, default=PHOTO)
    ap.add_argument("--count", type=int, default=40)
    ap.add_argument("--passes", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    if a.make_frames:
        make_frames(a.make_frames, a.photo, a.count)
        return
    if not a.frames:
        ap.error("give a folder of frames, or --make-frames DIR")
    files = sorted(p for p in a.frames.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg"))
    if len(files) < 2:
        sys.exit(f"bench-frontend: {len(files)} frames in {a.frames}: a pair needs two")
    v = json.loads(
        subprocess.run(
            [vouch_bin(), "bench", "frontend", "--frames", str(a.frames), "--passes", str(a.passes), "--json"],
            check=True,
            capture_output=True,
            text=True,
            env={**os.environ, "OPENCV_FOR_THREADS_NUM": "1"},
        ).stdout
    )
    p = peer(files, a.passes)
    ratio = v["ms_median"] / p["ms_median"]
    motion_file = a.frames / "motion.json"
    if motion_file.exists():
        # the error of the measured motion against the truth the frame maker wrote
        motion = json.loads(motion_file.read_text())["frame_to_photo"]
        w, hgt = v["width_px"], v["height_px"]
        v["disparity_error_px"] = statistics.median(
            disparity_error(q["h"], true_pair_map(motion, q["prev"], q["cur"]), w, hgt) for q in v["pairs"]
        )
        p["disparity_error_px"] = statistics.median(
            disparity_error(hm, true_pair_map(motion, k, k + 1), w, hgt) for k, hm in p["homographies"].items()
        )
    p.pop("homographies")
    v.pop("pairs")
    res = {"vouch": v, "plain_opencv": p, "ratio": ratio}
    if a.json:
        print(json.dumps(res, indent=2))
        return
    print(f"{len(files)} frames {v['width_px']}x{v['height_px']}, one OpenCV thread each")
    def err(r):
        return f"{r['disparity_error_px']:.3f}" if "disparity_error_px" in r else "—"

    print("| pipeline | ms per frame (median) | failed pairs | disparity error, px (median) |")
    print("|---|---|---|---|")
    print(
        f"| vouch default ({v['detector']} + KLT) | {v['ms_median']:.2f} (p90 {v['ms_p90']:.2f}) | {v['failed']} | {err(v)} |"
    )
    print(f"| plain OpenCV (GFTT-300 full size + KLT 21/3 + RANSAC) | {p['ms_median']:.2f} | {p['failed']} | {err(p)} |")
    print(f"ratio vouch / plain OpenCV: {ratio:.3f}")
    print(
        f"vouch stages (median): load + pyramid {v['load_ms_median']:.2f} ms, track + RANSAC "
        f"{v['associate_ms_median']:.2f} ms (the pyramids' derivatives "
        f"{v.get('derivatives_ms_median', float('nan')):.2f} ms of it), "
        f"detection {v['detect_ms_median']:.2f} ms"
    )
    det = v.get("detection_frame_ms_median")
    print(
        f"vouch detected on {v['detection_frames']} of {v['frames'] - 1} frames"
        + (f" (a detecting frame {det:.2f} ms, a tracking-only frame {v['tracked_frame_ms_median']:.2f} ms)" if det else "")
    )


if __name__ == "__main__":
    main()
