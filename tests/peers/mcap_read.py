#!/usr/bin/env python3
"""Reads a vouch flight log with the `mcap` package (Foxglove's reference reader, an
implementation independent of vouch's) and prints one JSON summary: per topic the schema name,
its encoding, the message count, whether the schema declares a covariance, and the decoded
checks the test asserts on (pose covariance size and symmetry, attitude fields, health flags)."""
import json
import sys

from mcap.reader import make_reader


def main(path):
    out = {"topics": {}, "metadata": {}, "errors": []}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if summary is None:
            print(json.dumps({"errors": ["no summary section"]}))
            return 1
        for cid, ch in summary.channels.items():
            schema = summary.schemas.get(ch.schema_id)
            text = schema.data.decode() if schema else ""
            decl = json.loads(text) if text else {}
            out["topics"][ch.topic] = {
                "schema": schema.name if schema else None,
                "schema_encoding": schema.encoding if schema else None,
                "message_encoding": ch.message_encoding,
                "count": summary.statistics.channel_message_counts.get(cid, 0),
                "schema_has_covariance": "covariance" in decl.get("properties", {}),
                "decoded": 0,
            }
        for m in reader.iter_metadata():
            out["metadata"][m.name] = dict(m.metadata)
        poses = []
        for schema, ch, msg in reader.iter_messages():
            t = out["topics"][ch.topic]
            d = json.loads(msg.data)
            t["decoded"] += 1
            if ch.topic == "/vouch/pose":
                c = d["covariance"]
                sym = all(c[6 * r + k] == c[6 * k + r] for r in range(6) for k in range(6))
                if len(c) != 36 or not sym or c[0] <= 0 or c[7] <= 0:
                    out["errors"].append(f"pose {d.get('seq')}: covariance not a positive 6x6 symmetric matrix")
                q = d["pose"]["orientation"]
                n = (q["x"] ** 2 + q["y"] ** 2 + q["z"] ** 2 + q["w"] ** 2) ** 0.5
                if abs(n - 1) > 1e-3:
                    out["errors"].append(f"pose {d.get('seq')}: quaternion norm {n}")
                poses.append([d["pose"]["position"][k] for k in "xyz"])
            elif ch.topic == "/vouch/attitude" and d["attitude"] is not None:
                if not all(k in d["attitude"] for k in ("roll_rad", "pitch_rad", "yaw_rad")):
                    out["errors"].append("attitude without roll/pitch/yaw")
            elif ch.topic == "/vouch/health":
                if "flags" not in d or "frames" not in d:
                    out["errors"].append("health without flags/frames")
            if msg.log_time < 0:
                out["errors"].append("negative log time")
        out["poses"] = poses
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
