"""metadata.yaml, the rosbag2 bag's description beside the .mcap file: writing it, and finding the file it names."""

from __future__ import annotations

from pathlib import Path

import yaml

from .errors import BagError

METADATA_FILE = "metadata.yaml"


def bagfile_information(
    file_name: str, topics: list[tuple[str, str, str, int]], start_ns: int, duration_ns: int, custom: dict | None
) -> dict:
    """metadata.yaml's content (rosbag2 Jazzy, version 9) for one file; ``topics``: (name, type, qos YAML, count)."""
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
                        "type_description_hash": "",
                    },
                    "message_count": n,
                }
                for name, msgtype, qos, n in topics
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


def find_mcap(path: str | Path) -> Path:
    """The .mcap file of a bag directory (via metadata.yaml when present) or a bare .mcap file."""
    path = Path(path)
    if not path.exists():
        raise BagError(f"{path}: no such bag or file")
    if path.is_file():
        return path
    meta = path / METADATA_FILE
    if meta.is_file():
        try:
            info = yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
            files = info.get("relative_file_paths") or [f["path"] for f in info.get("files", [])]
        except (yaml.YAMLError, KeyError, TypeError):
            raise BagError(f"{meta}: not a rosbag2 metadata file") from None
        if info.get("storage_identifier") != "mcap":
            raise BagError(f"{meta}: storage {info.get('storage_identifier')!r}; only mcap bags are supported")
        for name in files:
            if (path / name).is_file():
                return path / name
        raise BagError(f"{meta}: lists {files}, none of which exists in {path}")
    found = sorted(path.glob("*.mcap"))
    if not found:
        raise BagError(f"{path}: no metadata.yaml and no .mcap file in the directory")
    return found[0]
