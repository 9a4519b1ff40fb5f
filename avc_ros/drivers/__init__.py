"""Plant drivers hosted by the plant node: read() the measured state, write() the force."""
