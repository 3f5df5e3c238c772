"""Errors of demonstration files (docs/bags.md, "Errors"): every unusable bag raises a `BagError` subclass whose
message names the file and what is wrong.

`DemonstrationError` is the base of every demonstration file that cannot be used, bag or .npz; it lives here,
below dac_ros.run.demos (which re-exports it), so that the bag package imports nothing above it."""

from __future__ import annotations


class DemonstrationError(ValueError):
    """A demonstration file that cannot be used (missing, malformed, another task)."""


class BagError(DemonstrationError):
    """A bag that cannot be used; the message names the file and what is wrong."""


class BagNotFoundError(BagError):
    """The path does not exist (or a file that metadata.yaml lists is missing)."""


class EmptyBagError(BagError):
    """The bag holds no messages (or no complete demonstration trajectory)."""


class CorruptBagError(BagError):
    """The MCAP file is truncated or corrupted (bad magic, CRC mismatch, undecodable record or CDR)."""


class BagMetadataError(BagError):
    """metadata.yaml is missing, unparsable, or disagrees with the MCAP file."""


class UnknownMessageTypeError(BagError):
    """A message type without a usable ros2msg/cdr definition, or not the type a reader needs."""


class WrongTaskError(BagError):
    """Demonstrations of another task (task name or observation/action dimensions)."""


class NonFiniteDemoError(BagError):
    """NaN or Inf in a demonstration transition."""


class MalformedDemoError(BagError):
    """Demonstration transitions that contradict each other (dimensions, duplicated sequence numbers)."""
