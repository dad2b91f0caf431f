"""The Rerun recording: see why every frame was, or was not, selected (docs/RERUN.md).

Imported only when a recording is asked for (``--rrd``, ``--spawn``, ``--connect``, ``view``),
so that selection without it costs nothing.

Entity paths (timelines ``frame`` = frame index and ``log_time`` = the colour message's log time):
``world/camera`` (Transform3D + Pinhole), ``world/camera/rgb`` (JPEG), ``world/camera/depth``
(16-bit PNG depth, cm), ``debug/warped``, ``debug/residual``, ``debug/ssim`` (JPEG),
``debug/mask`` (PNG), ``debug/change`` (an offline plan's changed region of a dropped frame, at
the analysis scale, PNG), ``metrics/*`` (Scalars), ``events/keyframes`` (TextLog),
``world/trajectory`` (LineStrips3D), ``world/keyframes/<index>`` (Transform3D + Pinhole frustum),
``world/points/<index>`` (the keyframe's coloured cloud, in world coordinates, unless turned off).
The blueprint's 3D view leaves out the current depth and colour images.

May import selection (its decisions), converters and the frame model; rerun only lazily
(docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import contextlib
import os
import re
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from ..errors import STUCK, ConfigError, ProcessingError, check_signals
from ..frames import Frame
from ..selection.base import Decision, dissimilarity, residual_map

METRICS = (
    "error",
    "photo_error",
    "ssim_error",
    "threshold",
    "adaptive_threshold",
    "window_mean",
    "mask_ratio",
)
# Sizes and qualities chosen to keep a 640x480 frame under 40 KB at --rrd-scale 0.5 (measured by
# tests/bench/bench_rerun.py): noisy depth compresses worst, so it is the smallest.
RGB_QUALITY = 65
WARPED_QUALITY = 55
MAP_QUALITY = 60
MAP_FACTOR = 0.5  # residual, SSIM and mask at half the recording's image scale
DEPTH_FACTOR = 0.25  # depth (cm) at a quarter of it
POINTS = 4800  # a keyframe's cloud: about this many pixels (every 8th each way at 640x480)
POINT_RADIUS = 0.012  # m: reads at room scale, does not blot out the frustums
KEYFRAME_COLOUR = (60, 200, 90)  # the frustums, as the keyframe markers of the plot


def has_display() -> bool:
    """Whether a native viewer can open a window here (macOS and Windows always can)."""
    import os

    if not sys.platform.startswith("linux"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _jpeg(image: np.ndarray, quality: int = MAP_QUALITY) -> bytes:
    return _encoded(*cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, quality]))


def _png(image: np.ndarray) -> bytes:
    return _encoded(*cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, 1]))


def _encoded(ok: bool, buf: np.ndarray) -> bytes:
    if not ok:
        raise ProcessingError("image encoding for the Rerun recording failed")
    return buf.tobytes()


def _to8(gray: np.ndarray) -> np.ndarray:
    return np.clip(gray * 255.0 + 0.5, 0, 255).astype(np.uint8)


def _event(d: Decision) -> str:
    """The event log's line for a keyframe: why, and the figures behind it."""
    said = f"keyframe {d.frame_index}: {d.reason_text}, error {d.error:.4f}"
    if d.saving is not None:
        return f"{said}; {d.saving.text()}, mask {d.mask_ratio:.2f}"
    return f"{said}, threshold {d.threshold:.4f}, mask {d.mask_ratio:.2f}"


def blueprint(plan: bool = False, top: float | None = None) -> rrb.Blueprint:
    """The layout: 3D scene | images over the decision's plot. That plot is the error against
    the threshold for the paper's rule, and for an offline ``plan`` what the plan minimised: the
    cost of every frame, and what each keyframe saved against the price of one (from 0 to
    ``top``, once known: the price line would sit on the plot's edge)."""
    # The 3D view leaves out the depth image: under the camera's pinhole Rerun would draw it as a
    # dense cloud coloured by depth that hides the scene; the keyframes' clouds show it instead.
    if plan:
        plots: list[rrb.View] = [
            rrb.TimeSeriesView(
                name="plan: cost of each frame",
                origin="metrics",
                contents=["metrics/plan_cost", "metrics/keyframe_cost", "metrics/change"],
            ),
            rrb.TimeSeriesView(
                name="plan: what each keyframe saved",
                origin="metrics",
                contents=["metrics/saving", "metrics/price"],
                axis_y=rrb.ScalarAxis(range=(0.0, top)) if top else None,
                plot_legend=rrb.PlotLegend(corner=rrb.Corner2D.RightBottom),
            ),
        ]
    else:
        plots = [
            rrb.TimeSeriesView(
                name="error vs threshold",
                origin="metrics",
                contents=["metrics/error", "metrics/threshold", "metrics/keyframe"],
            )
        ]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(
                name="3D",
                origin="world",
                contents=["+ world/**", "- world/camera/depth", "- world/camera/rgb"],
            ),
            rrb.Vertical(
                rrb.Grid(
                    rrb.Spatial2DView(name="rgb", origin="world/camera/rgb"),
                    rrb.Spatial2DView(name="warped keyframe", origin="debug/warped"),
                    rrb.Spatial2DView(name="residual |I_t - I^_k|", origin="debug/residual"),
                    rrb.Spatial2DView(name="valid mask M", origin="debug/mask"),
                    *(
                        [rrb.Spatial2DView(name="changed region (plan)", origin="debug/change")]
                        if plan
                        else []
                    ),
                ),
                *plots,
                row_shares=[3, *([1] * len(plots) if plan else [2])],
            ),
            column_shares=[2, 3],
        ),
        collapse_panels=True,
    )


FLUSH_WAIT_S = 1.0  # how long one wait for Rerun's flush lasts (see Recorder._flush)


def unwritable(path: Path) -> str | None:
    """Why ``path``'s folder takes no more bytes (Rerun's file writer says only that it stopped;
    its own log line, with the reason, is kept off the terminal): the error of writing 1 MiB
    beside it, or None where that works."""
    probe = path.with_name(path.name + ".probe")
    try:
        with open(probe, "wb") as f:
            f.write(bytes(1 << 20))
            f.flush()
            os.fsync(f.fileno())
    except OSError as exc:
        return exc.strerror or str(exc)
    finally:
        with contextlib.suppress(OSError):
            probe.unlink()
    return None


def application_id(name: str) -> str:
    """``name`` as a Rerun application ID: Rerun takes ASCII letters, digits, space, ``_``, ``-``
    and ``:`` (an input named ``run.1`` would otherwise be renamed, with a warning on stderr,
    to an ID with a hash appended)."""
    return re.sub(r"[^A-Za-z0-9 _:-]", "-", name)


class Recorder:
    """Logs frames and decisions to a Rerun recording stream."""

    def __init__(
        self,
        rrd: str | None,
        spawn: bool,
        connect: str | None,
        scale: float,
        points: bool,
        name: str,
        serve_web: bool = False,
        plan: bool = False,
    ) -> None:
        """``plan``: the strategy is offline (its plot shows the plan, not a threshold)."""
        if not (rrd or spawn or connect or serve_web):
            raise ConfigError("a recording needs `rrd` PATH, `spawn`, `connect` or `serve_web`")
        if spawn and not has_display():
            raise ConfigError(
                "no display to open a Rerun viewer on (DISPLAY and WAYLAND_DISPLAY are unset): "
                "save the recording with `rrd` FILE, or use `serve_web` and open the printed "
                "address in a browser (over SSH: forward its ports)"
            )
        if not 0 < scale <= 1:
            raise ConfigError(f"`rrd_scale` must be in (0, 1], got {scale}")
        self._closed = False
        self._files = [Path(rrd)] if rrd else []  # what a full disk can stop (the serve file too)
        self.rec = rr.RecordingStream(application_id(name))
        sinks: list[rr.FileSink | rr.GrpcSink] = []
        if rrd:
            sinks.append(rr.FileSink(str(rrd)))
        if connect:
            sinks.append(rr.GrpcSink(connect) if connect != "default" else rr.GrpcSink())
        if spawn:
            rr.spawn(connect=False, recording=self.rec)
            sinks.append(rr.GrpcSink())
        # serve_web: the recording goes to a temporary file that the web viewer serves at the end
        self._serve_dir = tempfile.TemporaryDirectory(prefix="akfs-view-") if serve_web else None
        self.serve_rrd = Path(self._serve_dir.name) / "view.rrd" if self._serve_dir else None
        if self.serve_rrd is not None:
            sinks.append(rr.FileSink(str(self.serve_rrd)))
            self._files.append(self.serve_rrd)
        if sinks:
            self.rec.set_sinks(*sinks)
        self.rec.send_blueprint(blueprint(plan))
        self.scale = scale
        self.points = points
        self._trajectory: list[np.ndarray] = []
        self.rec.log(
            "metrics/keyframe",
            rr.SeriesPoints(markers="diamond", marker_sizes=6, names="keyframe"),
            static=True,
        )
        self.rec.log("metrics/error", rr.SeriesLines(names="error e_t"), static=True)
        self.rec.log("metrics/threshold", rr.SeriesLines(names="threshold θ"), static=True)
        self.rec.log("metrics/plan_cost", rr.SeriesLines(names="plan cost"), static=True)
        self.rec.log("metrics/change", rr.SeriesLines(names="changed fraction (plan)"), static=True)
        self.rec.log(
            "metrics/keyframe_cost",
            rr.SeriesPoints(markers="diamond", marker_sizes=6, names="keyframe"),
            static=True,
        )
        self.rec.log(
            "metrics/saving",
            rr.SeriesPoints(markers="diamond", marker_sizes=6, names="saved by keeping it"),
            static=True,
        )
        self.rec.log("metrics/price", rr.SeriesLines(names="price of a keyframe"), static=True)
        self._log_times: dict[int, int] = {}  # frames whose plan cost is still to come
        self._offline, self._top = plan, 0.0  # the plan's largest finite saving or price
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    def note(self, name: str, text: str) -> None:
        """A line the viewer shows beside the recording (``notes/<name>``), as where the poses
        came from when the log had none."""
        self.rec.log(f"notes/{name}", rr.TextDocument(text), static=True)

    def _small(self, image: np.ndarray, nearest: bool = False, factor: float = 1.0) -> np.ndarray:
        scale = self.scale * factor
        if scale == 1.0:
            return image
        h, w = image.shape[:2]
        size = (max(1, round(w * scale)), max(1, round(h * scale)))
        return cv2.resize(
            image, size, interpolation=cv2.INTER_NEAREST if nearest else cv2.INTER_AREA
        )

    def _at(self, index: int, log_time_ns: int) -> None:
        self.rec.set_time("frame", sequence=index)
        self.rec.set_time("log_time", timestamp=np.datetime64(log_time_ns, "ns"))

    def _plan(self, decision: Decision, log_time_ns: int) -> None:
        """An offline plan's figures: each frame's cost and changed fraction at that frame once
        it is settled (a dropped frame's by its next keyframe: logged back at the frame's own
        time) with its changed region, and at a keyframe what keeping it saved."""
        if not decision.costs:
            self._log_times[decision.frame_index] = log_time_ns
            return
        rec = self.rec
        for item in decision.costs:
            self._at(item.frame_index, self._log_times.pop(item.frame_index, log_time_ns))
            rec.log("metrics/plan_cost", rr.Scalars(item.cost))
            rec.log("metrics/change", rr.Scalars(item.change))
            if item.region is not None:  # where its two keyframes disagree about the scene
                png = _png(item.region.view(np.uint8) * 255)
                rec.log("debug/change", rr.EncodedImage(contents=png, media_type="image/png"))
            if item.frame_index == decision.frame_index and decision.is_keyframe:
                rec.log("metrics/keyframe_cost", rr.Scalars(item.cost))
        self._at(decision.frame_index, log_time_ns)
        saving = decision.saving
        if saving is not None:
            rec.log("metrics/price", rr.Scalars(saving.price))
            self._top = max(self._top, saving.price)
            if np.isfinite(saving.saving):
                rec.log("metrics/saving", rr.Scalars(saving.saving))
                self._top = max(self._top, saving.saving)

    def log(self, frame: Frame, decision: Decision, log_time_ns: int | None = None) -> None:
        rec = self.rec
        at = log_time_ns or frame.timestamp_ns
        self._plan(decision, at)
        self._at(frame.index, at)
        cam = frame.camera.scaled(self.scale)
        pose = frame.pose
        rec.log(
            "world/camera",
            rr.Transform3D(translation=pose[:3, 3], mat3x3=pose[:3, :3]),
            rr.Pinhole(
                image_from_camera=cam.K,
                resolution=[cam.width, cam.height],
                image_plane_distance=0.3,
            ),
        )
        rec.log(
            "world/camera/rgb",
            rr.EncodedImage(
                contents=_jpeg(
                    cv2.cvtColor(self._small(frame.rgb), cv2.COLOR_RGB2BGR), RGB_QUALITY
                ),
                media_type="image/jpeg",
            ),
        )
        # centimetres: sensor noise in mm does not compress, and the viewer needs no more
        small_depth = self._small(frame.depth, nearest=True, factor=DEPTH_FACTOR)
        depth_cm = np.clip(np.rint(np.nan_to_num(small_depth) * 100), 0, 65535).astype(np.uint16)
        rec.log(
            "world/camera/depth",
            rr.EncodedDepthImage(blob=_png(depth_cm), media_type="image/png", meter=100.0),
        )
        debug = decision.debug
        if debug is not None:  # downscaled first, then mapped: a quarter of the pixels
            warped_jpeg = _jpeg(_to8(self._small(debug.warped)), WARPED_QUALITY)
            rec.log("debug/warped", rr.EncodedImage(contents=warped_jpeg, media_type="image/jpeg"))
            # the diagnostic maps at half the image scale: smooth, and a quarter of the bytes
            current = self._small(debug.current, factor=MAP_FACTOR)
            warped = self._small(debug.warped, factor=MAP_FACTOR)
            mask = self._small(debug.mask.astype(np.uint8), nearest=True, factor=MAP_FACTOR) > 0
            residual = residual_map(current, warped, mask)
            residual = residual / max(float(residual.max()), 1e-6)
            rec.log(
                "debug/residual",
                rr.EncodedImage(
                    contents=_jpeg(cv2.applyColorMap(_to8(residual), cv2.COLORMAP_INFERNO)),
                    media_type="image/jpeg",
                ),
            )
            ssim = dissimilarity(self._small(debug.ssim_map, factor=MAP_FACTOR))
            rec.log(
                "debug/ssim",
                rr.EncodedImage(
                    contents=_jpeg(cv2.applyColorMap(_to8(ssim), cv2.COLORMAP_VIRIDIS)),
                    media_type="image/jpeg",
                ),
            )
            rec.log(
                "debug/mask",
                rr.EncodedImage(contents=_png(mask.astype(np.uint8) * 255), media_type="image/png"),
            )
        for name in METRICS:
            value = getattr(decision, name)
            if np.isfinite(value):
                rec.log(f"metrics/{name}", rr.Scalars(value))
        self._trajectory.append(pose[:3, 3].copy())
        if decision.is_keyframe:
            rec.log("metrics/keyframe", rr.Scalars(decision.error))
            rec.log("events/keyframes", rr.TextLog(_event(decision), level=rr.TextLogLevel.INFO))
            path = f"world/keyframes/{decision.frame_index}"
            rec.log(
                path,
                rr.Transform3D(translation=pose[:3, 3], mat3x3=pose[:3, :3]),
                rr.Pinhole(
                    image_from_camera=cam.K,
                    resolution=[cam.width, cam.height],
                    image_plane_distance=0.2,
                    color=KEYFRAME_COLOUR,
                    line_width=0.004,
                ),
                static=True,
            )
            if self.points:
                self._points(decision.frame_index, frame)

    def _points(self, index: int, frame: Frame) -> None:
        """About :data:`POINTS` pixels of a keyframe with depth, in world coordinates, in colour."""
        c, pose = frame.camera, frame.pose
        step = max(1, round(np.sqrt(c.width * c.height / POINTS)))
        v, u = np.mgrid[0 : c.height : step, 0 : c.width : step]
        z = frame.depth[v, u]
        ok = np.isfinite(z) & (z > 0)
        xyz = np.stack([(u[ok] - c.cx) * z[ok] / c.fx, (v[ok] - c.cy) * z[ok] / c.fy, z[ok]], -1)
        world = xyz @ pose[:3, :3].T + pose[:3, 3]
        self.rec.log(
            f"world/points/{index}",
            rr.Points3D(world, colors=frame.rgb[v, u][ok], radii=POINT_RADIUS),
            static=True,
        )

    def finish(self) -> None:
        """Logs what needs the whole run (the trajectory line, the savings plot's range) and
        flushes; once."""
        if self._offline and self._top > 0:
            self.rec.send_blueprint(blueprint(True, 1.15 * self._top))
            self._top = 0.0
        if self._trajectory:
            self.rec.log(
                "world/trajectory",
                rr.LineStrips3D([np.array(self._trajectory)], radii=0.005),
                static=True,
            )
            self._trajectory = []
        self._flush()

    def _flush(self) -> None:
        """Waits until every message logged has reached the sinks, a second at a time: Rerun's
        flush holds the main thread (no signal handler runs meanwhile), and once its file
        writer has died of a full disk, Rerun 0.41 never ends a flush, a disconnect or its
        shutdown at exit. Between waits a signal ends the run, and a file that takes no more
        bytes ends it with the reason (ProcessingError)."""
        while True:
            try:
                self.rec.flush(timeout_sec=FLUSH_WAIT_S)
                return
            except RuntimeError as exc:
                stopped = "timed out" not in str(exc).lower()  # else: still writing, or stuck
                said = str(exc)
            check_signals()
            why = next(filter(None, map(unwritable, self._files)), None)
            if why or stopped:
                raise ProcessingError(f"cannot write the recording: {why or said}")

    def close(self) -> None:
        """Finishes the recording and flushes its sinks (once; later calls do nothing). Where
        that fails, Rerun is not asked to disconnect or shut down (it would wait forever)."""
        if self._closed:
            return
        self._closed = True
        try:
            self.finish()
        except BaseException:
            rr.unregister_shutdown()
            STUCK.append(self.rec)  # its finalizer would wait for the dead writer forever
            raise
        self.rec.disconnect()
        if self._serve_dir is not None:
            self._serve_dir.cleanup()
