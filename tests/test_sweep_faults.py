"""The whole sweep through each fault the simulator injects (issue 9, targets).

Dry runs (XCP on CAN FD, in process) for every fault kind; ``benchctl run`` against
``python -m sim --eth udp:127.0.0.1:0`` in a subprocess for a late answer, a lost one,
a 3 s silence and an ECU reset. The plan: the loop model, two tunings, three periods,
no refinement, ``ecu.timeout_s`` 0.3 s (a dry run takes its link settings from the
plan's ``ecu:`` section too). See tests/sweep_fault_support.py for each fault's moment.

- A late or lost answer, ERR_CMD_BUSY, timestamp jitter of up to 5 cycles: the sweep
  completes (exit 0) with the margins of the same sweep without the fault, within their
  intervals; ``link`` in results.json counts the recovery, the recording has its events.
- A 3 s silence (of wall time: the master's timeouts are wall-clock), an ECU reset:
  whatever the sweep's status, the safe state is verified (every calibration written
  read back at its initial value, the oscillator off); the reset names itself.
- DAQ loss: the sweep stops on the lost samples (the LossWatcher has no tolerance:
  any sample lost stops it), safe state verified.
- Every time: each sample the simulator sent and did not lose is in the recording.
"""

from __future__ import annotations

import re

import pytest

from tests.sweep_fault_support import FAULTS, SURVIVABLE, TIMED, FaultRun, eth_fault, run_dry, run_eth

MARGIN_FLOOR = {"gm_db": 0.3, "pm_deg": 2.0}
"""Smallest difference allowed between two runs' margins (their intervals can be narrower)."""


@pytest.fixture(scope="module")
def baseline(tmp_path_factory: pytest.TempPathFactory) -> FaultRun:
    """The same sweep as a dry run without a fault."""
    run = run_dry(tmp_path_factory.mktemp("baseline"), None)
    assert run.exit_status == 0 and run.doc["status"] == "completed"
    assert run.samples == run.daq_packets_sent > 1000  # CAN FD: one DAQ packet per sample
    return run


def assert_same_margins(run: FaultRun, reference: FaultRun) -> None:
    for tuning, ref in zip(run.doc["tunings"], reference.doc["tunings"], strict=True):
        margins, ref_margins = tuning["margins"], ref["margins"]
        measured = [key for key in MARGIN_FLOOR if ref_margins.get(key) is not None]
        assert measured, f"{ref['name']}: the reference sweep measured no margin"
        for key in MARGIN_FLOOR:
            assert (margins.get(key) is None) == (ref_margins.get(key) is None), (tuning["name"], key)
        for key in measured:
            (lo, hi), (ref_lo, ref_hi) = margins[f"{key}_ci"], ref_margins[f"{key}_ci"]
            allowed = max(MARGIN_FLOOR[key], (hi - lo) / 2 + (ref_hi - ref_lo) / 2)
            assert abs(margins[key] - ref_margins[key]) <= allowed, (tuning["name"], key, margins, ref_margins)


def assert_every_sample_recorded(run: FaultRun) -> None:
    """The simulator's DAQ packets sent (the lost ones not counted) are all in the recording."""
    assert run.samples == run.daq_packets_sent, (run.samples, run.daq_packets_sent, run.daq_packets_lost)


def assert_recovery_counted(kind: str, run: FaultRun) -> None:
    link = run.link
    texts = [text for _, text in run.events]
    if kind in ("delay_answer", "drop_answer"):
        assert link["timeouts"] >= 1 and link["repeats"] >= 1 and link["resyncs"] >= 1, link
        assert any("timed out after 0.3 s" in t for t in texts), texts
        assert any("resynchronised by SYNCH" in t for t in texts), texts
        assert any("repeated (attempt 2, after timeout)" in t for t in texts), texts
    elif kind == "busy":
        assert link["timeouts"] == 0 and link["repeats"] >= 1, link
        assert any("after ERR_CMD_BUSY" in t for t in texts), texts
    else:  # jitter: nothing happened on the link
        assert link == {"timeouts": 0, "repeats": 0, "resyncs": 0, "reconnects": 0}, link
    assert link["reconnects"] == 0, link


def assert_safe_state_verified(run: FaultRun) -> None:
    doc = run.doc
    assert doc["calibration_final"] is not None, "nothing was written before the fault: move the fault"
    assert run.safe_state_verified, (doc["calibration_initial"], doc["calibration_final"])
    assert doc["status"] != "running"


def assert_fault_mid_sweep(run: FaultRun) -> None:
    assert run.fault_records, "the fault never fired"
    assert run.sample_times_s[0] < run.fault_times_s[0] < run.sample_times_s[-1] + 0.1, (
        run.fault_records[:1], run.sample_times_s[[0, -1]])


@pytest.mark.parametrize("kind", SURVIVABLE)
def test_dry_run_goes_through(kind: str, baseline: FaultRun, tmp_path) -> None:
    run = run_dry(tmp_path, FAULTS[kind])
    assert run.fault_records, "the fault never fired"
    assert run.exit_status == 0, run.doc["stop_reason"]
    assert run.doc["status"] == "completed" and run.doc["stop_reason"] is None
    assert all(p["settled"] for t in run.doc["tunings"] for p in t["points"])
    assert_same_margins(run, baseline)
    assert_recovery_counted(kind, run)
    assert_safe_state_verified(run)
    assert run.daq_packets_lost == 0
    assert_every_sample_recorded(run)
    if kind == "jitter":  # the 10 ms task (event 0) was late by up to 5 cycles
        late_us = [int(m.group(1)) for r in run.fault_records if (m := re.search(r"event 0: sample (\d+) us late", r))]
        assert max(late_us) > 40_000 and len(late_us) > 100, late_us[:20]


@pytest.mark.parametrize("kind", TIMED)
def test_dry_run_link_outage_ends_in_a_verified_safe_state(kind: str, tmp_path) -> None:
    run = run_dry(tmp_path, FAULTS[kind])
    assert_fault_mid_sweep(run)
    assert_safe_state_verified(run)
    link = run.link  # a silence may end while SYNCH is repeated (resync) or after (reconnect)
    assert link["timeouts"] >= 1 and link["resyncs"] + link["reconnects"] >= 1, link
    if kind == "reset":
        assert link["reconnects"] >= 1, link
        assert "reset" in (run.doc["stop_reason"] or ""), run.doc["stop_reason"]
        assert any("ECU reset detected" in text for _, text in run.events), run.events
    assert_every_sample_recorded(run)


def test_dry_run_daq_loss_stops_on_the_lost_sample(tmp_path) -> None:
    run = run_dry(tmp_path, FAULTS["daq_loss"])
    assert run.daq_packets_lost >= 1
    assert run.exit_status == 3 and run.doc["status"] == "stopped_early"
    assert run.doc["stop_kind"] == "watchdog" and "DAQ samples lost" in run.doc["stop_reason"]
    assert_safe_state_verified(run)
    assert_every_sample_recorded(run)


@pytest.mark.parametrize("kind", ["delay_answer", "drop_answer"])
def test_run_over_udp_goes_through_a_late_or_lost_answer(kind: str, baseline: FaultRun, tmp_path) -> None:
    fault, speed = eth_fault(kind)
    run = run_eth(tmp_path, "udp", fault, speed)
    assert run.fault_records, "the fault never fired"
    assert run.exit_status == 0, run.output[-2000:]
    assert run.doc["status"] == "completed"
    assert_same_margins(run, baseline)  # the simulator is the same over CAN and UDP
    assert_recovery_counted(kind, run)
    assert_safe_state_verified(run)
    assert "ECU restored and verified" in run.output


@pytest.mark.parametrize("kind", TIMED)
def test_run_over_udp_link_outage_ends_in_a_verified_safe_state(kind: str, tmp_path) -> None:
    fault, speed = eth_fault(kind)
    run = run_eth(tmp_path, "udp", fault, speed)
    assert_fault_mid_sweep(run)
    assert_safe_state_verified(run)
    link = run.link
    assert link["timeouts"] >= 1 and link["resyncs"] + link["reconnects"] >= 1, link
    if kind == "reset":
        assert link["reconnects"] >= 1, link
        assert "reset" in (run.doc["stop_reason"] or ""), run.doc["stop_reason"]
    assert "SAFE STATE NOT VERIFIED" not in run.output, run.output[-2000:]
