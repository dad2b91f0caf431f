"""The interface every reader implements, and the options every reader takes.

- :mod:`.source`: :class:`~.source.FrameSource` (what ``open_source`` returns: frames, their
  count, what was skipped), :class:`~.source.LogReader` (what a ROS-like container gives the
  stream: topics and decoded messages), the one opener of regular files, decoding on two threads.
- :mod:`.options`: :class:`~.options.SourceOptions` (every ``--`` option a reader takes) and the
  ``--from``/``--to`` window every reader applies before decoding.

May import the frame model (``akfs_log.frames``, ``errors``) only: it is the bottom of the
converters, and every family imports it.
"""
