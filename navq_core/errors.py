"""The one exception type for bad user input.

Core code raises :class:`NavqInputError` (a ``ValueError``) naming the file, field or
topic at fault. The CLI turns it into a one-line message and exit code 2; ROS nodes log it
and reject the message.
"""

from __future__ import annotations

from pathlib import Path


class NavqInputError(ValueError):
    """Bad input: a malformed file, a wrong-sized feature, an unknown id, ..."""

    def __init__(self, message: str, source: str | Path | None = None) -> None:
        self.source = None if source is None else str(source)
        super().__init__(f"{self.source}: {message}" if self.source else message)


class CommandInterrupted(KeyboardInterrupt):
    """Ctrl-C ended a long command after it wrote what it had finished.

    ``summary`` is the command's one-line JSON for the work done so far; ``navq`` prints it with
    ``"interrupted": true`` and exits 130. A KeyboardInterrupt, so that what unwinds on Ctrl-C
    (a ROS session, a bring-up) unwinds the same way.
    """

    def __init__(self, summary: dict) -> None:
        super().__init__()
        self.summary = summary
