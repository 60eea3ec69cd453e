#!/usr/bin/env python3
"""Independent check of vouch's MAVLink output: decode a file of raw MAVLink bytes with
pymavlink (ardupilotmega dialect, MAVLink 2) and print every message as JSON, one per line.
Exits 1 if any frame fails pymavlink's CRC or length checks."""
import json
import sys

from pymavlink.dialects.v20 import ardupilotmega as mav


def main() -> int:
    data = open(sys.argv[1], "rb").read()
    parser = mav.MAVLink(None)
    parser.robust_parsing = False
    out = []
    try:
        msgs = parser.parse_buffer(data) or []
    except mav.MAVError as e:
        print(f"pymavlink rejected the bytes: {e}", file=sys.stderr)
        return 1
    for m in msgs:
        if m.get_type() == "BAD_DATA":
            print(f"bad data: {m}", file=sys.stderr)
            return 1
        d = m.to_dict()
        d["_sys"] = m.get_srcSystem()
        d["_comp"] = m.get_srcComponent()
        d["_v2"] = m.get_msgbuf()[0] == 0xFD
        out.append(d)
    def clean(v):
        # JSON has no NaN: vouch sends NaN for unknown velocities, report it as null
        if isinstance(v, float) and v != v:
            return None
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        return v

    for d in out:
        print(json.dumps({k: clean(v) for k, v in d.items()}, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
