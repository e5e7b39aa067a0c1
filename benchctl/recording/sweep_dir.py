"""A sweep's recording may come in segments: ``recording.mf4``, ``recording-2.mf4``, ...

``benchctl resume`` continues a sweep's recording as a new segment (a new session, often
a new ECU clock). ``benchctl analyze DIR`` reads them together: each segment is analysed
on its own time base and the points are pooled.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

from benchctl.errors import RecordingError

_SEGMENT = re.compile(r"recording(?:-([0-9]+))?\.mf4")


def segment_paths(directory: str | Path) -> list[Path]:
    """The recording segments in a results directory, in order (``recording.mf4`` first).

    Raises
    ------
    RecordingError
        The directory holds no ``recording*.mf4``.
    """
    folder = Path(directory)
    found = []
    for path in folder.iterdir():
        match = _SEGMENT.fullmatch(path.name)
        if match and path.is_file():
            found.append((int(match.group(1) or 1), path))
    if not found:
        raise RecordingError("no recording.mf4 (nor recording-N.mf4) in this directory", file=str(folder))
    return [path for _, path in sorted(found)]


def recording_paths(arguments: Sequence[str | Path]) -> list[Path]:
    """Files as given, a directory replaced by its segments (:func:`segment_paths`)."""
    paths: list[Path] = []
    for argument in arguments:
        path = Path(argument)
        paths += segment_paths(path) if path.is_dir() else [path]
    return paths


__all__ = ["recording_paths", "segment_paths"]
