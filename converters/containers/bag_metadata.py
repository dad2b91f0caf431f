"""A rosbag2 folder's metadata.yaml, checked field by field before rosbags reads it: rosbags
takes each field as it comes, so a field of the wrong type reached the user as Python's words
("'>' not supported between instances of 'str' and 'int'", "'NoneType' object is not
subscriptable", "please report issue"). The fields and their types are rosbag2's
(rosbag2_storage's ``BagMetadata`` as its YAML converter writes it, versions 1 to 9), those that
rosbags and akfs-log read; others are left alone.

May import the frame model only: never selection, sinks, numba or rerun (docs/ARCHITECTURE.md).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from akfs_log.errors import InputError

VERSIONS = range(1, 10)  # the metadata versions rosbags reads
STORAGES = ("sqlite3", "mcap")
COMPRESSION_MODES = ("", "none", "file", "message")
MAX_BYTES = 64 << 20  # a metadata.yaml of a 10,000-file bag is a few MB


class _FieldError(ValueError):
    pass


def _get(table: dict, key: str, where: str, optional: bool = False) -> Any:
    if key not in table:
        if optional:
            return None
        raise _FieldError(f"{where}.{key} is missing")
    return table[key]


def _mapping(value: Any, where: str) -> dict:
    if not isinstance(value, dict):
        raise _FieldError(f"{where} must be a mapping, got {_shown(value)}")
    return value


def _integer(value: Any, where: str, least: int | None = 0, allowed: range | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise _FieldError(f"{where} must be an integer, got {_shown(value)}")
    if least is not None and value < least:
        raise _FieldError(f"{where} must be at least {least}, got {value}")
    if allowed is not None and value not in allowed:
        raise _FieldError(
            f"{where} is {value}: rosbag2 metadata versions {allowed[0]} to {allowed[-1]} are read"
        )
    return value


def _text(value: Any, where: str, empty: bool = True) -> str:
    if not isinstance(value, str) or (not empty and not value):
        what = "a string" if empty else "a non-empty string"
        raise _FieldError(f"{where} must be {what}, got {_shown(value)}")
    return value


def _list(value: Any, where: str) -> list:
    if not isinstance(value, list):
        raise _FieldError(f"{where} must be a list, got {_shown(value)}")
    return value


def _shown(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _check(document: Any) -> None:
    info = _mapping(
        _get(_mapping(document, "the document"), "rosbag2_bagfile_information", "the document"),
        "rosbag2_bagfile_information",
    )
    top = "rosbag2_bagfile_information"
    _integer(_get(info, "version", top), f"{top}.version", None, VERSIONS)
    storage = _text(_get(info, "storage_identifier", top), f"{top}.storage_identifier")
    if storage not in STORAGES:
        raise _FieldError(
            f"{top}.storage_identifier is {storage!r}: rosbags reads {' and '.join(STORAGES)}"
        )
    for k, path in enumerate(
        _list(_get(info, "relative_file_paths", top), f"{top}.relative_file_paths")
    ):
        _text(path, f"{top}.relative_file_paths[{k}]", empty=False)
    duration = _mapping(_get(info, "duration", top), f"{top}.duration")
    _integer(_get(duration, "nanoseconds", f"{top}.duration"), f"{top}.duration.nanoseconds")
    start = _mapping(_get(info, "starting_time", top), f"{top}.starting_time")
    _integer(
        _get(start, "nanoseconds_since_epoch", f"{top}.starting_time"),
        f"{top}.starting_time.nanoseconds_since_epoch",
        None,
    )
    _integer(_get(info, "message_count", top), f"{top}.message_count")
    for key in ("compression_format", "ros_distro"):
        value = _get(info, key, top, optional=True)
        if value is not None:
            _text(value, f"{top}.{key}")
    mode = info.get("compression_mode", "")  # rosbags: a string if it is there at all
    if _text(mode, f"{top}.compression_mode").lower() not in COMPRESSION_MODES:
        raise _FieldError(
            f"{top}.compression_mode is {mode!r}: one of file, message or none is read"
        )
    topics = _list(_get(info, "topics_with_message_count", top), f"{top}.topics_with_message_count")
    for k, entry in enumerate(topics):
        where = f"{top}.topics_with_message_count[{k}]"
        entry = _mapping(entry, where)
        _integer(_get(entry, "message_count", where), f"{where}.message_count")
        meta = _mapping(_get(entry, "topic_metadata", where), f"{where}.topic_metadata")
        where += ".topic_metadata"
        _text(_get(meta, "name", where), f"{where}.name", empty=False)
        _text(_get(meta, "type", where), f"{where}.type", empty=False)
        _text(_get(meta, "serialization_format", where), f"{where}.serialization_format")
        hash_ = _get(meta, "type_description_hash", where, optional=True)
        if hash_ is not None:
            _text(hash_, f"{where}.type_description_hash")
        _profiles(_get(meta, "offered_qos_profiles", where, optional=True), where)
    files = _get(info, "files", top, optional=True)
    if files is not None:
        for k, entry in enumerate(_list(files, f"{top}.files")):
            _mapping(entry, f"{top}.files[{k}]")
    custom = _get(info, "custom_data", top, optional=True)
    if custom is not None:
        _mapping(custom, f"{top}.custom_data")


def _profiles(value: Any, where: str) -> None:
    """``offered_qos_profiles``: a list, or (versions before 9) a YAML document of one in a
    string; a string that is no YAML is left for rosbags to say so."""
    from ruamel.yaml import YAML
    from ruamel.yaml.error import YAMLError

    if isinstance(value, str):
        try:
            value = YAML(typ="safe").load(value)
        except (YAMLError, ValueError, RecursionError):
            return
    if value is not None and not isinstance(value, list):
        raise _FieldError(
            f"{where}.offered_qos_profiles must be a list of profiles, got {_shown(value)}"
        )


def check_metadata(folder: Path) -> None:
    """Refuses, in one line naming the field, a metadata.yaml of ``folder`` that is not YAML or
    whose fields are not what rosbag2 writes; a folder without one is left to the readers."""
    from ruamel.yaml import YAML
    from ruamel.yaml.error import YAMLError

    path = folder / "metadata.yaml"
    if not path.is_file():
        return
    if path.stat().st_size > MAX_BYTES:
        raise InputError(f"{path}: {path.stat().st_size >> 20} MiB, not a bag's metadata")
    text = path.read_text(errors="replace")
    try:
        document = YAML(typ="safe").load(text)
    except YAMLError as exc:
        said = " ".join(str(exc).split())
        raise InputError(
            f"{folder}: not a readable ROS bag (metadata.yaml is not YAML: {said})"
        ) from None
    except (ValueError, RecursionError) as exc:
        raise InputError(f"{folder}: not a readable ROS bag (metadata.yaml: {exc})") from None
    try:
        _check(document)
    except _FieldError as exc:
        raise InputError(f"{folder}: not a readable ROS bag (metadata.yaml: {exc})") from None
