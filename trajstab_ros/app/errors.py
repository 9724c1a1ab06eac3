"""Exit codes of the ``trajstab`` command and the one error it turns into a line on stderr."""
from __future__ import annotations

EXIT_OK = 0
EXIT_RUNTIME = 1  # unwritable output, a damaged bag or one without our topics, divergence
EXIT_USAGE = 2  # unknown scenario, unknown or invalid parameter, bad option, missing file
EXIT_INTERRUPTED = 130  # SIGINT (Ctrl-C)
EXIT_TERMINATED = 143  # SIGTERM


class CliError(Exception):
    """A user-facing failure: ``str(self)`` is the one line printed, ``code`` the exit code."""

    def __init__(self, message: str, code: int = EXIT_RUNTIME) -> None:
        super().__init__(message)
        self.code = code
