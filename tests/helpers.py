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
    from akfs_log.converters import messages as m
    from akfs_log.converters.roslike import add_transforms
    from akfs_log.converters.tf import TfBuffer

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
