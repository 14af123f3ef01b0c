"""User-facing errors.

Library code raises :class:`IclError` (or a subclass) for bad input; the CLI turns it
into a one-line message on stderr and a non-zero exit code, without a traceback.
The message must name the problem and the fix.
"""


class IclError(Exception):
    """An error caused by the user's input, shown as one line by the CLI."""


class ConfigError(IclError):
    """A scenario or --set value that is unknown, malformed or out of range."""


class DataError(IclError):
    """A missing or unreadable input data file (OSM, ephemeris, ...)."""
