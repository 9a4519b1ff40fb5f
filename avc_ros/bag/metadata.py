"""metadata.yaml, the rosbag2 bag's description beside the .mcap file: writing it, and finding the file it names."""

from __future__ import annotations

from pathlib import Path

import yaml

from .errors import BagError

METADATA_FILE = "metadata.yaml"


def bagfile_information(
    file_name: str, topics: list[tuple[str, str, str, int, str]], start_ns: int, duration_ns: int, custom: dict | None
) -> dict:
    """metadata.yaml's content (rosbag2 Jazzy, version 9) for one file; ``topics``: (name, type, qos YAML, count,
    type description hash)."""
    count = sum(t[3] for t in topics)
    return {
        "rosbag2_bagfile_information": {
            "version": 9,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration_ns},
            "starting_time": {"nanoseconds_since_epoch": start_ns},
            "message_count": count,
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": name,
                        "type": msgtype,
                        "serialization_format": "cdr",
                        "offered_qos_profiles": yaml.safe_load(qos) if qos else [],
                        "type_description_hash": digest,
                    },
                    "message_count": n,
                }
                for name, msgtype, qos, n, digest in topics
            ],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [file_name],
            "files": [
                {
                    "path": file_name,
                    "starting_time": {"nanoseconds_since_epoch": start_ns},
                    "duration": {"nanoseconds": duration_ns},
                    "message_count": count,
                }
            ],
            "custom_data": custom or None,
            "ros_distro": "jazzy",
        }
    }


def _value(v) -> str:
    text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


def read_information(meta: Path) -> tuple[str, list[str]]:
    """The storage identifier and the file names of a metadata.yaml; BagError naming the key and value if wrong."""
    try:
        text = meta.read_bytes().decode("utf-8")
    except UnicodeDecodeError as e:
        raise BagError(f"{meta}: not UTF-8 text (byte {e.start}); not a rosbag2 metadata file") from None
    except OSError as e:
        raise BagError(f"{meta}: cannot read: {e.strerror or e}") from None
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as e:
        where = getattr(e, "problem_mark", None)
        at = f" (line {where.line + 1})" if where is not None else ""
        raise BagError(f"{meta}: not valid YAML{at}; not a rosbag2 metadata file") from None
    except RecursionError:
        raise BagError(f"{meta}: nested too deeply; not a rosbag2 metadata file") from None
    key = "rosbag2_bagfile_information"
    if not isinstance(doc, dict) or key not in doc:
        raise BagError(f"{meta}: expected a mapping with the key {key}; not a rosbag2 metadata file")
    info = doc[key]
    if not isinstance(info, dict):
        raise BagError(f"{meta}: {key} = {_value(info)}: expected a mapping")
    storage = info.get("storage_identifier")
    if storage != "mcap":
        raise BagError(f"{meta}: storage {storage!r}; only mcap bags are supported")
    names = info.get("relative_file_paths")
    if names:
        if not isinstance(names, list):
            raise BagError(f"{meta}: relative_file_paths = {_value(names)}: expected a list of file names")
        for i, name in enumerate(names):
            if not isinstance(name, str) or not name:
                raise BagError(f"{meta}: relative_file_paths[{i}] = {_value(name)}: expected a file name")
        return storage, names
    files = info.get("files") or []
    if not isinstance(files, list):
        raise BagError(f"{meta}: files = {_value(files)}: expected a list of mappings with a path")
    names = []
    for i, entry in enumerate(files):
        name = entry.get("path") if isinstance(entry, dict) else None
        if not isinstance(name, str) or not name:
            raise BagError(f"{meta}: files[{i}] = {_value(entry)}: expected a mapping with a path (a file name)")
        names.append(name)
    return storage, names


def _regular(path: Path) -> Path:
    """``path`` if it is a regular file; BagError if it is something else (a FIFO would block the read forever)."""
    import stat

    try:
        mode = path.stat().st_mode
    except OSError as e:
        raise BagError(f"{path}: cannot read: {e.strerror or e}") from None
    if not stat.S_ISREG(mode):
        kind = "a FIFO" if stat.S_ISFIFO(mode) else "a directory" if stat.S_ISDIR(mode) else "not a regular file"
        raise BagError(f"{path}: {kind}, not a bag file; a bag's .mcap files are regular files")
    return path


def _natural(path: Path):
    """Sort key: ``bag_2.mcap`` before ``bag_10.mcap`` (rosbag2 numbers the files of a split bag)."""
    import re

    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", path.name)]


def bag_files(path: str | Path) -> tuple[list[Path], list[str]]:
    """The .mcap files of a bag, in order, and the names its metadata.yaml lists that are not there.

    ``path`` is a bare .mcap file, or a bag directory: the files its metadata.yaml lists (a bag split by
    ``ros2 bag record --max-bag-size`` has several), else every ``*.mcap`` in it. Each must be a regular file
    (BagError otherwise: a FIFO would block the read). BagError when none exists.
    """
    path = Path(path)
    if not path.exists():
        raise BagError(f"{path}: no such bag or file")
    if not path.is_dir():
        return [_regular(path)], []
    meta = path / METADATA_FILE
    if meta.exists() and not meta.is_dir():
        _, names = read_information(_regular(meta))
        found = [_regular(path / name) for name in names if (path / name).exists()]
        if not found:
            raise BagError(f"{meta}: lists {names}, none of which exists in {path}")
        return found, [name for name in names if not (path / name).exists()]
    found = sorted(path.glob("*.mcap"), key=_natural)
    if not found:
        raise BagError(f"{path}: no metadata.yaml and no .mcap file in the directory")
    return [_regular(f) for f in found], []


def find_mcap(path: str | Path) -> Path:
    """The (first) .mcap file of a bag directory (via metadata.yaml when present) or a bare .mcap file."""
    return bag_files(path)[0][0]
