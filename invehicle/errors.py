"""One exception root for the package.

Exceptions are for construction and configuration time (a bad profile, a missing bus, an
unreadable DBC). Streaming problems (a bad CRC, a late frame) are counted state, never raised.
Every message is one line that names what is wrong and where, because the CLI prints it as is.
"""

from __future__ import annotations

__all__ = [
    "InvehicleError",
    "ConfigError",
    "DbcError",
    "LogFormatError",
    "BusError",
    "DataError",
    "ModelError",
]


class InvehicleError(Exception):
    """Root of every error this package raises on purpose."""


class ConfigError(InvehicleError):
    """A profile, calibration file or command-line value is wrong; the message names the key."""


class DbcError(ConfigError):
    """A DBC file cannot be loaded; the message names the file and, where known, the line."""


class LogFormatError(InvehicleError):
    """A CAN log cannot be read at all (unknown suffix, unreadable file)."""


class BusError(InvehicleError):
    """A CAN bus cannot be opened or has failed."""


class DataError(InvehicleError):
    """A drive, frame folder or label file is missing or malformed."""


class ModelError(InvehicleError):
    """A checkpoint or model configuration is unusable."""
