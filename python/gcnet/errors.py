"""gcnet's own exception family.

Every error gcnet raises on purpose about a file or an argument derives from :class:`GCNetError`,
so a caller (the command line among them) can catch them all in one clause. The file errors are
also ``ValueError`` s, so ``except ValueError`` keeps working.
"""

from __future__ import annotations

__all__ = ["GCNetError", "FileFormatError", "UnsafeFileError"]


class GCNetError(Exception):
    """Base of gcnet's errors. The message names the file or the argument at fault."""


class FileFormatError(GCNetError, ValueError):
    """A file is not what its extension says: malformed, truncated, empty, of another format, or
    its header declares more data than the file holds.

    The message starts with the path of the file at fault and, where it helps, names the line or
    byte offset.
    """


class UnsafeFileError(FileFormatError):
    """A data file asks to run code (a pickle naming a global outside the numpy allow-list).

    Raised before anything the file names is called, so nothing of the file's choosing runs.
    """
