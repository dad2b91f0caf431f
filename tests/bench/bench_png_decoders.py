"""PNG decoders side by side (issue 39: "measure, then choose"): OpenCV's libpng (what akfs-log
uses), libspng through pyspng, and imagecodecs' libpng and libspng builds, on 640x480 frames of
the synthetic walking scene: 8-bit colour as ``convert`` writes it and 16-bit depth as TUM folders
and compressedDepth png carry it. Each decoder's output is compared with OpenCV's, pixel for
pixel (a decoder that differs is reported, not timed as a candidate).

    python tests/bench/bench_png_decoders.py [--frames 60] [--repeat 5]

The candidates are optional (``pip install pyspng imagecodecs``); a missing one is skipped.
Prints best, median and every run, in ms a frame on one thread; asserts nothing.
"""

from __future__ import annotations

import argparse
import statistics
import time

import cv2
import numpy as np


def _decoders() -> dict[str, tuple]:
    """name: (colour decoder, depth decoder), each bytes -> array in OpenCV's channel order."""
    found: dict[str, tuple] = {
        "opencv": (
            lambda b: cv2.imdecode(np.frombuffer(b, np.uint8), cv2.IMREAD_COLOR_RGB),
            lambda b: cv2.imdecode(np.frombuffer(b, np.uint8), cv2.IMREAD_UNCHANGED),
        )
    }
    try:
        import pyspng

        found["pyspng"] = (pyspng.load, pyspng.load)
    except ImportError:
        pass
    try:
        import imagecodecs

        found["imagecodecs png"] = (imagecodecs.png_decode, imagecodecs.png_decode)
        found["imagecodecs spng"] = (imagecodecs.spng_decode, imagecodecs.spng_decode)
    except ImportError:
        pass
    return found


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    from akfs_log.synthetic import render_frames

    frames = [r.frame for r in render_frames("walking", frames=args.frames, size=(640, 480))]
    blobs = {
        "colour": [
            cv2.imencode(".png", cv2.cvtColor(f.rgb, cv2.COLOR_RGB2BGR))[1].tobytes()
            for f in frames
        ],
        "depth": [
            cv2.imencode(".png", np.rint(f.depth * 1000).astype(np.uint16))[1].tobytes()
            for f in frames
        ],
    }
    decoders = _decoders()
    for k, (kind, data) in enumerate(blobs.items()):
        reference = [decoders["opencv"][k](b) for b in data]
        for name, pair in decoders.items():
            decode = pair[k]
            try:
                same = all(
                    np.array_equal(np.asarray(decode(b)).reshape(r.shape), r)
                    for b, r in zip(data, reference, strict=True)
                )
            except Exception as exc:  # a decoder that cannot read it at all
                print(f"{kind:6} {name:16} cannot: {type(exc).__name__}: {exc}")
                continue
            if not same:
                print(f"{kind:6} {name:16} differs from OpenCV's decode: not a candidate")
                continue
            runs = []
            for _ in range(args.repeat):
                start = time.perf_counter()
                for b in data:
                    decode(b)
                runs.append((time.perf_counter() - start) / len(data) * 1e3)
            every = ", ".join(f"{r:.2f}" for r in runs)
            print(
                f"{kind:6} {name:16} best {min(runs):.2f} ms, median "
                f"{statistics.median(runs):.2f} ms ({every}); bit-exact"
            )


if __name__ == "__main__":
    main()
