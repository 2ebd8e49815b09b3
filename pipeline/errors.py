"""Errors a user can fix. The CLI prints them as one line and exits with ``exit_code``."""

from __future__ import annotations


class UserError(Exception):
    """Bad usage or bad input: a file, a field, what was expected. Exit code 2."""

    exit_code = 2

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message


class WorkFailed(Exception):
    """The work ran but something failed (an avatar, a validation rule). Exit code 1."""

    exit_code = 1

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message
