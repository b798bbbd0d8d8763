"""``outputs/<scene>/run.log``: the run's log lines appended to a file opened through the safe publisher (no link
followed, :func:`drops_core.io.publish.open_append`). A write that fails (full disk, read-only folder) prints one
warning line and turns the file log off instead of logging's "--- Logging error ---" traceback per line."""

from __future__ import annotations

import logging
import os
import sys
from pathlib import Path

from drops_core.io.publish import open_append


class RunLogHandler(logging.StreamHandler):
    """Appends formatted records to ``path`` (inside ``base``)."""

    def __init__(self, path: Path, base: Path):
        self.path = Path(path)
        super().__init__(os.fdopen(open_append(path, base), "a", encoding="utf-8"))
        self._failed = False

    def emit(self, record):
        if not self._failed:
            super().emit(record)

    def handleError(self, record):  # noqa: N802 (logging's name)
        if self._failed:
            return
        self._failed = True
        err = sys.exc_info()[1]
        reason = getattr(err, "strerror", None) or str(err)
        sys.stderr.write(f"warning: cannot append to {self.path}: {reason}; the run continues without it\n")

    def close(self):
        try:
            if self.stream and not self.stream.closed:
                self.stream.close()
        except OSError:
            pass
        finally:
            super().close()
