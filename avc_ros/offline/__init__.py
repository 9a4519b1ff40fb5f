"""Offline runs of the core: the chapter's scenarios (``avc sim``, ``avc identify-msd``: :mod:`.scenarios`) and
sweeps of scenario libraries (``avc sweep``: :mod:`.sweep`)."""
