"""YAML -> plain Python values, remembering the line of every key and list item.

PyYAML's ``safe_load`` forgets where things were written and silently keeps the last
of two equal keys. A plan needs both: every error names a line, and a duplicated key
is a mistake. So this module composes the document into nodes (which carry marks),
converts them itself, and records ``key path -> line`` on the way.

Floats are read as YAML 1.2 writes them (``1e-3`` is a number, not the string that
YAML 1.1 makes of it); hex integers (``0x7E0``) are integers as in YAML 1.1.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import yaml
from yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode

KeyPath = tuple[str | int, ...]
"""A position in the document: mapping keys (str) and list indices (int)."""

MAX_NODES = 100_000
"""More converted nodes than this (an alias bomb, or not a plan) is refused."""

MAX_DEPTH = 64
"""Deeper nesting than this is refused (no plan nests more than 5 levels)."""

_MERGE_TAG = "tag:yaml.org,2002:merge"
_COLLECTION_TAGS = frozenset({"tag:yaml.org,2002:map", "tag:yaml.org,2002:seq"})


class _PlanLoader(yaml.SafeLoader):
    """SafeLoader that also reads YAML 1.2 floats without a dot (``1e-3``, ``5E+2``)."""


_PlanLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)?(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789."),
)


@dataclass(frozen=True)
class YamlIssue:
    """A problem found while reading the YAML that does not stop the reading.

    Attributes
    ----------
    line : int
        1-based line.
    path : KeyPath
        Where in the document.
    message : str
        What is wrong, one line.
    """

    line: int
    path: KeyPath
    message: str


class YamlLoadError(Exception):
    """The text is not a YAML document that can be read at all.

    Parameters
    ----------
    message : str
        What is wrong, one line.
    line : int
        1-based line of the problem.
    """

    def __init__(self, message: str, line: int) -> None:
        super().__init__(message)
        self.message = message
        self.line = line


@dataclass(frozen=True)
class YamlDocument:
    """A YAML document as plain values plus the line of every key path.

    Attributes
    ----------
    data : Any
        ``dict`` / ``list`` / scalars, as ``yaml.safe_load`` would give (``None`` for an
        empty document).
    lines : mapping KeyPath -> int
        1-based line of each mapping key and list item; ``()`` is the document's start.
    issues : tuple of YamlIssue
        Duplicate keys and keys that are not strings (those entries are left out of
        ``data``; for a duplicate, the later value is kept, as YAML readers do).
    """

    data: Any
    lines: Mapping[KeyPath, int] = field(default_factory=dict)
    issues: tuple[YamlIssue, ...] = ()

    def line(self, path: KeyPath) -> int:
        """Return the line of ``path``, or of its nearest ancestor that has one.

        Parameters
        ----------
        path : KeyPath
            A key path, possibly to a key that is not in the document.

        Returns
        -------
        int
            1-based line; 1 if nothing on the path is known.
        """
        for end in range(len(path), -1, -1):
            line = self.lines.get(tuple(path[:end]))
            if line is not None:
                return line
        return 1


def format_path(path: KeyPath) -> str:
    """Render a key path the way a user would write it: ``frequencies.periods_s[2]``.

    Parameters
    ----------
    path : KeyPath
        Mapping keys and list indices.

    Returns
    -------
    str
        Dotted path with ``[i]`` for list indices; empty for the root.
    """
    text = ""
    for part in path:
        if isinstance(part, int):
            text += f"[{part}]"
        else:
            text += f".{part}" if text else str(part)
    return text


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _syntax_message(exc: yaml.MarkedYAMLError) -> str:
    problem = _one_line(exc.problem or "invalid YAML")
    context = _one_line(exc.context) if exc.context else ""
    if context and exc.context_mark is not None and (
        exc.problem_mark is None or exc.context_mark.line != exc.problem_mark.line
    ):
        context += f" on line {exc.context_mark.line + 1}"
    if not context:
        message = problem
    elif problem.startswith("but "):
        message = f"{context}, {problem}"
    else:
        message = f"{problem} ({context})"
    if "'\\t'" in problem:
        message += "; indent with spaces, YAML does not allow tabs there"
    return f"YAML syntax error: {message}"


def _describe_key(value: Any) -> str:
    if value is None:
        return "an empty key (null)"
    if isinstance(value, bool):
        return f"the boolean {str(value).lower()} (quote it if it is a name)"
    if isinstance(value, (int, float)):
        return f"the number {value!r} (quote it if it is a name)"
    return f"a {type(value).__name__}"


class _Converter:
    """Turns a composed node tree into plain values, collecting lines and issues."""

    def __init__(self, loader: _PlanLoader) -> None:
        self._loader = loader
        self._count = 0
        self._active: set[int] = set()
        self.lines: dict[KeyPath, int] = {}
        self.issues: list[YamlIssue] = []

    def convert(self, node: Node, path: KeyPath) -> Any:
        self._count += 1
        if self._count > MAX_NODES:
            raise YamlLoadError(
                f"the document has more than {MAX_NODES} values (an alias bomb?)",
                node.start_mark.line + 1,
            )
        if len(path) > MAX_DEPTH:
            raise YamlLoadError(f"nested deeper than {MAX_DEPTH} levels", node.start_mark.line + 1)
        if isinstance(node, ScalarNode):
            return self._scalar(node)
        if node.tag not in _COLLECTION_TAGS:
            raise YamlLoadError(f"unsupported tag {node.tag!r}", node.start_mark.line + 1)
        if id(node) in self._active:
            raise YamlLoadError("an alias refers to a node that contains it", node.start_mark.line + 1)
        self._active.add(id(node))
        try:
            if isinstance(node, SequenceNode):
                return self._sequence(node, path)
            return self._mapping(node, path)
        finally:
            self._active.discard(id(node))

    def _scalar(self, node: ScalarNode) -> Any:
        try:
            return self._loader.construct_object(node, deep=True)
        except yaml.MarkedYAMLError as exc:
            raise YamlLoadError(_syntax_message(exc), node.start_mark.line + 1) from exc
        except (ValueError, TypeError, OverflowError) as exc:
            raise YamlLoadError(
                f"cannot read the value {node.value!r}: {_one_line(str(exc))}",
                node.start_mark.line + 1,
            ) from exc

    def _sequence(self, node: SequenceNode, path: KeyPath) -> list[Any]:
        items = []
        for index, item in enumerate(node.value):
            item_path = (*path, index)
            self.lines[item_path] = item.start_mark.line + 1
            items.append(self.convert(item, item_path))
        return items

    def _mapping(self, node: MappingNode, path: KeyPath) -> dict[str, Any]:
        result: dict[str, Any] = {}
        first_line: dict[str, int] = {}
        merged: list[tuple[Node, Node]] = []
        for key_node, value_node in node.value:
            if key_node.tag == _MERGE_TAG:
                merged.extend(self._merged_pairs(value_node, depth=0))
                continue
            key = self._key(key_node, path)
            if key is None:
                continue
            line = key_node.start_mark.line + 1
            key_path = (*path, key)
            if key in first_line:
                self.issues.append(
                    YamlIssue(
                        line,
                        key_path,
                        f"duplicate key '{key}' (first on line {first_line[key]}; "
                        "YAML would silently keep only this one)",
                    )
                )
            first_line[key] = line
            self.lines[key_path] = line
            result[key] = self.convert(value_node, key_path)
        for key_node, value_node in merged:  # explicit keys win, then earlier merges
            key = self._key(key_node, path)
            if key is None or key in result:
                continue
            self.lines[(*path, key)] = key_node.start_mark.line + 1
            result[key] = self.convert(value_node, (*path, key))
        return result

    def _key(self, key_node: Node, path: KeyPath) -> str | None:
        key = self.convert(key_node, path) if isinstance(key_node, ScalarNode) else key_node
        if isinstance(key, str):
            return key
        shown = _describe_key(key) if not isinstance(key, Node) else "a list or mapping"
        self.issues.append(
            YamlIssue(key_node.start_mark.line + 1, path, f"a key must be a name, got {shown}")
        )
        return None

    def _merged_pairs(self, node: Node, depth: int) -> list[tuple[Node, Node]]:
        if depth > MAX_DEPTH:
            raise YamlLoadError("merge keys (<<) nested too deeply", node.start_mark.line + 1)
        if isinstance(node, SequenceNode):
            sources = list(node.value)
        else:
            sources = [node]
        pairs: list[tuple[Node, Node]] = []
        for source in sources:
            if not isinstance(source, MappingNode):
                raise YamlLoadError(
                    "a merge key (<<) needs a mapping or a list of mappings",
                    source.start_mark.line + 1,
                )
            for key_node, value_node in source.value:
                if key_node.tag == _MERGE_TAG:
                    pairs.extend(self._merged_pairs(value_node, depth + 1))
                else:
                    pairs.append((key_node, value_node))
        return pairs


def _check_flow_depth(text: str) -> None:
    """Refuse absurd ``[[[[...`` nesting before PyYAML's scanner spends seconds on it."""
    depth = 0
    line = 1
    for char in text:
        if char in "[{":
            depth += 1
            if depth > MAX_DEPTH:
                raise YamlLoadError(f"nested deeper than {MAX_DEPTH} levels", line)
        elif char in "]}":
            depth = max(depth - 1, 0)
        elif char == "\n":
            line += 1


def load_yaml(text: str) -> YamlDocument:
    """Parse one YAML document, keeping the line of every key path.

    Parameters
    ----------
    text : str
        The document.

    Returns
    -------
    YamlDocument
        The values, their lines and the non-fatal issues (duplicate keys, non-string keys).

    Raises
    ------
    YamlLoadError
        Syntax errors, more than one document, unknown tags, characters YAML does not
        allow, alias bombs, absurd nesting.
    """
    _check_flow_depth(text)
    try:
        loader = _PlanLoader(text)
    except yaml.reader.ReaderError as exc:
        line = text.count("\n", 0, max(exc.position, 0)) + 1
        character = exc.character if isinstance(exc.character, int) else 0
        raise YamlLoadError(
            f"character #x{character:04x} is not allowed in YAML ({exc.reason})", line
        ) from exc
    try:
        try:
            root = loader.get_single_node()
        except yaml.MarkedYAMLError as exc:
            mark = exc.problem_mark or exc.context_mark
            raise YamlLoadError(_syntax_message(exc), mark.line + 1 if mark else 1) from exc
        except RecursionError as exc:
            raise YamlLoadError(f"nested deeper than {MAX_DEPTH} levels", 1) from exc
        if root is None:
            return YamlDocument(data=None, lines={(): 1})
        converter = _Converter(loader)
        converter.lines[()] = root.start_mark.line + 1
        data = converter.convert(root, ())
        return YamlDocument(data=data, lines=converter.lines, issues=tuple(converter.issues))
    finally:
        loader.dispose()
