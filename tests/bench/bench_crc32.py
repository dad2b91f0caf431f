"""CRC-32 throughput: zlib's (what CPython links) against zlib-ng's (what the MCAP reader and
copy use, ``converters/mcap_records.crc32``), on a 4 MiB buffer (a chunk as ``convert`` writes
it) and a 64 MiB one (past the caches), one thread and two (both release the GIL).

Run: ``python tests/bench/bench_crc32.py [--repeat 5]``. Prints GB/s, best / median / every run;
asserts nothing (the values' equality is tests/converters/containers/test_mcap_records.py's).
"""

from __future__ import annotations

import argparse
import os
import threading
import time
import zlib

from bench_process import spread
from zlib_ng import zlib_ng


def rate(crc, data: bytes, threads: int, calls: int) -> float:
    def work() -> None:
        for _ in range(calls):
            crc(data)

    pool = [threading.Thread(target=work) for _ in range(threads)]
    start = time.perf_counter()
    for t in pool:
        t.start()
    for t in pool:
        t.join()
    return threads * calls * len(data) / (time.perf_counter() - start) / 1e9


def main(repeat: int) -> None:
    for mib, calls in ((4, 50), (64, 4)):
        data = os.urandom(mib << 20)
        assert zlib_ng.crc32(data) == zlib.crc32(data)
        for threads in (1, 2):
            for name, crc in (("zlib", zlib.crc32), ("zlib-ng", zlib_ng.crc32)):
                runs = [rate(crc, data, threads, calls) for _ in range(repeat)]
                print(f"{mib} MiB, {threads} thread(s), {name}: {spread(runs, ' GB/s', 1, max)}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeat", type=int, default=5)
    main(parser.parse_args().repeat)
