"""rosbag2 bags in the MCAP storage format: writing (for the recorder) and reading (for analysis, replay).

Needs no rclpy. One module per job, in the manner of the mcap library:

- :mod:`.writer`   -- :class:`BagWriter`, a context manager that finishes the bag on leaving
- :mod:`.reader`   -- :class:`Recording`, :func:`read_recording` (finished or cut-short files)
- :mod:`.columns`  -- the fixed-column decoder (:func:`columns`, :func:`fixed_columns`)
- :mod:`.recover`  -- :func:`recover`, :func:`write_copy`
- :mod:`.metadata` -- metadata.yaml (:func:`find_mcap`)
- :mod:`.profile`  -- the graph's topics and types, schema text, stamps, QoS
- :mod:`.errors`   -- :class:`BagError`; :class:`OutputError` (a file the library could not write)
"""

from .columns import columns, field_value, fixed_columns
from .errors import BagError, OutputError, writing
from .metadata import METADATA_FILE, find_mcap
from .profile import (
    GRAPH_TOPICS,
    LATCHED_TOPICS,
    PARAMETERS_METADATA,
    STAMPED_TYPES,
    message_definition,
    qos_yaml,
    source_time_ns,
    typestore,
)
from .reader import Recording, read_recording
from .recover import recover, write_copy
from .writer import BagWriter, Topic

__all__ = [
    "GRAPH_TOPICS",
    "LATCHED_TOPICS",
    "METADATA_FILE",
    "PARAMETERS_METADATA",
    "STAMPED_TYPES",
    "BagError",
    "BagWriter",
    "OutputError",
    "Recording",
    "Topic",
    "columns",
    "field_value",
    "find_mcap",
    "fixed_columns",
    "message_definition",
    "qos_yaml",
    "read_recording",
    "recover",
    "source_time_ns",
    "typestore",
    "write_copy",
    "writing",
]
