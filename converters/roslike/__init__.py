"""What every ROS-like log shares (MCAP with ROS 2 or Foxglove schemas, ROS 1 bags, rosbag2):
messages, TF, cameras and their topic roles, pairing, and the frame stream built on them.

- :mod:`.messages`: one view of ROS 1/2 and Foxglove messages, by schema name.
- :mod:`.ros1`: ROS 1 messages deserialised (in MCAP and in bags; bytes after a message
  tolerated as roscpp does).
- :mod:`.tf`: the TF buffer (chains, interpolation, loops refused), and the registration of a
  depth camera by the TF.
- :mod:`.cameras`: RGB-D cameras by namespace, the topic roles, and the :class:`~.cameras.Layout`
  a device's own recordings are read by.
- :mod:`.pairing`: colour and depth paired by header stamp.
- :mod:`.described`: what ``inspect`` prints of a ROS-like log.
- :mod:`.stream`: :class:`~.stream.RosLikeSource`, the frames of any container's
  :class:`~..interface.source.LogReader`.

May import :mod:`..images`, :mod:`..geometry`, :mod:`..interface` and the frame model: never a
container (a format's own rules come in through a :class:`~.cameras.Layout`). A new message
type: its schema name in :mod:`.messages`' sets and a branch of the matching ``as_*``.
"""
