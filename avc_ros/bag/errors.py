"""The errors of the bag package."""

from __future__ import annotations


class BagError(Exception):
    """A recording that cannot be used; the message names the file and what is wrong."""
