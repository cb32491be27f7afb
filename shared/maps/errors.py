"""The one error every map and scenario loader raises for a bad file."""

from __future__ import annotations

import os
from pathlib import Path


class MapFormatError(ValueError):
    """A map, scenario or image file that cannot be loaded.

    path: the offending file; line: 1-based line number in it, or None when no line applies;
    message: what is wrong. `str()` gives "PATH:LINE: message" (or "PATH: message"), the form editors
    and terminals turn into a link.
    """

    def __init__(self, path: str | os.PathLike[str], message: str, *, line: int | None = None) -> None:
        self.path = Path(path)
        self.line = line
        self.message = message
        super().__init__(str(self))

    def __str__(self) -> str:
        where = f"{self.path}:{self.line}" if self.line is not None else f"{self.path}"
        return f"{where}: {self.message}"

    def __reduce__(self) -> tuple[object, ...]:
        # keyword-only `line` needs a helper to survive pickling (e.g. across multiprocessing)
        return (_rebuild, (str(self.path), self.message, self.line))


def _rebuild(path: str, message: str, line: int | None) -> MapFormatError:
    return MapFormatError(path, message, line=line)
