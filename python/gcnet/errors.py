"""gcnet's own exception types (all are ValueErrors, so ``except ValueError`` still works)."""

from __future__ import annotations


class FileFormatError(ValueError):
    """A file is not what its extension says: malformed, truncated, empty or of another format.

    The message starts with the path of the file at fault.
    """


class UnsafeFileError(FileFormatError):
    """A data file asks to run code (a pickle naming a global outside the numpy allow-list).

    Raised before anything the file names is called, so nothing of the file's choosing runs.
    """
