"""The shipped sample sequence (installed as ``akfs_log.samples``)."""

from pathlib import Path

SAMPLE_NAME = "walking_160x120"


def sample_path() -> Path:
    """The folder of the shipped sample: a TUM-layout sequence made by ``akfs-log synth``."""
    return Path(__file__).resolve().parent / SAMPLE_NAME
