"""Wire a plan to an ECU: the real bench (``run``) or the simulated one (``dry-run``).

Both paths open an :class:`~benchctl.ecu.session.EcuSession` over pyxcp and run the
same :class:`~benchctl.sweep.engine.Sweep`; the dry run only differs in where the
session's CAN bus leads (a python-can ``virtual`` channel with the simulated ECU on
the other end, in this process) and in adding the simulator's truth to the results.
"""

from __future__ import annotations

import os
import secrets
import sys
from collections.abc import Callable
from contextlib import AbstractContextManager
from pathlib import Path
from typing import Any

from benchctl.ecu.config import CanTransport, EcuConfig
from benchctl.errors import PlanError, RefusedError, SimConfigError
from benchctl.plan.model import Plan
from benchctl.sweep import dry_run_speed
from benchctl.sweep.dry_run_symbols import simulator_symbols
from benchctl.sweep.dry_run_truth import DryRunTruth
from benchctl.sweep.engine import Sweep, SweepOutcome
from benchctl.sweep.observer import SweepObserver
from benchctl.sweep.resume import ResumeRequest

LOCKSTEP_DAQ_BLOCK_S = 0.03
"""A lockstep dry run's DAQ blocks, ECU seconds (at least one sample of the loop task):
a third of the clock's lead (:data:`LOCKSTEP_LEAD_BLOCKS`), so blocks are handed over by
count, never by the stream's 50 ms wall-clock flush, and the watchdogs see each sample
sooner."""

LOCKSTEP_LEAD_BLOCKS = 3
"""A lockstep dry run's lead in DAQ blocks: the stream's pipeline (slave -> pyxcp ->
buffer -> consumer -> sweep) always holds a full block the consumer can take without
waiting for its wall-clock flush. With 0.03 s blocks of a 10 ms task the lead is 0.09 s:
a decision (a point settled, the next point's writes) lands at most that late in ECU
time, as on a real bench, whose stream hands samples over every 50 ms
(``EcuSession.start_daq``'s ``flush_interval_s``). A 0.3 s lead (0.1 s blocks) made the
dry run pay 0.2-0.3 s per decision that a real bench does not: 30-40 s of the auto
plan's 460 s."""

LOCKSTEP_LEAD_S: float | None = None
"""A lockstep dry run's lead (ECU seconds the clock may run ahead of the consumed DAQ);
None: :data:`LOCKSTEP_LEAD_BLOCKS` blocks (:func:`lockstep_timing`). Must stay above the
block."""


def lockstep_timing(task_period_s: float) -> tuple[float, float]:
    """A lockstep dry run's DAQ block and lead for a loop task of ``task_period_s``.

    Parameters
    ----------
    task_period_s : float
        The simulated ECU's loop task period (its DAQ event), seconds.

    Returns
    -------
    tuple of float
        ``(block_s, lead_s)``: :data:`LOCKSTEP_DAQ_BLOCK_S` rounded to whole samples (at
        least one), and :data:`LOCKSTEP_LEAD_S` if set, else :data:`LOCKSTEP_LEAD_BLOCKS`
        blocks.

    Examples
    --------
    >>> [round(x, 6) for x in lockstep_timing(0.01)]
    [0.03, 0.09]
    >>> [round(x, 6) for x in lockstep_timing(0.1)]
    [0.1, 0.3]
    """
    samples = max(1, round(LOCKSTEP_DAQ_BLOCK_S / task_period_s))
    block_s = samples * task_period_s
    lead_s = LOCKSTEP_LEAD_S if LOCKSTEP_LEAD_S is not None else LOCKSTEP_LEAD_BLOCKS * block_s
    return block_s, lead_s


DRY_RUN_SWITCH_INTERVAL_S = 0.0002
"""GIL switch interval for a dry run: pyxcp ingests ~3x more frames/s with a short one
(facts file), and the sweep's thread waits less for the GIL the simulator holds, which
at 40x is bench time (static-waves-2: 987 s at 0.2 ms, 1038 s at 1 ms)."""


def _run_sweep(plan: Plan, ecu_config: EcuConfig, out_dir: Path,
               observer: SweepObserver | None, truth: Callable[[], Any] | None = None,
               resume: ResumeRequest | None = None, symbols: Any = None,
               pace: Callable[[float], None] | None = None, daq_block_s: float | None = None,
               before_outputs: Callable[[], object] | None = None,
               host_busy: Callable[[], AbstractContextManager[None]] | None = None) -> SweepOutcome:
    from benchctl.ecu.session import EcuSession

    session = EcuSession(ecu_config, symbols=symbols, daq_block_s=daq_block_s)
    session.open()
    try:
        start = resume.verify(session) if resume is not None else None  # refused: nothing written
        return Sweep(plan, session, out_dir=out_dir, observer=observer, truth=truth, resume=start,
                     safe_state_timeout_s=ecu_config.safe_state_timeout_s, pace=pace,
                     host_busy=host_busy, before_outputs=before_outputs).run()
    finally:
        session.close()


def run_on_bench(plan: Plan, out_dir: Path, observer: SweepObserver | None = None, *,
                 resume: ResumeRequest | None = None) -> SweepOutcome:
    """Run the plan against the ECU its ``ecu:`` section names (``resume``: continue a sweep)."""
    if plan.dry_run_only:
        raise PlanError(
            "this plan can only be dry-run (no ecu: section, or ecu.a2l: sim); "
            "use `benchctl dry-run`",
            file=str(plan.source),
        )
    assert plan.ecu is not None  # dry_run_only is False exactly when there is an ecu: section
    return _run_sweep(plan, plan.ecu, out_dir, observer, resume=resume)


def sim_config_of(plan: Plan):
    """The simulator configuration of a plan's ``sim:`` section (default: throttle)."""
    from sim.config import SimConfig
    from sim.config import SimConfigError as SimError

    try:
        return SimConfig.from_mapping(dict(plan.sim)) if plan.sim else SimConfig.default()
    except SimError as exc:
        key = f"sim.{exc.key}" if exc.key else "sim"
        raise SimConfigError(exc.message, file=str(plan.source), key=key) from exc


def dry_run(plan: Plan, out_dir: Path, *, speed: float | None = None,
            observer: SweepObserver | None = None, resume: ResumeRequest | None = None) -> SweepOutcome:
    """Run the plan against the simulated bench, in this process, through pyxcp.

    Parameters
    ----------
    plan : Plan
    out_dir : Path
    speed : float, optional
        Simulated seconds per wall second; default the plan's ``sim.speed``. In lockstep
        (``sim.pacing``, the default) an upper bound: the clock runs at most
        :func:`lockstep_timing`'s lead ahead of the DAQ the sweep consumed, as fast
        as the host allows up to ``speed``, at real time beyond. Free-running, the speed
        against the wall clock, capped to what the transport sustains
        (:mod:`benchctl.sweep.dry_run_speed`).
    observer : SweepObserver, optional
    resume : ResumeRequest, optional
        Continue that sweep (against a new simulator, in the initial state).

    The transport is XCP on CAN FD unless the plan's ``sim:`` says ``can_fd: false``.
    """
    from sim.bench import SimulatedBench
    from sim.lockstep import LockstepGate
    from sim.xcp.can_transport import CAN_FD, CLASSIC_CAN

    sim_config = sim_config_of(plan)
    frame_format = CAN_FD if sim_config.can_fd else CLASSIC_CAN
    requested = speed if speed is not None else sim_config.speed
    block_s, lead_s = lockstep_timing(sim_config.task_period_s)
    gate = LockstepGate(lead_s) if sim_config.pacing == "lockstep" else None
    if gate is None:
        pace = max_dry_run_speed(plan, sim_config, requested)
        if pace.capped and observer is not None:
            observer.note(f"simulator speed lowered to {pace.speed:.1f}x: {pace.transport} takes "
                          f"{pace.frames_per_sample} DAQ frame(s) per sample of this plan's "
                          f"{len(plan.signals.recorded())} signals (bound: {pace.limit})")
        speed = pace.speed
    else:
        speed = requested  # the lockstep is the flow control: nothing piles up in the stream
    channel = f"benchctl-dry-run-{os.getpid()}-{secrets.token_hex(4)}"
    transport = CanTransport(interface="virtual", channel=channel, fd=sim_config.can_fd,
                             data_bitrate=frame_format.data_bitrate if sim_config.can_fd else None)
    out_dir.mkdir(parents=True, exist_ok=True)
    previous_interval = sys.getswitchinterval()
    sys.setswitchinterval(DRY_RUN_SWITCH_INTERVAL_S)
    try:
        with SimulatedBench(sim_config, channel=channel, speed=speed,
                            can_id_master=transport.can_id_master, can_id_slave=transport.can_id_slave,
                            frame_format=frame_format, lockstep=gate) as bench, \
                DryRunTruth(plan, sim_config, bench, results_path=out_dir / "results.json") as truth:
            a2l_path = bench.write_a2l(out_dir / "sim.a2l")
            base = plan.ecu
            ecu_config = EcuConfig(
                transport=transport,
                timeout_s=base.timeout_s if base else 2.0,
                connect_retries=base.connect_retries if base else 2,
                retries=base.retries if base else 2,
                safe_state_timeout_s=base.safe_state_timeout_s if base else 60.0,
                seed_key="sim.seedkey:compute_key" if sim_config.seed_key else None,
                a2l=a2l_path,
                symbols=(),
                limits=dict(base.limits) if base else {},
            )
            outcome = _run_sweep(plan, ecu_config, out_dir, observer,
                                 truth=truth, resume=resume, symbols=simulator_symbols(bench.ecu),
                                 pace=gate.consumed if gate is not None else None,
                                 host_busy=gate.holding if gate is not None else None,
                                 daq_block_s=block_s if gate is not None else None,
                                 # auto / refine / amplitude control: the describing function at the
                                 # measured points, in results.json before the plot and the report
                                 before_outputs=truth.finish)
            return outcome
    finally:
        sys.setswitchinterval(previous_interval)


RUN_FILES = ("results.json", "recording.mf4")
"""Files whose presence marks a directory as holding a run already."""


def max_dry_run_speed(plan: Plan, sim_config: Any, requested: float | None = None) -> dry_run_speed.DryRunSpeed:
    """The dry run's speed for ``plan`` on the simulator ``sim_config`` describes (see
    :func:`benchctl.sweep.dry_run_speed.max_dry_run_speed`); signal sizes from its memory map."""
    from sim.ecu import SimulatedEcu

    memory = SimulatedEcu(sim_config).memory
    sizes = [memory.symbol(name).size if name in memory else 4 for name in plan.signals.recorded()]
    return dry_run_speed.max_dry_run_speed(sizes, sim_config.task_period_s, fd=sim_config.can_fd,
                                           requested=requested)


def with_output(plan: Plan, out: str | None) -> Path:
    """The output directory of a new run; never one that holds an earlier run.

    ``--out`` if given, else the plan's ``output.dir``. When that directory already
    holds a run (a ``results.json`` or ``recording.mf4``), the first free sibling
    ``DIR-2``, ``DIR-3``, ... is used instead: a run never overwrites measured data.

    Raises
    ------
    RefusedError
        That directory or a sibling ``DIR-N`` holds a sweep whose host died and that was
        never restored (``"status": "running"``): run ``benchctl restore`` on it first.
    """
    base = Path(out) if out else Path(plan.output.directory)
    unrestored = unrestored_sweep(base)
    if unrestored is not None:
        raise RefusedError(f"{unrestored} holds a sweep that never finished (status running: its host "
                           f"died, or it still runs); run `benchctl restore {unrestored}` first")
    candidate, n = base, 1
    while any((candidate / name).exists() for name in RUN_FILES):
        n += 1
        candidate = base.with_name(f"{base.name}-{n}")
    return candidate


def unrestored_sweep(base: Path) -> Path | None:
    """``base`` or its first sibling ``base-N`` whose ``results.json`` says ``running``, or None."""
    import json
    import re

    pattern = re.compile(re.escape(base.name) + r"-[0-9]+")
    candidates = [base]
    if base.parent.is_dir():
        candidates += sorted((p for p in base.parent.iterdir() if pattern.fullmatch(p.name)),
                             key=lambda p: int(p.name.rsplit("-", 1)[1]))
    for directory in candidates:
        try:
            document = json.loads((directory / "results.json").read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue
        if isinstance(document, dict) and document.get("status") == "running":
            return directory
    return None


__all__ = ["dry_run", "run_on_bench", "sim_config_of", "unrestored_sweep", "with_output"]
