"""Run the simulated ECU standalone: ``python -m sim --config FILE --interface virtual --channel NAME``.

It serves XCP on CAN until Ctrl-C (or SIGTERM), printing one status line. Exit codes:
0 after a clean stop, 1 if the bus cannot be opened or the runner fails, 2 for a bad
configuration or bad arguments, 130 if interrupted while starting.

Note that python-can's ``virtual`` interface only connects buses inside one process;
to reach this simulator from another process use a real or shared interface.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from collections.abc import Sequence
from types import FrameType

import can

from sim.bench import SimulatedBench
from sim.config import SimConfig, SimConfigError, load_sim_config

EXIT_OK = 0
EXIT_RUNTIME = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


def _int_auto(text: str) -> int:
    return int(text, 0)


def build_parser() -> argparse.ArgumentParser:
    """The command-line parser."""
    parser = argparse.ArgumentParser(prog="python -m sim", description="Simulated engine ECU with an XCP-on-CAN slave.")
    parser.add_argument("--config", metavar="FILE", help="simulator configuration (YAML); default: the throttle model")
    parser.add_argument("--interface", default="virtual", help="python-can interface (default: virtual)")
    parser.add_argument("--channel", required=True, help="python-can channel")
    parser.add_argument("--speed", type=float, help="simulated seconds per wall second (default: the config's speed)")
    parser.add_argument("--a2l", metavar="OUT", help="write the ECU's A2L file here before starting")
    parser.add_argument("--can-id-master", type=_int_auto, default=0x7E0, help="CAN id master -> slave (0x7E0)")
    parser.add_argument("--can-id-slave", type=_int_auto, default=0x7E1, help="CAN id slave -> master (0x7E1)")
    parser.add_argument("--extended-id", action="store_true", help="29-bit CAN ids")
    parser.add_argument("--seed-key", action="store_true", help="lock CAL/PAG and DAQ behind seed & key")
    return parser


def _error(message: str) -> None:
    print(f"sim: error: {message}", file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the simulator until interrupted.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments without the program name; default ``sys.argv[1:]``.

    Returns
    -------
    int
        The exit code.
    """
    args = build_parser().parse_args(argv)
    try:
        config = load_sim_config(args.config) if args.config else SimConfig.default()
        bench = SimulatedBench(
            config,
            channel=args.channel,
            interface=args.interface,
            speed=config.speed if args.speed is None else args.speed,
            can_id_master=args.can_id_master,
            can_id_slave=args.can_id_slave,
            extended_id=args.extended_id,
            seed_key_required=True if args.seed_key else None,
        )
    except SimConfigError as exc:
        if exc.file is None and args.config:  # raised while building the ECU: name the file
            exc = SimConfigError(exc.message, key=exc.key, file=args.config)
        _error(str(exc))
        return EXIT_USAGE
    except ValueError as exc:
        _error(str(exc))
        return EXIT_USAGE
    try:
        a2l_note = f", A2L {bench.write_a2l(args.a2l)}" if args.a2l else ""
        bench.start()
    except (OSError, can.CanError) as exc:
        _error(f"{type(exc).__name__}: {exc}")
        return EXIT_RUNTIME

    stop = threading.Event()

    def _on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    previous = {sig: signal.signal(sig, _on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    ids = bench.ids
    print(
        f"sim: {config.model} model on {args.interface}:{args.channel}, XCP CAN ids 0x{ids.master:X}/0x{ids.slave:X}"
        f"{' (29-bit)' if ids.extended else ''}, speed {bench.speed:g}x"
        f"{', seed & key' if bench.slave.options.seed_key_required else ''}{a2l_note}; Ctrl-C to stop",
        flush=True,
    )
    try:
        while not stop.wait(0.2):
            if not bench.status().running:
                break
    finally:
        bench.stop()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    status = bench.status()
    if status.error:
        _error(f"simulator stopped: {status.error}")
        return EXIT_RUNTIME
    print(f"sim: stopped after {status.sim_time_s:.3f} s simulated", flush=True)
    return EXIT_OK


if __name__ == "__main__":
    try:
        sys.exit(main())
    except KeyboardInterrupt:  # Ctrl-C before the simulator was up
        sys.exit(EXIT_INTERRUPTED)
