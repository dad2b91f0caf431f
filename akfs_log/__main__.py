"""``python -m akfs_log``: the command line, as the ``akfs-log`` script runs it."""

from .entry import entry

entry()
