"""Small builders shared by the tests."""

from __future__ import annotations

import numpy as np

from akfs_log import CameraModel, Frame


def pose_from(rotvec=(0.0, 0.0, 0.0), translation=(0.0, 0.0, 0.0)) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    pose[:3, 3] = translation
    return pose


def textured_rgb(h: int, w: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    base = rng.integers(0, 256, (h // 4 + 1, w // 4 + 1, 3)).astype(np.uint8)
    return np.kron(base, np.ones((4, 4, 1), np.uint8))[:h, :w].copy()


def make_frame(index, rgb, depth, pose, camera=None, timestamp_ns=None) -> Frame:
    h, w = depth.shape
    camera = camera or CameraModel(w, h, 0.8 * w, 0.8 * w, (w - 1) / 2, (h - 1) / 2)
    ts = index * 33_333_333 if timestamp_ns is None else timestamp_ns
    return Frame(index, ts, rgb, depth.astype(np.float32), pose, camera)


def warp_image(src, depth, cam_key, pose_key, cam_cur, pose_cur):
    """Fresh ``(warped, mask)`` arrays of one warp (the selector keeps a Warper instead)."""
    from akfs_log.selection.warp import Warper

    warper = Warper()
    warper.warp(
        np.ascontiguousarray(src, np.float32),
        np.ascontiguousarray(depth, np.float32),
        cam_key,
        pose_key,
        cam_cur,
        pose_cur,
    )
    return warper.warped.copy(), warper.mask.copy()


def read_tf(reader, **buffer_options):
    """The whole TF of a log reader (every TF-schema topic), as the converters read it."""
    from akfs_log.converters.roslike import messages as m
    from akfs_log.converters.roslike.tf import TfBuffer, add_transforms

    tf = TfBuffer(**buffer_options)
    topics = [t.topic for t in reader.topics() if t.schema in m.TF_SCHEMAS]
    for topic, schema, log_time, msg in reader.messages(topics):
        add_transforms(tf, topic, schema, msg, f"{reader.path} {topic} at log time {log_time}")
    return tf


def default_signals() -> None:
    """A child's ``preexec_fn``: SIGINT and SIGTERM at their default dispositions, whatever the
    test run inherited (a shell's background job ignores SIGINT, and an ignored signal stays
    ignored across exec: the child would never see the Ctrl-C the test sends)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def message_hashes(path) -> dict[str, list[tuple[int, str]]]:
    """topic -> (log time, SHA-256) of every message of a log, read with the third-party reader
    of its format: mcap for an ``.mcap`` file, rosbags for a ROS 1 bag or a rosbag2 folder."""
    import hashlib
    from collections import defaultdict
    from pathlib import Path

    from mcap.reader import make_reader
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    path = Path(path)
    out: dict[str, list[tuple[int, str]]] = defaultdict(list)
    if path.is_file() and path.suffix == ".mcap":
        with open(path, "rb") as f:
            for _, channel, message in make_reader(f).iter_messages(log_time_order=True):
                out[channel.topic].append(
                    (message.log_time, hashlib.sha256(message.data).hexdigest())
                )
        return out
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        for conn, log_time, raw in reader.messages():
            out[conn.topic].append((log_time, hashlib.sha256(bytes(raw)).hexdigest()))
    return out


FLAT_CAMERA = CameraModel(8, 6, 5.0, 5.0, 3.5, 2.5)  # 5 px at fx = 5: 1 m at 1 m away


def flat_frame(index, timestamp_ns, pose=None, valid_columns=8, depth=None) -> Frame:
    """A black plane 1 m away (nothing for an error to see) in an 8x6 view, seen from ``pose``
    (a sideways move of 0.4 m shifts it 2 of its 8 columns), with depth in its first
    ``valid_columns`` columns, or ``depth``."""
    if depth is None:
        depth = np.zeros((6, 8))
        depth[:, :valid_columns] = 1.0
    rgb = np.zeros((6, 8, 3), np.uint8)
    pose = np.eye(4) if pose is None else pose
    return make_frame(index, rgb, depth, pose, FLAT_CAMERA, timestamp_ns)
