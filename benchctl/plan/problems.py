"""Plan problems: one per mistake, each with file, line, key path and message.

Validation collects every problem it finds and raises them together as one
:class:`PlanErrors`, so that a user fixes a plan in one round, not one error at a time.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from benchctl.errors import PlanError, where
from benchctl.plan.yaml_lines import KeyPath, YamlDocument, format_path


@dataclass(frozen=True)
class PlanProblem:
    """One thing wrong with a plan.

    Attributes
    ----------
    file : str
        The plan file, as the user named it.
    line : int or None
        1-based line (``None`` when the file cannot be read at all).
    key : str
        Dotted key path (``frequencies.periods_s[2]``); empty for the whole file.
    message : str
        What is wrong, one line.
    """

    file: str
    line: int | None
    key: str
    message: str

    def __str__(self) -> str:
        return where(self.file, self.line, self.key or None) + self.message


class PlanErrors(PlanError):
    """Every problem of a plan at once; ``str()`` is one problem per line.

    Parameters
    ----------
    problems : sequence of PlanProblem
        At least one; sorted by line as given.
    """

    def __init__(self, problems: Sequence[PlanProblem]) -> None:
        if not problems:
            raise ValueError("PlanErrors needs at least one problem")
        first = problems[0]
        super().__init__(first.message, file=first.file, line=first.line, key=first.key or None)
        self.problems: tuple[PlanProblem, ...] = tuple(problems)

    def __str__(self) -> str:
        return "\n".join(str(problem) for problem in self.problems)


def did_you_mean(word: str, choices: Iterable[str]) -> str:
    """Suggest the closest of ``choices`` to a misspelt ``word``.

    Parameters
    ----------
    word : str
        What the user wrote.
    choices : iterable of str
        What would have been valid.

    Returns
    -------
    str
        ``" (did you mean 'x'?)"`` or an empty string when nothing is close.
    """
    options = sorted(set(choices))
    close = difflib.get_close_matches(word, options, n=1, cutoff=0.6)
    if not close:
        lowered = {option.lower(): option for option in options}
        close = [lowered[word.lower()]] if word.lower() in lowered else []
    return f" (did you mean '{close[0]}'?)" if close else ""


class ProblemLog:
    """Collects the problems of one plan file while it is validated.

    Parameters
    ----------
    file : str
        The plan file as the user named it.
    document : YamlDocument
        The parsed plan, for the lines of key paths.
    """

    def __init__(self, file: str, document: YamlDocument) -> None:
        self.file = file
        self.document = document
        self._problems: list[PlanProblem] = []

    def add(self, path: KeyPath, message: str, *, line: int | None = None) -> None:
        """Record a problem at ``path`` (at its line unless ``line`` is given)."""
        found = self.document.line(path) if line is None else line
        self._problems.append(PlanProblem(self.file, found, format_path(path), message))

    def __len__(self) -> int:
        return len(self._problems)

    def raise_if_any(self) -> None:
        """Raise :class:`PlanErrors` with every problem, in line order, if there are any."""
        if self._problems:
            ordered = sorted(self._problems, key=lambda p: p.line if p.line is not None else 0)
            raise PlanErrors(ordered)
