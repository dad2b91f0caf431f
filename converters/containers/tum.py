"""TUM RGB-D (and Bonn RGB-D Dynamic) dataset folders.

Layout: ``rgb/``, ``depth/``, ``rgb.txt``, ``depth.txt``, ``groundtruth.txt`` (``#`` comment
lines), optional ``associations.txt``. Depth PNGs are 16-bit, value / depth_scale = metres
(5000 for TUM and Bonn), 0 = no data. RGB and depth are associated by nearest timestamp within
``max_time_diff`` (TUM's associate.py: 0.02 s), each stamp used at most once. The pose at each rgb
stamp is interpolated from the ground truth (linear translation, SLERP rotation); frames outside
its time span or in a gap longer than ``max_gap`` get no pose and are skipped and counted.

May import the frame model only: never selection, sinks, numba or rerun (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import functools
import json
import logging
import os
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from akfs_log.errors import InputError
from akfs_log.frames import CameraModel, EncodedImage, Frame, SourceRef, unit_quaternions

from ..geometry.odometry import PLACEHOLDER, stream_key, with_estimated_poses
from ..images.sizes import check_size, header_size, standard_codec
from ..interface.options import DEPTH_SCALES, SourceOptions, Window, depth_scale_ok
from ..interface.source import FrameSource, decoded_in_order, open_regular
from .tum_lists import (
    MAX_GAP,
    PoseInterpolator,
    associate,
    bonn_camera_pose,
    bonn_marker_to_sensor,
    parse_stamp,
    read_list,
)

log = logging.getLogger(__name__)

# name fragment -> (fx, fy, cx, cy, distortion k1 k2 p1 p2 k3), from the datasets' documentation
PRESETS = {
    "freiburg1": (517.3, 516.5, 318.6, 255.3, (0.2624, -0.9531, -0.0054, 0.0026, 1.1633)),
    "freiburg2": (520.9, 521.0, 325.1, 249.7, (0.2312, -0.7849, -0.0033, -0.0001, 0.9172)),
    "freiburg3": (535.4, 539.2, 320.1, 247.6, None),
    "rgbd_bonn": (
        542.822841,
        542.576870,
        315.593520,
        237.756098,
        (0.039903, -0.099343, -0.000730, -0.000144, 0.0),
    ),
}
ROS_DEFAULT = (525.0, 525.0, 319.5, 239.5, None)
PRESET_SIZE = (640, 480)  # the image size of every preset and of the ROS default
DEPTH_SCALE = 5000.0


def _safe_path(root: Path, relative: str, where: str) -> Path:
    """``root / relative``, refused when it leaves the dataset folder: an absolute path, ``..``,
    or a symlink (of the file or of a folder on the way) that resolves outside it."""
    if "\x00" in relative:
        raise InputError(f"{where}: path {relative!r} has a NUL byte")
    rel = Path(relative)
    path = root / rel
    inside = Path(os.path.realpath(path)).is_relative_to(Path(os.path.realpath(root)))
    if rel.is_absolute() or ".." in rel.parts or not inside:
        raise InputError(
            f"{where}: path {relative!r} leaves the dataset folder; only paths "
            "inside it are allowed"
        )
    return path


def _placeholder(stamp: int) -> tuple[np.ndarray | None, str | None]:
    """Every frame's pose before the odometry sets it."""
    return PLACEHOLDER, None


class TumSource(FrameSource):
    """Frames of a TUM/Bonn-layout folder."""

    format_name = "tum"

    def __init__(self, path: str | Path, options: SourceOptions | None = None) -> None:
        o = self.options = options or SourceOptions()
        self.root = Path(path)
        if not ((self.root / "rgb.txt").is_file() or (self.root / "associations.txt").is_file()):
            raise InputError(f"{self.root}: not a TUM folder (no rgb.txt)")
        self.max_time_diff = o.max_time_diff
        self.window = (o.start, o.end)
        self.undistort = o.undistort
        bonn = o.bonn_correction
        self.bonn = ("rgbd_bonn" in self.root.resolve().name) if bonn is None else bonn
        self._bonn_t_m = bonn_marker_to_sensor() if self.bonn else None
        self._maps: tuple[np.ndarray, np.ndarray] | None = None
        self._json_size: tuple[int, int] | None = None  # camera.json's width and height
        self._camera: CameraModel | None = None
        self._camera_source, fx, fy, cx, cy, dist, scale = self._intrinsics(o.intrinsics)
        self.depth_scale = float(o.depth_scale or scale)
        self._fxy = (fx, fy, cx, cy, dist)
        self._pairs = self._associate()
        if self._camera_source.startswith(("preset", "ROS default")):
            self._fit_to_images()
        gt_path = self.root / "groundtruth.txt"
        self.estimated = o.poses == "odometry" or not (gt_path.exists() or gt_path.is_symlink())
        if self.estimated:  # a handheld capture: its poses from RGB-D odometry
            if o.poses != "odometry":
                log.info("%s has no groundtruth.txt: the poses are estimated by RGB-D odometry",
                         self.root)  # fmt: skip
            self.pose_source = "estimated by RGB-D odometry" + (
                "" if o.poses == "odometry" else " (no groundtruth.txt)"
            )
            self.bonn = False
            self._poses: Callable[[int], tuple[np.ndarray | None, str | None]] = _placeholder
            self._reset_skips()
            return
        self.pose_source = "groundtruth.txt (linear translation + SLERP)"
        gt_rows = read_list(gt_path, 8)
        stamps = np.array([s for _, s, _ in gt_rows], dtype=np.int64)
        values = []
        for number, _, fields in gt_rows:
            try:
                row = [float(v) for v in fields[:7]]
            except ValueError:
                raise InputError(f"{gt_path}:{number}: a pose value is not a number") from None
            if not all(np.isfinite(row)):
                raise InputError(f"{gt_path}:{number}: pose has NaN or infinite values")
            try:
                unit_quaternions(row[3:7])
            except ValueError as exc:
                raise InputError(f"{gt_path}:{number}: {exc}") from None
            values.append(row)
        self._poses = PoseInterpolator(
            stamps,
            np.array(values, dtype=np.float64).reshape(-1, 7),
            MAX_GAP,
            str(self.root / "groundtruth.txt"),
        )
        self._reset_skips()

    def _intrinsics(self, override):
        camera_json = self.root / "camera.json"
        name = self.root.resolve().name
        if override is not None:
            fx, fy, cx, cy = override
            return "the intrinsics option", fx, fy, cx, cy, None, DEPTH_SCALE
        # anything named camera.json is read: a symlink loop, a dangling link or a folder is an
        # error saying so, not a file quietly left out (then the defaults would be used)
        if camera_json.is_file() or camera_json.is_symlink() or camera_json.exists():
            try:
                with open_regular(camera_json) as f:
                    c = json.loads(f.read().decode())
                dist = c.get("distortion")
                dist = None if dist is None else tuple(float(v) for v in dist)
                scale = float(c.get("depth_scale", DEPTH_SCALE))
                if "width" in c or "height" in c:
                    self._json_size = (int(c["width"]), int(c["height"]))
                values = [float(c[k]) for k in ("fx", "fy", "cx", "cy")]
            except (ValueError, KeyError, TypeError, OverflowError, UnicodeDecodeError) as exc:
                raise InputError(f"{camera_json}: not a valid camera file ({exc})") from None
            except RecursionError:  # json nested beyond the interpreter's stack
                raise InputError(
                    f"{camera_json}: not a valid camera file (nested too deeply)"
                ) from None
            if not depth_scale_ok(scale):
                raise InputError(f"{camera_json}: depth_scale must be {DEPTH_SCALES}, got {scale}")
            return ("camera.json", *values, dist, scale)
        for key, (fx, fy, cx, cy, dist) in PRESETS.items():
            if key in name:
                return f"preset {key}", fx, fy, cx, cy, dist, DEPTH_SCALE
        return "ROS default", *ROS_DEFAULT, DEPTH_SCALE  # said once fitted (_fit_to_images)

    def _fit_to_images(self) -> None:
        """A preset (and the ROS default) is a 640x480 camera: for images of another size with
        the same aspect ratio (a dataset resized), its intrinsics scaled to them, and said so;
        for another aspect ratio, an InputError (no scaling makes it that camera). The ROS
        default is a guess, said with what it became."""
        rel = self._pairs[0][1]
        size = header_size(self._bytes(rel, str(self.root / "rgb.txt")))
        (w0, h0), what = PRESET_SIZE, self._camera_source
        scaled = ""
        if size is not None and size != PRESET_SIZE:
            w, h = size
            if w * h0 != h * w0:
                raise InputError(
                    f"{self.root}: the {what} intrinsics are of a {w0}x{h0} camera and {rel} is "
                    f"{w}x{h}, another aspect ratio; pass `intrinsics` fx,fy,cx,cy or add a "
                    "camera.json"
                )
            fx, fy, cx, cy, dist = self._fxy
            c = CameraModel(w0, h0, fx, fy, cx, cy, None).scaled(w / w0)
            self._fxy = (c.fx, c.fy, c.cx, c.cy, dist)
            self._camera_source = f"{what}, scaled from {w0}x{h0} to {w}x{h}"
            values = ", ".join(f"{v:.6g}" for v in self._fxy[:4])
            scaled = f" of a {w0}x{h0} camera, scaled to the {w}x{h} images: {values}"
        name = self.root.resolve().name
        if what == "ROS default":
            log.warning(
                "%s: unknown dataset, using the ROS default intrinsics 525, 525, 319.5, 239.5%s; "
                "pass `intrinsics` fx,fy,cx,cy if they are wrong",
                name, scaled,
            )  # fmt: skip
        elif scaled:
            log.warning("%s: the %s intrinsics are those%s", name, what, scaled)

    def _associate(self) -> list[tuple[int, str, int, str]]:
        assoc = self.root / "associations.txt"
        self._unmatched: list[tuple[int, str]] = []  # (stamp, file) of colour images left alone
        if assoc.is_file():
            rows = read_list(assoc, 4)
            pairs = []
            for number, stamp, fields in rows:
                try:
                    depth_stamp = parse_stamp(fields[1])
                except ValueError as exc:
                    raise InputError(f"{assoc}:{number}: {exc}") from None
                pairs.append((stamp, fields[0], depth_stamp, fields[2]))
            if not pairs:
                raise InputError(f"{assoc}: lists no image pairs")
            return pairs
        rgb = read_list(self.root / "rgb.txt", 2)
        depth = read_list(self.root / "depth.txt", 2)
        for name, rows in (("rgb.txt", rgb), ("depth.txt", depth)):
            stamps = [s for _, s, _ in rows]
            for k in range(1, len(stamps)):
                if rows[k][1:] == rows[k - 1][1:]:
                    raise InputError(
                        f"{self.root / name}:{rows[k][0]}: the same image at the same stamp as "
                        f"line {rows[k - 1][0]} ({rows[k][2][0]} listed twice)"
                    )
                if stamps[k] <= stamps[k - 1]:
                    raise InputError(
                        f"{self.root / name}:{rows[k][0]}: timestamp is not after "
                        "the previous one (duplicate or out of order)"
                    )
        if not rgb or not depth:
            raise InputError(
                f"{self.root / ('rgb.txt' if not rgb else 'depth.txt')}: lists no images"
            )
        matched = associate(
            [s for _, s, _ in rgb], [s for _, s, _ in depth], round(self.max_time_diff * 1e9)
        )
        if not matched:
            raise InputError(
                f"{self.root}: no colour image has a depth image within "
                f"{self.max_time_diff:g} s (`max_time_diff`); rgb.txt lists "
                f"{len(rgb)}, depth.txt {len(depth)}"
            )
        paired = {i for i, _ in matched}
        self._unmatched = [(rgb[i][1], rgb[i][2][0]) for i in range(len(rgb)) if i not in paired]
        return [(rgb[i][1], rgb[i][2][0], depth[j][1], depth[j][2][0]) for i, j in matched]

    def length(self) -> int | None:
        return len(self._pairs)  # an upper bound before poses are checked; exact without gaps

    def describe(self) -> dict:
        fx, fy, cx, cy, dist = self._fxy
        stamps = [p[0] for p in self._pairs] + [stamp for stamp, _ in self._unmatched]
        return {
            "format": "tum",
            "path": str(self.root),
            "time_range_ns": [min(stamps), max(stamps)] if stamps else None,
            "pairs": len(self._pairs),
            "unmatched_rgb": len(self._unmatched),
            "intrinsics": [fx, fy, cx, cy],
            "distortion": list(dist) if dist else None,
            "undistort": self.undistort,
            "intrinsics_source": self._camera_source,
            "depth_scale": self.depth_scale,
            "pose_source": self.pose_source
            + (" with the Bonn marker-to-camera correction" if self.bonn else ""),
        }

    def _bytes(self, relative: str, where: str) -> bytes:
        path = _safe_path(self.root, relative, where)
        if not path.exists():
            raise InputError(f"{where}: image {relative} not found")
        try:
            with open_regular(path, where) as f:
                return f.read()
        except OSError as exc:
            raise InputError(f"{where}: cannot read {relative}: {exc.strerror}") from None

    def _decode(self, data: bytes, relative: str, flags: int, where: str) -> np.ndarray:
        import cv2

        expected = self._json_size or (
            (self._camera.width, self._camera.height) if self._camera else None
        )
        check_size(data, f"{where}: {relative}", expected)
        try:
            image = cv2.imdecode(np.frombuffer(data, np.uint8), flags) if data else None
        except cv2.error:
            image = None
        if image is None:
            raise InputError(
                f"{where}: {relative} is not a readable PNG/JPEG (truncated or corrupt)"
            )
        return image

    def _read(self, relative: str, flags: int, where: str) -> np.ndarray:
        return self._decode(self._bytes(relative, where), relative, flags, where)

    def _make_camera(self, shape: tuple[int, int]) -> CameraModel:
        fx, fy, cx, cy, dist = self._fxy
        h, w = shape
        if self.undistort:
            if dist is None:
                raise InputError(
                    f"{self.root}: `undistort` needs distortion coefficients, and "
                    f"{self._camera_source} has none"
                )
            import cv2

            K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
            self._maps = cv2.initUndistortRectifyMap(
                K, np.array(dist), None, K, (w, h), cv2.CV_32FC1
            )
            return CameraModel(w, h, fx, fy, cx, cy, None)
        return CameraModel(w, h, fx, fy, cx, cy, tuple(dist) if dist is not None else None)

    def preview(self) -> tuple[int, Counter[str]]:
        """What ``process`` would yield and skip in the range asked for (an empty one is a
        ConfigError, as for ``process``); the first pair's files are checked as ``process``
        checks them (inside the folder, readable, sizes by their headers)."""
        _, rgb_rel, _, depth_rel = self._pairs[0]
        sizes = set()
        for rel, listed in ((rgb_rel, "rgb.txt"), (depth_rel, "depth.txt")):
            data = self._bytes(rel, str(self.root / listed))
            check_size(data, f"{self.root / listed}: {rel}", self._json_size)
            sizes.add(header_size(data))
        if len(sizes - {None}) > 1:
            raise InputError(
                f"{self.root}: {rgb_rel} and {depth_rel} differ in size; depth must "
                "be registered to the colour camera"
            )
        skipped: Counter[str] = Counter()
        window = Window(*self.window)

        def pose_of(pair: tuple[int, str, int, str]) -> tuple[np.ndarray | None, str]:
            pose, reason = self._poses(pair[0])
            return pose, reason or "no pose"

        def skip(_: object, reason: str) -> None:
            skipped[reason] += 1

        n = sum(1 for _ in window.frames(self._pairs, lambda p: p[0], pose_of, skip, self.root))
        unmatched = sum(window.place(stamp) == 0 for stamp, _ in self._unmatched)
        if unmatched:
            skipped["rgb without depth"] = unmatched
        return n, skipped

    def __iter__(self) -> Iterator[Frame]:
        """Files are listed here, read and decoded on both cores, yielded in order."""
        frames = decoded_in_order(self._frame_jobs())
        if not self.estimated:
            return frames
        key = stream_key(self.root, self.window, self.depth_scale, self._fxy, self.undistort)
        return with_estimated_poses(frames, key)

    def _frame_jobs(self) -> Iterator[Callable[[], Frame]]:
        self._reset_skips()

        def pose_of(pair: tuple[int, str, int, str]) -> tuple[np.ndarray | None, str]:
            pose, reason = self._poses(pair[0])
            return pose, reason or "no pose"

        def skip(pair: tuple[int, str, int, str], reason: str) -> None:
            self._skip(reason, pair[1], pair[0], pair[0])

        window = Window(*self.window)
        frames = window.frames(self._pairs, lambda pair: pair[0], pose_of, skip, self.root)
        for index, (rgb_ns, rgb_rel, depth_ns, depth_rel), pose in frames:
            if self.bonn:
                pose = bonn_camera_pose(pose, self._bonn_t_m)
            job = functools.partial(self._frame, index, pose, rgb_ns, rgb_rel, depth_ns, depth_rel)
            if self._camera is None:  # the first frame makes the camera (and undistortion maps)
                job = functools.partial(lambda frame: frame, job())  # before any other starts
            yield job
        for stamp, rel in self._unmatched:  # every colour image is yielded or reported
            if not window.place(stamp):
                self._skip("rgb without depth", rel, stamp, stamp)

    def _frame(
        self, index: int, pose: np.ndarray, rgb_ns: int, rgb_rel: str, depth_ns: int, depth_rel: str
    ) -> Frame:
        """One frame's files read, decoded and checked (on a decoding thread)."""
        import cv2  # only when frames are read: inspect does not load OpenCV

        rgb_bytes: bytes | None = self._bytes(rgb_rel, str(self.root / "rgb.txt"))
        bgr = self._decode(rgb_bytes or b"", rgb_rel, cv2.IMREAD_COLOR, str(self.root / "rgb.txt"))
        raw = self._read(depth_rel, cv2.IMREAD_UNCHANGED, str(self.root / "depth.txt"))
        if raw.ndim != 2 or raw.dtype != np.uint16:
            raise InputError(
                f"{self.root / depth_rel}: depth must be a 16-bit single-channel "
                f"PNG, got {raw.dtype} with shape {raw.shape}"
            )
        if raw.shape != bgr.shape[:2]:
            raise InputError(
                f"{self.root / depth_rel}: depth is {raw.shape[1]}x{raw.shape[0]} "
                f"but {rgb_rel} is {bgr.shape[1]}x{bgr.shape[0]}"
            )
        if self._camera is None:
            self._camera = self._make_camera(raw.shape)
        if self._maps is not None:
            bgr = cv2.remap(bgr, *self._maps, cv2.INTER_LINEAR)
            raw = cv2.remap(raw, *self._maps, cv2.INTER_NEAREST)
            rgb_bytes = None  # the original bytes no longer describe the image
        depth = raw.astype(np.float32) / np.float32(self.depth_scale)
        fmt = standard_codec(rgb_bytes) if rgb_bytes else None  # by the bytes, not the name
        source = SourceRef(
            rgb_log_time=rgb_ns,
            depth_log_time=depth_ns,
            rgb_file=rgb_rel,
            depth_file=depth_rel,
            rgb_encoded=EncodedImage(rgb_bytes, fmt) if rgb_bytes and fmt else None,
            depth_units=raw,
            depth_scale=self.depth_scale,
        )
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        return Frame(index, rgb_ns, rgb, depth, pose, self._camera, source)


def open_frames(path: Path, options: SourceOptions) -> TumSource:
    """The registry's reader of a TUM folder (:data:`~akfs_log.converters.FORMATS`)."""
    return TumSource(path, options)
