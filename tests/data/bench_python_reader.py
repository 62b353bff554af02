#!/usr/bin/env python3
"""Times the Python `mcap` reader on an MCAP-JSON log (for benches/ingest.rs's notes).

    PITWALL_BENCH_MCAP=target/one_hour.mcap cargo bench --bench ingest   # writes the file
    target/pyenv/bin/python tests/data/bench_python_reader.py target/one_hour.mcap

Prints messages/s for iterating messages (decompressed, no JSON) and with `json.loads` of
each payload (comparable to pitwall's reader, which decodes every message), best of 3.
"""

import json
import sys
import time

from mcap.reader import make_reader


def run(path, decode):
    n = 0
    t = time.perf_counter()
    with open(path, "rb") as f:
        for _schema, _channel, message in make_reader(f).iter_messages():
            if decode:
                json.loads(message.data)
            n += 1
    return n, time.perf_counter() - t


if __name__ == "__main__":
    path = sys.argv[1]
    for decode in (False, True):
        best = min(run(path, decode)[1] for _ in range(3))
        n = run(path, decode)[0]
        label = "iter_messages + json.loads" if decode else "iter_messages only"
        print(f"{label}: {n} messages in {best:.3f} s = {n / best / 1e6:.3f} million messages/s")
