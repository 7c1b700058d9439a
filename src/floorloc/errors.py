"""One exception root.  The library raises these; the CLI turns them into one line each and exit 1."""

from __future__ import annotations


class FloorlocError(Exception):
    """Base of every error floorloc reports to a user.  ``str(err)`` is the message."""


class ConfigError(FloorlocError):
    """An invalid floor description: every problem found, each with its key path.

    problems: ``["sensors[3].stiffness: must be > 0 (got -2)", ...]``;
    source: the file they come from, if any.
    """

    def __init__(self, problems: list[str], source: str | None = None):
        self.problems = list(problems)
        self.source = source
        super().__init__("\n".join(self.lines()))

    def lines(self) -> list[str]:
        prefix = f"{self.source}: " if self.source else ""
        return [prefix + p for p in self.problems]


class MechanismError(FloorlocError):
    """The plate is not held: it could move as a rigid body."""


class OffPlateError(FloorlocError):
    """A load or a wheel lies outside the plate."""


class RecordingError(FloorlocError):
    """A recording file that cannot be read or written; the message is one line naming the file."""


class GroundTruthError(FloorlocError):
    """A ground-truth run that cannot be done: a source that cannot be read, a reference tag not seen,
    OpenCV missing.  The message is one line."""


class ReferencesError(ConfigError):
    """An invalid reference-points file: every problem found, one line each, naming the file and key."""
