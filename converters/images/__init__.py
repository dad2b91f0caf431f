"""Image decoding: the bytes of one image message into pixels, with no image bomb.

- :mod:`.encoded`: :class:`~.encoded.ImageMsg`, an image as a log carries it.
- :mod:`.sizes`: the size a PNG or JPEG header declares, checked before decoding.
- :mod:`.encodings`: raw ``sensor_msgs/Image`` encodings as cv_bridge converts them.
- :mod:`.transports`: image_transport's ``compressed`` and ``compressedDepth`` (and RVL).
- :mod:`.video`: video-coded colour (H.264/H.265/AV1/VP9) decoded in log order, with
  :mod:`.picture_size` (the picture size each packet declares, before decoding).
- :mod:`.decode`: one ``ImageMsg`` decoded, whatever its transport.

May import :mod:`..interface` and the frame model only: never the ROS-like layer or a container
(an image knows nothing of the log it came from). To add an encoding: its conversion beside its
kind (a raw encoding in :mod:`.encodings`, a compressed format in :mod:`.transports`), checked
against an encoder written from the reference implementation (CONTRIBUTING.md).
"""
