"""rosbag2 bags in the MCAP storage format: writing (for the recorder) and reading (for analysis, replay).

Needs no rclpy. One module per job, in the manner of the mcap library:

- :mod:`.writer`   -- :class:`BagWriter`, a context manager that finishes the bag on leaving
- :mod:`.reader`   -- :class:`Recording`, :func:`read_recording` (finished, cut-short or damaged files)
- :mod:`.records`  -- the bounded, damage-tolerant walk over an MCAP file's records under the reader
- :mod:`.summary`  -- the fast reader of a finished file through its summary (``avc analyze``), else :mod:`.reader`
- :mod:`.columns`  -- the fixed-column decoder (:func:`columns`, :func:`fixed_columns`)
- :mod:`.recover`  -- :func:`recover`, :func:`recovery_report`, :func:`write_copy`
- :mod:`.info`     -- :func:`bag_info` (what ``avc bag info`` prints, as data)
- :mod:`.metadata` -- metadata.yaml (:func:`find_mcap`, with every key checked)
- :mod:`.profile`  -- the graph's topics and types, schema text, type hashes, stamps, QoS
- :mod:`.errors`   -- :class:`BagError`; :class:`OutputError` (a file the library could not write)
"""

from .columns import columns, field_value, fixed_columns
from .errors import BagError, OutputError, writing
from .info import BagInfo, TopicInfo, bag_info
from .metadata import METADATA_FILE, bag_files, find_mcap
from .profile import (
    GAPS_METADATA,
    GRAPH_TOPICS,
    LATCHED_TOPICS,
    PARAMETERS_METADATA,
    STAMPED_TYPES,
    message_definition,
    qos_yaml,
    source_time_ns,
    type_hash,
    typestore,
)
from .reader import Loss, Recording, merged, read_recording
from .recover import RECOVERY_METADATA, recover, recovery_report, write_copy
from .writer import BagWriter, Topic

__all__ = [
    "GRAPH_TOPICS",
    "LATCHED_TOPICS",
    "METADATA_FILE",
    "GAPS_METADATA",
    "PARAMETERS_METADATA",
    "STAMPED_TYPES",
    "RECOVERY_METADATA",
    "BagError",
    "BagInfo",
    "BagWriter",
    "Loss",
    "OutputError",
    "Recording",
    "Topic",
    "TopicInfo",
    "bag_info",
    "columns",
    "field_value",
    "bag_files",
    "find_mcap",
    "fixed_columns",
    "merged",
    "message_definition",
    "qos_yaml",
    "read_recording",
    "recover",
    "recovery_report",
    "source_time_ns",
    "type_hash",
    "typestore",
    "write_copy",
    "writing",
]
