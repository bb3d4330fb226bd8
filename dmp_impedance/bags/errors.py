"""The one error type of the bag tools (and of message-type lookup, :mod:`dmp_impedance.wire`)."""
from __future__ import annotations


class BagError(Exception):
    """A bag cannot be read or written; the message names the file and the problem."""
