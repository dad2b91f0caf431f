"""``python -m akfs_log``: the command line, as the ``akfs-log`` script runs it."""

from .cli import entry

entry()
