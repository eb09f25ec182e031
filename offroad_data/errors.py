"""The one exception type of the data package."""

from __future__ import annotations


class OffroadDataError(Exception):
    """Raised for bad input or configuration; the message names the file, topic or option."""
