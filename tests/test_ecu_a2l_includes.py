"""A2L /include files: next to the A2L, on ecu.a2l_include_path, or a one-line error; pya2l stays quiet."""

from __future__ import annotations

import logging

import pytest

from benchctl.ecu.a2l import A2lError, load_a2l
from benchctl.ecu.a2l_include import find_includes
from benchctl.ecu.config import CanTransport, EcuConfig
from benchctl.ecu.symbols import build_symbol_table
from sim.bench import SimulatedBench


@pytest.fixture(scope="module")
def split_a2l(tmp_path_factory):
    """The simulator's A2L with its A2ML block moved into XCP_104.aml, included by name."""
    folder = tmp_path_factory.mktemp("a2l")
    text = SimulatedBench(channel="unused").write_a2l(folder / "full.a2l").read_text()
    start, end = text.index("    /begin A2ML"), text.index("    /end A2ML") + len("    /end A2ML")
    aml = folder / "aml" / "XCP_104.aml"
    aml.parent.mkdir()
    aml.write_text(text[start:end] + "\n")
    a2l = folder / "ecu" / "ecu.a2l"
    a2l.parent.mkdir()
    a2l.write_text(text[:start] + '    /* /include "not_this.aml" */\n    /include "XCP_104.aml"' + text[end:])
    return a2l, aml


def test_a_missing_include_is_one_line_and_pya2l_says_nothing(split_a2l, capfd, caplog):
    a2l, _ = split_a2l
    caplog.set_level(logging.DEBUG)
    with pytest.raises(A2lError) as info:
        load_a2l(a2l)
    message = str(info.value)
    assert message == (f'{a2l}:8: /include "XCP_104.aml": not found in {a2l.parent} '
                       "(add its folder to ecu.a2l_include_path)")
    assert "\n" not in message and info.value.line == 8
    out, err = capfd.readouterr()
    assert (out, err) == ("", "")
    assert not [r for r in caplog.records if r.name.startswith("pya2l") and r.levelno >= logging.WARNING]


def test_an_include_on_the_include_path_is_found(split_a2l, capfd):
    a2l, aml = split_a2l
    description = load_a2l(a2l, [a2l.parent / "nothing-here", aml.parent])
    assert "cVcAesCo_X_OscrAmp" in description.symbols and description.events
    assert capfd.readouterr() == ("", "")
    assert a2l.read_text().count('/include "XCP_104.aml"') == 1  # the A2L itself is left alone


def test_the_plan_include_path_reaches_the_symbol_table(split_a2l):
    a2l, aml = split_a2l
    config = EcuConfig(transport=CanTransport(interface="virtual", channel="unused"), a2l=a2l,
                       a2l_include_path=(aml.parent,))
    assert build_symbol_table(config).resolve("cVcAesCo_X_OscrAmp").dtype == "F32"


def test_an_include_next_to_the_a2l_comes_first(split_a2l, tmp_path):
    a2l, aml = split_a2l
    local = tmp_path / "ecu.a2l"
    local.write_text(a2l.read_text())
    (tmp_path / "XCP_104.aml").write_text(aml.read_text())
    includes = find_includes(local, [aml.parent])
    assert [(i.line, i.name, i.found) for i in includes] == [(8, "XCP_104.aml", tmp_path / "XCP_104.aml")]
    assert "cVcAesCo_X_OscrAmp" in load_a2l(local).symbols


def test_a_parse_error_is_one_line(tmp_path, capfd):
    broken = tmp_path / "broken.a2l"
    broken.write_text('ASAP2_VERSION 1 61\n/begin PROJECT p ""\n  /begin MODULE m ""\n    /begin MEASUREMENT\n')
    with pytest.raises(A2lError, match=r"broken.a2l: cannot parse A2L: ") as info:
        load_a2l(broken)
    assert "\n" not in str(info.value) and "[ERROR" not in str(info.value)
    assert capfd.readouterr() == ("", "")
