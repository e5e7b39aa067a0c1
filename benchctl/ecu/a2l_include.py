"""An A2L's ``/include`` files: found next to the A2L or on ``ecu.a2l_include_path``.

pya2ldb looks for an included file next to the A2L only. :func:`resolve_includes` finds
every ``/include`` of the A2L (next to it first, then in each include directory in
order) and, when one lies elsewhere, :func:`prepared_a2l` writes a copy of the A2L with
that line pointing at the file found (same lines, so pya2ldb's line numbers hold) into
a temporary folder. A missing file is one :class:`A2lError`-style line naming the A2L,
the line and every folder searched. Includes inside included files are left to pya2ldb.
"""

from __future__ import annotations

import re
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

#: ``/include "file"`` or ``/include file`` (ASAM MCD-2 MC).
INCLUDE_RE = re.compile(r'/include\s+(?:"([^"]+)"|(\S+))')

#: pya2ldb's default encoding: every byte maps to one character and back.
A2L_ENCODING = "latin-1"


@dataclass(frozen=True)
class Include:
    """One ``/include`` line of an A2L.

    Attributes
    ----------
    line : int
        1-based line number in the A2L.
    name : str
        The file named.
    found : Path or None
        Where it was found; None when nowhere.
    """

    line: int
    name: str
    found: Path | None


class IncludeNotFound(Exception):
    """An ``/include`` file is not next to the A2L nor on the include path (``.line``, message)."""

    def __init__(self, message: str, line: int) -> None:
        super().__init__(message)
        self.line = line


def _strip_comments(text: str) -> str:
    """Blank out ``/* */`` and ``//`` comments, keeping line breaks (so line numbers hold)."""

    def blank(match: re.Match[str]) -> str:
        return re.sub(r"[^\n]", " ", match.group(0))

    return re.sub(r'"(?:[^"\\]|\\.)*"|/\*.*?\*/|//[^\n]*',
                  lambda m: m.group(0) if m.group(0).startswith('"') else blank(m), text, flags=re.S)


def find_includes(a2l: Path, include_path: Sequence[Path] = ()) -> list[Include]:
    """Every ``/include`` of ``a2l``, with where each was found.

    Parameters
    ----------
    a2l : Path
    include_path : sequence of Path
        Directories searched after the A2L's own, in order.
    """
    text = _strip_comments(a2l.read_text(encoding=A2L_ENCODING))
    folders = [a2l.parent, *include_path]
    includes = []
    for match in INCLUDE_RE.finditer(text):
        name = match.group(1) or match.group(2)
        line = text.count("\n", 0, match.start()) + 1
        candidate = Path(name)
        places = [candidate] if candidate.is_absolute() else [folder / candidate for folder in folders]
        found = next((p for p in places if p.is_file()), None)
        includes.append(Include(line, name, found))
    return includes


@contextmanager
def prepared_a2l(a2l: Path, include_path: Sequence[Path] = ()) -> Iterator[Path]:
    """The A2L to give pya2ldb: ``a2l`` itself, or a copy whose includes point at the files found.

    Raises
    ------
    IncludeNotFound
        An included file is nowhere to be found.
    """
    includes = find_includes(a2l, include_path)
    missing = [inc for inc in includes if inc.found is None]
    if missing:
        searched = ", ".join(str(p) for p in [a2l.parent, *include_path])
        first = missing[0]
        raise IncludeNotFound(f'/include "{first.name}": not found in {searched} '
                              f"(add its folder to ecu.a2l_include_path)", first.line)
    elsewhere = [inc for inc in includes if inc.found is not None and inc.found.parent != a2l.parent]
    if not elsewhere:
        yield a2l
        return
    lines = a2l.read_text(encoding=A2L_ENCODING).split("\n")
    for inc in elsewhere:
        index = inc.line - 1
        pattern = r'/include\s+(?:"' + re.escape(inc.name) + r'"|' + re.escape(inc.name) + r")"
        match = re.search(pattern, lines[index])
        if match is not None:
            line = lines[index]
            lines[index] = f'{line[:match.start()]}/include "{inc.found}"{line[match.end():]}'
    with tempfile.TemporaryDirectory(prefix="benchctl-a2l-") as folder:
        copy = Path(folder) / a2l.name
        copy.write_text("\n".join(lines), encoding=A2L_ENCODING)
        yield copy
