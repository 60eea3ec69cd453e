#!/usr/bin/env python3
"""Independent ATE of a `vouch eval` trajectory CSV (frame, gt_x_m, gt_z_m, est_x_m, est_z_m)
computed by evo (PyPI): the trajectories are written as TUM files, read back by evo, aligned by
evo's Umeyama (SE(3), and Sim(3) with scale) and the APE RMSE of the translation printed as
JSON: {"ate_se3_m": ..., "ate_sim3_m": ...}."""
import copy
import csv
import json
import os
import sys
import tempfile

from evo.core import metrics
from evo.tools import file_interface


def tum(rows, cols, path):
    with open(path, "w") as f:
        for r in rows:
            # the motion plane as x-y, z = 0; identity orientation
            f.write(f"{float(r['frame']):.1f} {float(r[cols[0]]):.9f} {float(r[cols[1]]):.9f} 0 0 0 0 1\n")


def ape(ref, est, scale):
    e = copy.deepcopy(est)
    e.align(ref, correct_scale=scale)
    m = metrics.APE(metrics.PoseRelation.translation_part)
    m.process_data((ref, e))
    return m.get_statistic(metrics.StatisticsType.rmse)


def main() -> int:
    rows = list(csv.DictReader(open(sys.argv[1])))
    d = tempfile.mkdtemp()
    gt, est = os.path.join(d, "gt.tum"), os.path.join(d, "est.tum")
    tum(rows, ("gt_x_m", "gt_z_m"), gt)
    tum(rows, ("est_x_m", "est_z_m"), est)
    ref = file_interface.read_tum_trajectory_file(gt)
    e = file_interface.read_tum_trajectory_file(est)
    print(json.dumps({"ate_se3_m": ape(ref, e, False), "ate_sim3_m": ape(ref, e, True)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
