#!/usr/bin/env python3
"""Writes a vouch flight log twice over into one file, as a run whose camera was reopened: the
second copy's frames restart at the same sequence numbers, 100 s later, without the first's
events (no restart: the estimate carries on from where the first copy left it). Uses the `mcap`
package's reader and writer (Foxglove's). Usage: mcap_twice.py IN OUT"""
import json
import sys

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

SHIFT_US = 100_000_000


def main(src, dst):
    with open(src, "rb") as f:
        msgs = [(s, c, m) for s, c, m in make_reader(f).iter_messages(log_time_order=False)]
    with open(dst, "wb") as out:
        # uncompressed chunks, as vouch writes them (its reader has no decompressor)
        w = Writer(out, compression=CompressionType.NONE)
        w.start()
        schemas, channels = {}, {}
        for s, c, _ in msgs:
            if s is not None and s.id not in schemas:
                schemas[s.id] = w.register_schema(s.name, s.encoding, s.data)
            if c.id not in channels:
                channels[c.id] = w.register_channel(
                    c.topic, c.message_encoding, schemas.get(c.schema_id, 0), c.metadata
                )
        for copy in (0, 1):
            for _, c, m in msgs:
                data = m.data
                if copy == 1:
                    if c.topic in ("/vouch/config", "/vouch/event"):
                        continue
                    d = json.loads(data)
                    for k in ("capture_time_us", "now_us", "t_us"):
                        if isinstance(d.get(k), int):
                            d[k] += SHIFT_US
                    data = json.dumps(d).encode()
                t = m.log_time + copy * SHIFT_US * 1000
                w.add_message(channels[c.id], t, data, m.publish_time + copy * SHIFT_US * 1000, m.sequence)
        w.finish()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2]))
