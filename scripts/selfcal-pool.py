#!/usr/bin/env python3
"""The focal length from the sequence (vouch eval --focal auto) against the truth, in the pool.

For each seed and water condition: `vouch sim --frames-out` renders the pool crawler's frames
(the true camera in camera_truth.json), `vouch eval` runs them with a nominal 80° camera
(`--focal auto`, then `--focal nominal`), and the estimate is compared with the truth.
Prints one row per flight and the summary: |error| / u within 1, 2, 3 and the ATE both ways.

    python3 scripts/selfcal-pool.py --seeds 1-10 --out out/selfcal-pool
"""
import argparse, json, os, shutil, subprocess, sys

CONDITIONS = {
    "clear": ["--snr-db", "20", "--blur-px", "1"],
    "murky": ["--snr-db", "20", "--blur-px", "1", "--turbidity-per-m", "1.5", "--caustics", "0.3"],
    "tiles": ["--snr-db", "20", "--blur-px", "1", "--floor-tiles-m", "0.025"],
}

def seeds(spec):
    a, _, b = spec.partition("-")
    return range(int(a), int(b or a) + 1)

def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1-10")
    ap.add_argument("--conditions", default="clear,murky,tiles")
    ap.add_argument("--vouch", default="target/release/vouch")
    ap.add_argument("--out", default="out/selfcal-pool")
    a = ap.parse_args()
    rows = []
    for cond in a.conditions.split(","):
        for seed in seeds(a.seeds):
            d = os.path.join(a.out, f"{cond}-{seed}")
            shutil.rmtree(d, ignore_errors=True)
            sim = [a.vouch, "sim", "--config", "configs/companion/sim-forward-vo-rotation.toml",
                   "--mission", "configs/missions/pool-crawler.toml", "--texture-m-per-px", "0.001",
                   "--seed", str(seed), "--frames-out", os.path.join(d, "ds"),
                   "--out", os.path.join(d, "sim"), "--json"] + CONDITIONS[cond]
            subprocess.run(sim, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            truth = json.load(open(os.path.join(d, "ds", "camera_truth.json")))["focal_px"]
            res = {}
            for focal in ("auto", "nominal"):
                o = os.path.join(d, f"eval-{focal}")
                subprocess.run([a.vouch, "eval", "--dataset", os.path.join(d, "ds"), "--width-px", "640",
                                "--motion", "floor", "--detector", "mef", "--focal", focal, "--json",
                                "--out", o], check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                res[focal] = json.load(open(os.path.join(o, "summary.json")))["results"][0]
            f = res["auto"]["focal"]
            est = f.get("focal_px") if f["source"] == "self-calibration" else None
            row = {"condition": cond, "seed": seed, "truth_px": truth, "source": f["source"],
                   "focal_px": est, "u_rel": f.get("u_rel"),
                   "z": (est / truth - 1) / f["u_rel"] if est else None,
                   "why": f.get("self_calibration"),
                   "ate_auto_m": res["auto"]["ate_sim2_m"], "ate_nominal_m": res["nominal"]["ate_sim2_m"],
                   "k2_auto": res["auto"]["coverage_k2"], "nees_auto": res["auto"]["nees_mean"],
                   "k2_nominal": res["nominal"]["coverage_k2"], "nees_nominal": res["nominal"]["nees_mean"]}
            rows.append(row)
            print(json.dumps(row), flush=True)
    for cond in a.conditions.split(","):
        r = [x for x in rows if x["condition"] == cond]
        used = [x for x in r if x["z"] is not None]
        med = lambda v: sorted(v)[len(v) // 2] if v else float("nan")
        print(f"{cond}: estimated in {len(used)} of {len(r)} flights; "
              f"|err|/u within 1/2/3: {sum(abs(x['z']) <= 1 for x in used)}/{sum(abs(x['z']) <= 2 for x in used)}/{sum(abs(x['z']) <= 3 for x in used)}; "
              f"median |err| {100 * med([abs(x['focal_px'] / x['truth_px'] - 1) for x in used]):.2f} %, median u {100 * med([x['u_rel'] for x in used]):.2f} %; "
              f"ATE median auto {med([x['ate_auto_m'] for x in r]):.4f} m, nominal {med([x['ate_nominal_m'] for x in r]):.4f} m; "
              f"k2 median auto {med([x['k2_auto'] for x in r]):.3f}, nominal {med([x['k2_nominal'] for x in r]):.3f}; "
              f"NEES median auto {med([x['nees_auto'] for x in r]):.1f}, nominal {med([x['nees_nominal'] for x in r]):.1f}")

if __name__ == "__main__":
    sys.exit(main())
