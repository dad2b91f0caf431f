"""A rosbag2 folder's storage files, whatever their names, checked before rosbags opens them; a
file-compressed one (``compression_mode: file``) inflated here, as a stream with limits, into a
private folder rosbags then reads as an uncompressed bag.

rosbags inflates a file-compressed bag's storage files whole into the temp folder (a 256 KB bag:
8 GB of disk for 40 s), and looks only at what metadata.yaml names: so the names are not
trusted, every regular file is looked at by its first bytes (an MCAP's chunks are checked for
inflation), and a zstd file is inflated at most to :func:`inflation_limit` bytes. The private
folder is in the run's scratch folder (:func:`akfs_log.scratch.run_folder`, ``akfs-run-<pid>-*``
in the temp folder), removed when the log is closed, at exit (after a signal too:
:data:`akfs_log.errors.TEMPORARIES`), or with its scratch folder by the next run of any command
(a killed run's, once its pid is gone).

May import the frame model only: never selection, sinks, numba or rerun (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

import atexit
import os
import re
import shutil
import tempfile
from pathlib import Path

from akfs_log.errors import TEMPORARIES, ConfigError, InputError, ProcessingError
from akfs_log.scratch import run_folder

from ..interface.source import open_regular
from . import mcap_records
from .bag_metadata import check_metadata

ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"
MCAP_MAGIC = b"\x89MCAP"
RATIO = 100  # a storage file may inflate to 100 times its size (sensor data: 1.5-5)
MAX_FILES = 10_000  # files of a bag folder looked at


def inflation_limit(stored: int) -> int:
    """The most a storage file of ``stored`` bytes may inflate to: :data:`RATIO` times, and at
    least the chunk limit (AKFS_MAX_CHUNK_MIB)."""
    return max(mcap_records.max_chunk_bytes(), RATIO * stored)


def storage_files(folder: Path) -> list[Path]:
    """Every regular file of a rosbag2 folder but its metadata.yaml (a symlink: its target's)."""
    found = []
    for entry in sorted(folder.iterdir())[:MAX_FILES]:
        if entry.name != "metadata.yaml" and entry.is_file():
            found.append(entry)
    return found


def check_folder(folder: Path) -> tuple[Path, bool]:
    """Checks every storage file of ``folder`` (MCAP chunks for inflation); returns the folder
    rosbags should read (``folder`` itself, or for a file-compressed bag an inflated copy) and
    whether its messages are zstd-compressed one by one (``compression_mode: message``): then
    the folder is a copy that says they are not, and :func:`inflate_message` inflates each
    payload with the limit (rosbags would inflate a 6 GB frame in one allocation)."""
    check_metadata(folder)
    compressed = []
    for part in storage_files(folder):
        with open_regular(part, folder) as f:
            head = f.read(8)
            if head.startswith(MCAP_MAGIC):
                f.seek(0)
                mcap_records.check_inflation(f, part)
            elif head.startswith(ZSTD_MAGIC):
                compressed.append(part)
    meta = folder / "metadata.yaml"
    text = meta.read_text(errors="replace") if meta.is_file() else ""
    if re.search(r"compression_mode:\s*['\"]?message", text):
        return _inflated_copy(folder, [], text), True
    if not compressed or not re.search(r"compression_mode:\s*['\"]?file", text):
        return folder, False
    return _inflated_copy(folder, compressed, text), False


def inflate_message(data: bytes, where: str) -> bytes:
    """One zstd-compressed message payload, inflated as a stream to at most the chunk limit."""
    import io

    import zstandard

    limit = mcap_records.max_chunk_bytes()
    try:
        reader = zstandard.ZstdDecompressor().stream_reader(io.BytesIO(data))
        out = reader.read(limit + 1)
    except zstandard.ZstdError as exc:
        raise InputError(f"{where}: a message does not decompress as zstd ({exc})") from None
    if len(out) > limit:
        raise InputError(
            f"{where}: a zstd-compressed message inflates to more than {limit >> 20} MiB "
            "(AKFS_MAX_CHUNK_MIB raises the limit); refusing to inflate it"
        )
    return out


def _inflated_copy(folder: Path, compressed: list[Path], metadata: str) -> Path:
    import zstandard

    temp = Path(tempfile.gettempdir()).resolve()
    if temp.is_relative_to(folder.resolve()):
        raise ConfigError(
            f"{folder}: its file-compressed storage would be inflated into TMPDIR ({temp}), "
            "which is inside the bag; set TMPDIR to a folder outside it"
        )
    copy = Path(tempfile.mkdtemp(prefix="inflated-", dir=run_folder()))
    atexit.register(shutil.rmtree, copy, True)
    TEMPORARIES.add(str(copy))  # (and before the console script's os._exit after a signal)
    try:
        for part in storage_files(folder):
            target = copy / part.name
            if part not in compressed:
                os.symlink(part.resolve(), target)
                continue
            limit = inflation_limit(part.stat().st_size)
            with open_regular(part, folder) as src, open(target, "wb") as out:
                reader = zstandard.ZstdDecompressor().stream_reader(src, read_across_frames=True)
                written = 0
                while block := reader.read(1 << 20):
                    written += len(block)
                    if written > limit:
                        raise InputError(
                            f"{part}: the file-compressed storage file inflates to more than "
                            f"{limit >> 20} MiB ({RATIO} times its size, or AKFS_MAX_CHUNK_MIB); "
                            "refusing to inflate it further"
                        )
                    out.write(block)
            with open(target, "rb") as f:
                if f.read(8).startswith(MCAP_MAGIC):
                    f.seek(0)
                    mcap_records.check_inflation(f, part)
        text = re.sub(r"compression_mode:\s*\S+", "compression_mode: ''", metadata, count=1)
        (copy / "metadata.yaml").write_text(text)
    except zstandard.ZstdError as exc:
        shutil.rmtree(copy, ignore_errors=True)
        raise InputError(
            f"{folder}: a storage file does not decompress as the zstd its metadata says ({exc})"
        ) from None
    except OSError as exc:
        shutil.rmtree(copy, ignore_errors=True)
        raise ProcessingError(
            f"cannot inflate {folder}'s file-compressed storage into {copy.parent}: "
            f"{exc.strerror or exc} (TMPDIR chooses the folder)"
        ) from None
    except BaseException:
        shutil.rmtree(copy, ignore_errors=True)
        raise
    return copy
