"""yaml_lines: values as safe_load gives them, plus the line of every key and item."""

from __future__ import annotations

import pytest

from benchctl.plan.yaml_lines import YamlLoadError, format_path, load_yaml


def test_values_and_lines():
    text = "a: 1\nb:\n  c: [x, y]\n  d:\n    - 0x10\n    - 1e-3\n"
    document = load_yaml(text)
    assert document.data == {"a": 1, "b": {"c": ["x", "y"], "d": [16, 0.001]}}
    assert document.lines[("a",)] == 1
    assert document.lines[("b", "c")] == 3
    assert document.lines[("b", "d", 1)] == 6
    assert document.issues == ()


@pytest.mark.parametrize(
    ("path", "line"),
    [(("b", "c", 0), 3), (("b", "nothing", "deeper"), 2), (("zzz",), 1), ((), 1)],
)
def test_line_falls_back_to_the_nearest_ancestor(path, line):
    document = load_yaml("a: 1\nb:\n  c: [x, y]\n")
    assert document.line(path) == line


@pytest.mark.parametrize(
    ("text", "value"),
    [("v: 1e-3", 0.001), ("v: 5E+2", 500.0), ("v: 2.5", 2.5), ("v: 0x7E0", 0x7E0), ("v: 10ms", "10ms"),
     ("v: '1e-3'", "1e-3"), ("v: 1_000", 1000), ("v: e5", "e5")],
)
def test_scalars(text, value):
    assert load_yaml(text).data["v"] == value


def test_duplicate_keys_are_issues_with_both_lines():
    document = load_yaml("a: 1\nb: 2\na: 3\n")
    assert document.data == {"a": 3, "b": 2}
    (issue,) = document.issues
    assert (issue.line, issue.path) == (3, ("a",))
    assert "first on line 1" in issue.message


def test_non_string_keys_are_issues_and_left_out():
    document = load_yaml("ok: 1\n2: x\nyes: 3\n")
    assert document.data == {"ok": 1}
    assert [i.line for i in document.issues] == [2, 3]
    assert "the boolean true" in document.issues[1].message


def test_merge_keys_explicit_keys_win():
    document = load_yaml("base: &b {x: 1, y: 2}\nuse:\n  <<: *b\n  y: 3\n")
    assert document.data["use"] == {"y": 3, "x": 1}
    assert document.lines[("use", "y")] == 4
    assert document.lines[("use", "x")] == 1
    assert document.issues == ()


# (id, text, line, message fragment)
FATAL = [
    ("tab", "a:\n\tb: 1\n", 2, "tabs"),
    ("unclosed", "a: [1, 2\n", 2, "expected ',' or ']'"),
    ("two-documents", "a: 1\n---\nb: 2\n", 2, "expected a single document"),
    ("bad-indent", "a: 1\n b: 2\n", 2, "mapping values are not allowed"),
    ("unknown-tag", "a: !foo 3\n", 1, "could not determine a constructor"),
    ("python-tag", "a: !!python/object/apply:os.system [ls]\n", 1, "unsupported tag"),
    ("set-tag", "a: !!set {x, y}\n", 1, "unsupported tag"),
    ("nul", "a: 1\nb: \x00\n", 2, "#x0000 is not allowed"),
    ("recursive-alias", "a: &x [1, *x]\n", 1, "refers to a node that contains it"),
    ("deep", "[" * 3000 + "]" * 3000, 1, "nested deeper"),
    ("bad-date", "a: 2024-13-45\n", 1, "cannot read the value"),
    ("bad-merge", "a:\n  <<: 1\n", 2, "merge key"),
    ("bomb", "a: &a [x, x, x, x, x, x, x, x, x, x]\n" + "".join(
        f"{chr(98 + i)}: &{chr(98 + i)} [{', '.join('*' + chr(97 + i) for _ in range(10))}]\n" for i in range(5)),
     1, "alias bomb"),
]


@pytest.mark.parametrize("case", FATAL, ids=[case[0] for case in FATAL])
def test_fatal_errors_have_a_line_and_one_line_message(case):
    _, text, line, fragment = case
    with pytest.raises(YamlLoadError) as info:
        load_yaml(text)
    assert info.value.line == line
    assert fragment in info.value.message
    assert "\n" not in info.value.message


@pytest.mark.parametrize(
    ("path", "text"),
    [((), ""), (("a",), "a"), (("a", "b", 2, "c"), "a.b[2].c"), (("t", 0, 1), "t[0][1]")],
)
def test_format_path(path, text):
    assert format_path(path) == text
