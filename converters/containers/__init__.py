"""One module per input format: how its files are laid out and read.

- :mod:`.mcap` (with :mod:`.mcap_records`, the data section by record headers and byte range,
  and :mod:`.mcap_index`, what the summary tells without reading a chunk).
- :mod:`.rosbag`: ROS 1 bags, rosbag2 folders and their ``.db3`` (with :mod:`.bag_records`,
  :mod:`.bag_files` and :mod:`.bag_metadata`).
- :mod:`.tum`: TUM RGB-D and Bonn folders (with :mod:`.tum_lists`, their text files).
- :mod:`.realsense`: the RealSense SDK's recordings, a :class:`~..roslike.cameras.Layout` of a
  bag.

Each registers itself in the registry (``FORMATS`` in converters/__init__.py) by name: a reader of
a ROS-like log defines ``open_log(path, options)`` returning a
:class:`~..interface.source.LogReader`; a folder of images ``open_frames(path, options)``
returning a :class:`~..interface.source.FrameSource`; a device layout ``LAYOUT``. May import every
family below (:mod:`..roslike`, :mod:`..images`, :mod:`..geometry`, :mod:`..interface`) and the
record-level helpers here; a format never imports another's reader (import-linter's
independence contract). Adding a format: CONTRIBUTING.md.
"""
