"""The recorder's exceptions: one line for a person in ``str()``.

Everything the recorder raises on purpose derives from :class:`RecorderError`
(the CLI prints it as ``seatrial: <message>`` with a non-zero exit).
Problems with one device never end the recording: they are counted, kept in
``/recorder/diagnostics`` and the reader reconnects. Only errors that make
the output itself impossible (bad config, disk full, unwritable path) end it.
"""

from __future__ import annotations


class RecorderError(Exception):
    """Base class of the recorder's errors."""


class ConfigError(RecorderError, ValueError):
    """The trial config is invalid: ``<file>: <where>: <what>``."""

    def __init__(self, path: str | None, message: str):
        self.path = path
        self.message = message
        super().__init__(f"{path}: {message}" if path else message)


class DeviceError(RecorderError):
    """A device cannot be opened or read (the reader retries with backoff)."""


class DeviceDisconnected(DeviceError):
    """The device went away: unplugged, socket closed, end of a capture file."""


class CaptureFinished(DeviceDisconnected):
    """A raw-capture file transport reached its end (no reconnect)."""


class OutputError(RecorderError):
    """The output file cannot be written."""

    def __init__(self, path: str | None, message: str):
        self.path = path
        self.message = message
        super().__init__(f"{path}: {message}" if path else message)


class DiskFullError(OutputError):
    """The disk (or the file size limit) is full; what was written is closed and valid."""


class ReparseError(RecorderError):
    """A dataset cannot be re-parsed (no raw channels, unknown device)."""


class RecoverError(RecorderError):
    """A truncated dataset cannot be recovered."""


class LogImportError(RecorderError):
    """A device log cannot be imported (unreadable, no time to place it on, no data)."""


__all__ = [
    "CaptureFinished", "ConfigError", "DeviceDisconnected", "DeviceError", "DiskFullError",
    "LogImportError", "OutputError", "RecorderError", "RecoverError", "ReparseError",
]
