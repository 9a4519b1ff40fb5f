"""Writing a run's results: metrics.json (NaN and inf, which JSON cannot spell, become null)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np


def _json_safe(value):
    """NaN and inf have no JSON spelling; they become null."""
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value


def write_metrics(path: Path, metrics: dict) -> None:
    """``metrics`` as indented JSON at ``path``; raises OutputError (one line: the path and why) if it cannot."""
    from ..bag import writing

    with writing(path):
        path.write_text(json.dumps(_json_safe(metrics), indent=2, sort_keys=False) + "\n")
