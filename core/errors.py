"""The user-error type of the project: a bad input or argument, reported in one line (CLI: stderr, exit 2).

``SequenceError`` (a malformed sequence file) and ``RunFolderError`` (a RUN folder that cannot be
used as asked) are user errors too; :data:`USER_ERRORS` lists every type the CLI reports this way.
"""

from __future__ import annotations


class UserError(ValueError):
    """A bad input, argument or file; the message names the file or flag and the problem."""


def user_errors() -> tuple[type[BaseException], ...]:
    """The exception types that mean "the user gave something wrong" (not a bug: no traceback)."""
    from .sequence import SequenceError

    return (UserError, SequenceError, FileNotFoundError, NotADirectoryError, IsADirectoryError, PermissionError,
            FileExistsError)
