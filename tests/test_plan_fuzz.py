"""No plan file, however broken, gives anything but PlanErrors with file:line messages."""

from __future__ import annotations

import random

import pytest

from benchctl.plan import Plan, PlanErrors, load_plan
from benchctl.plan.load import MAX_PLAN_BYTES
from plan_fixtures import BASE_PLAN, write

# (id, file content, line or None, message fragment)
BROKEN_FILES = [
    ("empty", b"", 1, "the plan is empty"),
    ("only-comments", b"# nothing here\n\n", 1, "the plan is empty"),
    ("null", b"~\n", 1, "the plan is empty"),
    ("list", b"- name: x\n- ecu: y\n", 1, "a plan is a mapping of sections"),
    ("string", b"just some words\n", 1, "got the string 'just some words'"),
    ("number", b"42\n", 1, "got the number 42"),
    ("binary", b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\xff\xfe", 1, "byte 0x89 at offset 0 is not UTF-8"),
    ("binary-later", b"name: x\nsignals: \xc3\x28\n", 2, "byte 0xc3 at offset 17"),
    ("latin-1", b"name: caf\xe9\n", 1, "is not UTF-8"),
    ("nul", b"name: x\n\x00\n", 2, "#x0000 is not allowed"),
    ("tabs", b"name: x\nsignals:\n\thw: a\n", 3, "tabs"),
    ("duplicate-root", b"name: x\nname: y\n", 2, "duplicate key 'name' (first on line 1"),
    ("wrong-nesting", b"name: x\n  signals: y\n", 2, "mapping values are not allowed"),
    ("unclosed-flow", b"name: x\nsignals: {hw: a\n", 3, "YAML syntax error"),
    ("unclosed-quote", b"name: 'x\n", 2, "YAML syntax error"),
    ("two-documents", b"name: x\n---\nname: y\n", 2, "expected a single document"),
    ("python-tag", b"name: !!python/object/apply:os.system ['true']\n", 1, "unsupported tag"),
    ("alias-bomb", b"a: &a [x, x, x, x, x, x, x, x, x, x]\n" + b"".join(
        f"{chr(98 + i)}: &{chr(98 + i)} [{', '.join('*' + chr(97 + i) for _ in range(10))}]\n".encode()
        for i in range(5)), 1, "alias bomb"),
    ("deep", b"a: " + b"[" * 2000 + b"]" * 2000, 1, "nested deeper"),
    ("huge", b"# " + b"x" * MAX_PLAN_BYTES + b"\n", None, "larger than"),
    ("key-list", b"? [a, b]\n: 1\nname: x\n", 1, "a key must be a name"),
    ("sections-as-scalars", b"name: x\nsignals: 1\noscillator: 2\ntunings: 3\nfrequencies: 4\nstop: 5\nsim: 6\n",
     2, "expected a mapping"),
]


@pytest.mark.parametrize("case", BROKEN_FILES, ids=[case[0] for case in BROKEN_FILES])
def test_broken_files(tmp_path, case):
    _, content, line, fragment = case
    path = write(tmp_path, content)
    with pytest.raises(PlanErrors) as info:
        load_plan(path)
    matching = [p for p in info.value.problems if fragment in p.message]
    assert matching, str(info.value)
    assert matching[0].line == line
    assert all(str(p).startswith(str(path)) for p in info.value.problems)
    assert all("\n" not in p.message for p in info.value.problems)


@pytest.mark.parametrize(
    ("make", "fragment"),
    [(lambda d: d / "missing.yaml", "no such plan file"), (lambda d: d, "is a folder")],
    ids=["missing", "folder"],
)
def test_unreadable_paths(tmp_path, make, fragment):
    with pytest.raises(PlanErrors) as info:
        load_plan(make(tmp_path))
    assert fragment in str(info.value)
    assert info.value.problems[0].line is None


@pytest.mark.parametrize("seed", range(6))
def test_random_bytes(tmp_path, seed):
    content = random.Random(seed).randbytes(400)
    with pytest.raises(PlanErrors):
        load_plan(write(tmp_path, content))


def _mutate(text: str, rng: random.Random) -> str:
    chars = list(text)
    for _ in range(rng.randint(1, 4)):
        position = rng.randrange(len(chars))
        action = rng.choice(("delete", "insert", "swap"))
        if action == "delete":
            del chars[position]
        elif action == "insert":
            chars.insert(position, rng.choice(" \t:-[]{}#&*!'\"\n0x-1e5abc,"))
        else:
            other = rng.randrange(len(chars))
            chars[position], chars[other] = chars[other], chars[position]
    return "".join(chars)


def test_mutated_plans_never_escape_as_other_exceptions(tmp_path):
    rng = random.Random(4)
    outcomes = {"valid": 0, "invalid": 0}
    for _ in range(150):
        path = write(tmp_path, _mutate(BASE_PLAN, rng))
        try:
            plan = load_plan(path)
        except PlanErrors as exc:
            outcomes["invalid"] += 1
            assert all(p.line is not None and p.line >= 1 for p in exc.problems), str(exc)
        else:
            outcomes["valid"] += 1
            assert isinstance(plan, Plan)
    assert outcomes["invalid"] > 50  # the mutations do break plans
