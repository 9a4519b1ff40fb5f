"""Plant drivers behind one interface (:mod:`avc_ros.drivers.base`), and the safety limits every host applies."""

from .base import Driver, DriverError, Sample, available, load

__all__ = ["Driver", "DriverError", "Sample", "available", "load"]
