"""User-facing error types. The CLI prints these without a traceback (a traceback only with --debug)."""


class DropsError(Exception):
    """Base class for errors that are the user's to fix; the message says what and how."""


class InputError(DropsError):
    """A file the user gave is missing, unreadable or malformed. The message names the file."""


class SceneValidationError(DropsError):
    """A scene folder breaks scene format v1. ``problems`` lists every problem found, one line each."""

    def __init__(self, scene_dir, problems):
        self.scene_dir = scene_dir
        self.problems = list(problems)
        lines = "\n".join(f"  - {p}" for p in self.problems)
        super().__init__(f"scene {scene_dir} is not valid scene format v1 ({len(self.problems)} problem(s)):\n{lines}")


class MissingArtifactError(DropsError):
    """A stage needs an upstream artifact that is not in the store."""


class MissingCheckpointError(DropsError):
    """A learned-model adapter was selected but its local checkpoint is absent."""


class DiskWriteError(DropsError):
    """A file could not be written completely (disk full, quota, I/O error); the message names it and the free space."""
