"""``export``: the keyframes of an annotated MCAP as a TUM-layout folder."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from ..converters import open_source
from ..errors import InputError
from ..progress import NO_PROGRESS, Progress
from ..sinks import annotations as ann
from ..sinks.atomic import atomic_dir, check_paths
from ..sinks.tum_out import DEPTH_FACTOR, TumWriter, pose_line_of, stamp_text


def keyframe_log_times(path: Path) -> set[int]:
    """Colour-message log times of the frames that ``/akfs/keyframe`` marks as keyframes."""
    times = set()
    seen = False
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, _, _, flag in reader.iter_decoded_messages(topics=[ann.KEYFRAME_TOPIC]):
            seen = True
            if flag.is_keyframe:
                times.add(flag.rgb_log_time)
    if not seen:
        raise InputError(f"{path}: no {ann.KEYFRAME_TOPIC} channel; run `akfs-log process` first")
    return times


def export_keyframes(
    annotated: Path, out_dir: Path, force: bool = False, progress: Progress = NO_PROGRESS
) -> int:
    """``akfs-log export``: the keyframes of an annotated MCAP as a TUM-layout folder; returns
    their number."""
    annotated = Path(annotated)
    check_paths({"DIR": Path(out_dir)}, [annotated], force)
    progress.begin(f"export: {annotated.name}")
    wanted = keyframe_log_times(annotated)
    source = open_source(annotated)
    n = 0
    with atomic_dir(out_dir, force, f"akfs-log export {annotated.name}") as tmp:
        tum = TumWriter(tmp, f"akfs-log export {annotated.name}")
        camera = None
        for frame in source:
            src = frame.source
            if src is None or src.rgb_log_time not in wanted:
                continue
            encoded = src.rgb_encoded
            rgb = encoded.data if encoded and encoded.encoding == "png" else None
            depth16 = np.clip(np.rint(np.nan_to_num(frame.depth) * DEPTH_FACTOR), 0, 65535)
            depth_stamp = src.depth_stamp_ns or src.depth_log_time or frame.timestamp_ns
            rgb_t = stamp_text(frame.timestamp_ns / 1e9)
            tum.add(
                rgb_t,
                rgb if rgb else frame.rgb,
                stamp_text(depth_stamp / 1e9),
                depth16.astype(np.uint16),
            )
            tum.add_pose(pose_line_of(rgb_t, frame.pose))  # at the image's own stamp
            camera = frame.camera
            n += 1
            progress.step()
        if camera is None:
            raise InputError(f"{annotated}: none of its keyframes could be read back")
        tum.finish(camera, DEPTH_FACTOR)
    return n


__all__ = ["export_keyframes", "keyframe_log_times"]
