"""The plan's ECU link keys: ecu.retries, ecu.safe_state_timeout_s, ecu.a2l_include_path."""

from __future__ import annotations

import pytest
from plan_fixtures import BASE_PLAN, edit, line_of, write

from benchctl.plan import PlanErrors, load_plan, summarize

ANCHOR = "connect_retries: 1"




def test_defaults_when_absent(tmp_path):
    ecu = load_plan(write(tmp_path, BASE_PLAN)).ecu
    assert (ecu.retries, ecu.safe_state_timeout_s, ecu.a2l_include_path) == (2, 60.0, ())


def test_values_are_read_and_paths_start_at_the_plan_folder(tmp_path):
    (tmp_path / "aml").mkdir()
    text = edit(BASE_PLAN, ANCHOR, f"{ANCHOR}\n  retries: 4\n  safe_state_timeout_s: 90\n"
                                   f"  a2l_include_path: [aml, {tmp_path}]")
    plan = load_plan(write(tmp_path, text))
    assert (plan.ecu.retries, plan.ecu.safe_state_timeout_s) == (4, 90.0)
    assert plan.ecu.a2l_include_path == ((tmp_path / "aml").resolve(), tmp_path.resolve())
    target = summarize(plan).target
    assert "4 repeat(s) after SYNCH" in target and "safe state keeps trying for 90 s" in target


@pytest.mark.parametrize(
    ("new", "key", "fragment", "marker"),
    [
        ("retries: -1", "ecu.retries", "must be >= 0", "retries: -1"),
        ("retries: 1.5", "ecu.retries", "expected an integer", "retries: 1.5"),
        ("safe_state_timeout_s: 0", "ecu.safe_state_timeout_s", "must be > 0", "safe_state_timeout_s"),
        ("a2l_include_path: aml", "ecu.a2l_include_path", "expected a list of directories", "a2l_include_path"),
        ("a2l_include_path: [nowhere]", "ecu.a2l_include_path[0]", "directory not found", "a2l_include_path"),
        ("a2l_include_path: [3]", "ecu.a2l_include_path[0]", "expected a directory, got the number 3",
         "a2l_include_path"),
    ],
)
def test_bad_values_name_line_and_key(tmp_path, new, key, fragment, marker):
    text = edit(BASE_PLAN, ANCHOR, f"{ANCHOR}\n  {new}")
    with pytest.raises(PlanErrors) as info:
        load_plan(write(tmp_path, text))
    matching = [p for p in info.value.problems if p.key == key and fragment in p.message]
    assert matching, str(info.value)
    assert matching[0].line == line_of(text, marker)
