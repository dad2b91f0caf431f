"""Records frames with librealsense's own recorder (pyrealsense2's ``software_device`` and
``recorder``): what the RealSense Viewer's Record button writes, a ROS 1 ``.bag`` from
pyrealsense2 2.57, an ``.db3`` from 2.58+. Run in a subprocess with the wanted pyrealsense2 on
PYTHONPATH (tests/converters/containers/test_realsense.py):
``python realsense_recorder.py frames.npz OUT``.

The npz holds ``color`` (N x H x W x 3 uint8, rgb8), ``depth`` (N x h x w uint16 Z16 steps),
``units`` (metres per step), ``color_k`` and ``depth_k`` (fx, fy, cx, cy), ``rotation`` (3x3,
depth to colour) and ``translation`` (3, m): the extrinsic ``p_color = R p_depth + t``.
"""

import sys

import numpy as np
import pyrealsense2 as rs


def stream(kind, fmt, uid, image, k, bpp):
    s = rs.video_stream()
    s.type, s.index, s.uid, s.fps, s.bpp, s.fmt = kind, 0, uid, 30, bpp, fmt
    s.height, s.width = image.shape[:2]
    intrinsics = rs.intrinsics()
    intrinsics.width, intrinsics.height = s.width, s.height
    intrinsics.fx, intrinsics.fy, intrinsics.ppx, intrinsics.ppy = (float(v) for v in k)
    intrinsics.model = rs.distortion.none
    s.intrinsics = intrinsics
    return s


def main(source: str, out: str) -> None:
    data = np.load(source)
    color, depth = data["color"], data["depth"]
    device = rs.software_device()
    depth_sensor, color_sensor = device.add_sensor("Depth"), device.add_sensor("Color")
    depth_profile = depth_sensor.add_video_stream(
        stream(rs.stream.depth, rs.format.z16, 0, depth[0], data["depth_k"], 2)
    )
    color_profile = color_sensor.add_video_stream(
        stream(rs.stream.color, rs.format.rgb8, 1, color[0], data["color_k"], 3)
    )
    depth_sensor.add_read_only_option(rs.option.depth_units, float(data["units"]))
    extrinsic = rs.extrinsics()
    extrinsic.rotation = np.asarray(data["rotation"], float).T.ravel().tolist()  # column-major
    extrinsic.translation = np.asarray(data["translation"], float).tolist()
    depth_profile.register_extrinsics_to(color_profile, extrinsic)
    recorder = rs.recorder(out, device)
    queue = rs.frame_queue(10)
    depth_sensor.open(depth_profile)
    color_sensor.open(color_profile)
    depth_sensor.start(queue)
    color_sensor.start(queue)
    for number in range(len(color)):
        for sensor, profile, image, bpp in (
            (depth_sensor, depth_profile, depth[number], 2),
            (color_sensor, color_profile, color[number], 3),
        ):
            frame = rs.software_video_frame()
            frame.pixels = np.ascontiguousarray(image)
            frame.bpp, frame.stride = bpp, image.shape[1] * bpp
            frame.timestamp = 1000.0 + number * 1000.0 / 30  # ms, the device clock
            frame.domain = rs.timestamp_domain.hardware_clock
            frame.frame_number = number
            frame.profile = profile.as_video_stream_profile()
            sensor.on_video_frame(frame)
        while queue.poll_for_frame():
            pass
    for sensor in (depth_sensor, color_sensor):
        sensor.stop()
        sensor.close()
    recorder.pause()
    del recorder


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
