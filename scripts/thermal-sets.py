#!/usr/bin/env python3
"""Nadir flights in `vouch eval`'s format that look like thermal surveys, made from real frames.

There is no thermal set in ../shared/data; these two stand in for what a thermal survey brings
that the Seneca photos do not (docs/real-imagery.md, "Thermal and low-contrast frames"):

    python3 scripts/thermal-sets.py strip16 OUT     # 16-bit TIFFs, a warming scene
    python3 scripts/thermal-sets.py agc OUT         # 8-bit, each frame through its own AGC
    python3 scripts/thermal-sets.py lowcontrast OUT [GAIN] [NOISE]

strip16: 14 frames of 640x480 cut along an east-going strip of the Caliterra photo
(../shared/data/textures, 0.05 m per texture pixel, 10 m between frames, 60 m above the
ground, gimbal level, a laser range in every row), each grey level stored as 40 counts above
20 000 in a 16-bit TIFF: the scene spans 1 300-2 300 counts and warms by 2 500 counts along
the strip, as a radiometric camera's counts do over changing ground. GPS is exact.

lowcontrast: the first 12 Seneca photos (../shared/data/real/seneca_swinglet, the same rows
of frames.csv) in grey at GAIN (default 0.1) of their contrast about grey level 120, plus
Gaussian noise of NOISE (default 1.0) grey levels, seeded, as 8-bit PNGs: a hazy or thermal
scene a few grey levels deep.

Needs numpy and Pillow (`bash scripts/test-peers` installs both in target/test-peers).
"""
import math
import os
import sys

import numpy as np
from PIL import Image

SHARED = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "shared", "data")
HEADER = (
    "file,lat_deg,lon_deg,rel_alt_m,gimbal_pitch_deg,gimbal_yaw_deg,flight_yaw_deg,"
    "flight_roll_deg,flight_pitch_deg,focal_px,width_px,height_px"
)
EARTH_RADIUS_M = 6378137.0


def strip(out, hot_spots=False):
    """The strip's frames as a radiometric camera's counts (uint16 arrays), and its frames.csv
    rows; `hot_spots` adds warm objects fixed on the ground (roofs, vehicles in the sun)."""
    tex = Image.open(os.path.join(SHARED, "textures", "caliterra_IMG_9400.jpg")).convert("L")
    hot = None
    if hot_spots:
        # discs 80-140 texture px across at +6 000 counts, seeded, along the strip: one in
        # view takes 1-3 % of the frame, so a camera's AGC compresses the rest when it enters
        rng = np.random.default_rng(7)
        yy, xx = np.mgrid[0 : tex.size[1], 0 : tex.size[0]]
        mask = np.zeros((tex.size[1], tex.size[0]), np.uint8)
        for _ in range(8):
            x0, y0 = rng.uniform(400, 3400), rng.uniform(1150, 1850)
            r = rng.uniform(40, 70)
            mask[(xx - x0) ** 2 + (yy - y0) ** 2 < r * r] = 255
        hot = Image.fromarray(mask)
    os.makedirs(os.path.join(out, "images"), exist_ok=True)
    crop_w, crop_h, w, h = 1000, 750, 640, 480
    gsd, height = 0.05, 60.0
    focal = height / (gsd * crop_w / w)
    lat0, lon0 = 30.0, -98.0
    frames = []
    for i in range(14):
        cx, cy = 600 + 200 * i, 1500 + 20 * (i % 3)
        box = (cx - crop_w // 2, cy - crop_h // 2, cx + crop_w // 2, cy + crop_h // 2)
        grey = np.asarray(tex.crop(box).resize((w, h), Image.BILINEAR))
        counts = grey.astype(np.float32) * 40 + 20000
        if hot is not None:
            counts += np.asarray(hot.crop(box).resize((w, h), Image.BILINEAR)) * (6000 / 255)
        east, north = (cx - 600) * gsd, -(cy - 1500) * gsd
        lat = lat0 + math.degrees(north / EARTH_RADIUS_M)
        lon = lon0 + math.degrees(east / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
        yaw = 5.0 if i % 2 else -5.0
        row = f"{lat:.8f},{lon:.8f},{height + 2:.2f},-90.0,0.0,{yaw},,,{focal:.2f},{w},{h},{height:.2f}"
        frames.append((i, counts.round().clip(0, 65535).astype(np.uint16), row))
    return frames


def write_rows(out, rows):
    with open(os.path.join(out, "frames.csv"), "w") as f:
        f.write("\n".join([HEADER + ",range_m"] + rows) + "\n")


def strip16(out):
    rows = []
    for i, counts, row in strip(out):
        name = f"{i:04d}.tif"
        Image.fromarray(counts).save(os.path.join(out, "images", name))
        rows.append(f"{name},{row}")
    write_rows(out, rows)


def agc(out):
    rows = []
    for i, counts, row in strip(out, hot_spots=True):
        # a thermal core's linear AGC: each frame's own 1st-99th percentiles onto 0-255
        lo, hi = np.percentile(counts, [1, 99])
        grey = (counts.astype(np.float32) - lo) * (255.0 / max(hi - lo, 1.0))
        name = f"{i:04d}.png"
        Image.fromarray(grey.round().clip(0, 255).astype(np.uint8)).save(
            os.path.join(out, "images", name)
        )
        rows.append(f"{name},{row}")
    write_rows(out, rows)


def lowcontrast(out, gain, noise):
    src = os.path.join(SHARED, "real", "seneca_swinglet")
    os.makedirs(os.path.join(out, "images"), exist_ok=True)
    with open(os.path.join(src, "frames.csv")) as f:
        lines = f.read().splitlines()
    rows = [lines[0]]
    rng = np.random.default_rng(1)
    for line in lines[1:13]:
        cells = line.split(",")
        a = np.asarray(Image.open(os.path.join(src, "images", cells[0])).convert("L"))
        a = a.astype(np.float32)
        a = 120 + (a - a.mean()) * gain + rng.normal(0.0, noise, a.shape)
        name = cells[0].rsplit(".", 1)[0] + ".png"
        Image.fromarray(a.round().clip(0, 255).astype(np.uint8)).save(
            os.path.join(out, "images", name)
        )
        cells[0] = name
        rows.append(",".join(cells))
    with open(os.path.join(out, "frames.csv"), "w") as f:
        f.write("\n".join(rows) + "\n")


def main():
    if len(sys.argv) < 3 or sys.argv[1] not in ("strip16", "agc", "lowcontrast"):
        sys.exit(__doc__)
    if sys.argv[1] == "strip16":
        strip16(sys.argv[2])
    elif sys.argv[1] == "agc":
        agc(sys.argv[2])
    else:
        gain = float(sys.argv[3]) if len(sys.argv) > 3 else 0.1
        noise = float(sys.argv[4]) if len(sys.argv) > 4 else 1.0
        lowcontrast(sys.argv[2], gain, noise)


if __name__ == "__main__":
    main()
