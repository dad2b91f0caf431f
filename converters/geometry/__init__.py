"""Geometry of RGB-D frames, on arrays and camera models: no messages, no logs.

- :mod:`.registration`: depth of its own camera registered into the colour camera (each pixel's
  footprint as ``rs2::align``, or a point a pixel as depth_image_proc).
- :mod:`.odometry`: poses of a log that has none (RGB-D odometry, frame to reference), over
  :mod:`.rgbd_align` (one alignment, Open3D's hybrid solver driven level by level).

May import :mod:`..interface` and the frame model only (Open3D lazily, an extra). A new geometric
step takes arrays, camera models and 4x4 transforms; the layer that has the messages (the
ROS-like layer, a container) builds them.
"""
