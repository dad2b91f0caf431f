"""The third outside trial's reproducers of items 1-4, run as a user runs them: each a child
``akfs-log`` under a 1 GiB address-space limit, its exit code, wall time, peak RSS and disk,
first stderr line, whether the input is unchanged and what it left behind, printed in a table.
Every case is also a test (named in the table).

    python tests/bench/hardening_46.py

Items 1, 2 and 4 must exit 2 in one line; item 3's empty packets are damage the log goes on
past (exit 0, one warning, the frames counted in the summary).
"""

from __future__ import annotations

import shutil
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import bombs  # noqa: E402
from hardening_38 import fresh_folder, print_table, run_case  # noqa: E402

from akfs_log.synthetic import Renderer, build_scene, kinect_camera  # noqa: E402


def main() -> None:
    from helpers import rewrite_topic, with_video_data, write_video_log

    tmp = Path(tempfile.mkdtemp(prefix="akfs-evidence-46-"))
    rows = []

    def case(*args, **kw):
        run_case(rows, *args, **kw)

    def fresh(name: str) -> Path:
        return fresh_folder(tmp, name)

    # 1: a stale record length in an MCAP without a summary
    d = fresh("stale")
    stale = bombs.indexed_zstd_bomb(d / "stale.mcap", 6 << 30, summary=False)
    for command in (["inspect", stale], ["process", stale, d / "o.mcap"]):
        case(1, f"stale length, no summary: {command[0]}", "test_a_stale_record_length_in_a_"
             "file_without_a_summary_is_damage_said_as_such", command, stale)  # fmt: skip
    # 2: VP9 streams declaring huge pictures
    d = fresh("vp9")
    source = write_video_log(d / "h264.mcap", "foxglove-h264")
    for side in (30000, 16000):
        bomb = bombs.vp9_log(d / f"vp9-{side}.mcap", source, (side, side))
        case(2, f"VP9 declaring {side}x{side}", "test_a_vp9_log_declaring_a_huge_picture_is_"
             "refused_in_one_line", ["process", bomb, d / "o.mcap"], bomb)  # fmt: skip
    # 3: empty video packets (one, every other): damage skipped to the next keyframe
    d = fresh("empty")

    def emptied(which):
        def change(i: int, data: bytes) -> bytes:
            return with_video_data(data, b"") if which(i) else data

        return change

    for name, which in (("one empty packet", lambda i: i == 20),
                        ("every other packet empty", lambda i: i % 2 == 1)):  # fmt: skip
        src = rewrite_topic(
            source, d / f"{name.split()[0]}.mcap", "/cam/color/video", emptied(which)
        )
        out = d / f"{name.split()[0]}-out.mcap"
        case(3, name, "test_an_empty_packet_skips_to_the_next_keyframe_and_the_log_goes_on",
             ["process", src, out, "--quiet"], src, out)  # fmt: skip
        out.unlink(missing_ok=True)
    # 4: legal image rows of 64 and 128 MiB in a few kilobytes of zstd
    d = fresh("rows")
    frames = [r.frame for r in Renderer(build_scene("static", 4), kinect_camera(64, 48))]
    for mib, summary in ((64, True), (128, True), (128, False)):
        name = f"rows{mib}{'' if summary else '-stream'}.mcap"
        path = bombs.image_rows_mcap(d / name, frames, mib << 8, summary=summary)
        how = "" if summary else ", no summary: read as a stream"
        case(4, f"{mib} MiB of legal rows ({path.stat().st_size >> 10} KiB{how})", "test_legal_"
             "image_rows_past_the_image_limit_are_refused_before_they_are_read",
             ["process", path, d / "o.mcap"], path)  # fmt: skip
    print_table(rows)
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
