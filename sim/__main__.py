"""Run the simulated ECU standalone: ``python -m sim --config FILE --interface virtual --channel NAME``.

It serves XCP on CAN (``--channel``; classic CAN, 8-byte frames, unless ``--can-fd``:
64-byte CAN FD frames with bit-rate switch, MAX_CTO = MAX_DTO = 64, as a plan's
``sim.can_fd`` gives a dry run) or on Ethernet (``--eth udp:HOST:PORT`` or
``--eth tcp:HOST:PORT``, port 0 for a free one) until Ctrl-C (or SIGTERM), printing one
status line. On Ethernet, once the socket is bound, that line is
``sim: serving XCP on udp:127.0.0.1:40123 (...)`` with the real port: a test can wait
for it. Each configured fault that fires prints ``sim: fault: ...``. Exit codes: 0
after a clean stop, 1 if the bus or socket cannot be opened or the runner fails, 2 for
a bad configuration or bad arguments, 130 if interrupted while starting.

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
from sim.xcp.can_transport import CAN_FD, CLASSIC_CAN, CanFrameFormat
from sim.xcp.eth_transport import EthSlaveTransport, parse_endpoint

EXIT_OK = 0
EXIT_RUNTIME = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


def _int_auto(text: str) -> int:
    return int(text, 0)


def build_parser() -> argparse.ArgumentParser:
    """The command-line parser."""
    parser = argparse.ArgumentParser(prog="python -m sim", description="Simulated engine ECU with an XCP slave.")
    parser.add_argument("--config", metavar="FILE", help="simulator configuration (YAML); default: the throttle model")
    parser.add_argument("--interface", default="virtual", help="python-can interface (default: virtual)")
    where = parser.add_mutually_exclusive_group(required=True)
    where.add_argument("--channel", help="python-can channel: XCP on CAN")
    where.add_argument(
        "--eth", metavar="PROTO:HOST:PORT", help="XCP on Ethernet: udp:HOST:PORT or tcp:HOST:PORT (port 0: a free one)"
    )
    frames = parser.add_mutually_exclusive_group()
    frames.add_argument("--can-fd", dest="can_fd", action="store_true", default=False,
                        help="XCP on CAN FD: frames up to 64 bytes, bit-rate switch, MAX_CTO/MAX_DTO 64")
    frames.add_argument("--classic-can", dest="can_fd", action="store_false",
                        help="XCP on classic CAN: 8-byte frames (the default; the config's can_fd is the dry run's)")
    parser.add_argument("--speed", type=float, help="simulated seconds per wall second (default: the config's speed)")
    parser.add_argument("--a2l", metavar="OUT", help="write the ECU's A2L file here before starting")
    parser.add_argument("--can-id-master", type=_int_auto, default=0x7E0, help="CAN id master -> slave (0x7E0)")
    parser.add_argument("--can-id-slave", type=_int_auto, default=0x7E1, help="CAN id slave -> master (0x7E1)")
    parser.add_argument("--extended-id", action="store_true", help="29-bit CAN ids")
    parser.add_argument("--seed-key", action="store_true", help="lock CAL/PAG and DAQ behind seed & key")
    return parser


def frame_format_of(args: argparse.Namespace) -> CanFrameFormat:
    """The CAN frame format the arguments ask for (classic CAN unless ``--can-fd``)."""
    return CAN_FD if args.can_fd else CLASSIC_CAN


def make_bench(args: argparse.Namespace, config: SimConfig, transport: EthSlaveTransport | None = None) -> SimulatedBench:
    """The simulated bench the parsed arguments describe (not started).

    Parameters
    ----------
    args : argparse.Namespace
        From :func:`build_parser`.
    config : SimConfig
        The simulator configuration (``--config``, or the default).
    transport : EthSlaveTransport, optional
        XCP on Ethernet instead of CAN (``--eth``).

    Raises
    ------
    ValueError
        Bad CAN ids or speed.
    """
    return SimulatedBench(
        config,
        channel=args.channel or "",
        transport=transport,
        interface=args.interface,
        speed=config.speed if args.speed is None else args.speed,
        can_id_master=args.can_id_master,
        can_id_slave=args.can_id_slave,
        extended_id=args.extended_id,
        seed_key_required=True if args.seed_key else None,
        frame_format=frame_format_of(args),
    )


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
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.eth and args.can_fd:
        parser.error("--can-fd is for XCP on CAN (--channel), not --eth")
    try:
        endpoint = parse_endpoint(args.eth) if args.eth else None
    except ValueError as exc:
        _error(str(exc))
        return EXIT_USAGE
    transport: EthSlaveTransport | None = None
    try:
        config = load_sim_config(args.config) if args.config else SimConfig.default()
        if endpoint is not None:
            transport = EthSlaveTransport(endpoint)
        bench = make_bench(args, config, transport)
    except SimConfigError as exc:
        if exc.file is None and args.config:  # raised while building the ECU: name the file
            exc = SimConfigError(exc.message, key=exc.key, file=args.config)
        _close(transport)
        _error(str(exc))
        return EXIT_USAGE
    except ValueError as exc:
        _close(transport)
        _error(str(exc))
        return EXIT_USAGE
    except OSError as exc:  # the socket cannot be bound
        _error(f"{args.eth}: {exc.strerror or exc}")
        return EXIT_RUNTIME
    try:
        a2l_note = f", A2L {bench.write_a2l(args.a2l)}" if args.a2l else ""
        bench.start()
    except (OSError, can.CanError) as exc:
        _close(transport)
        _error(f"{type(exc).__name__}: {exc}")
        return EXIT_RUNTIME
    try:
        return _serve(bench, args, transport, a2l_note)
    finally:
        _close(transport)


def _close(transport: EthSlaveTransport | None) -> None:
    if transport is not None:
        transport.close()


def _ready_line(bench: SimulatedBench, args: argparse.Namespace, transport: EthSlaveTransport | None, a2l_note: str) -> str:
    config = bench.config
    locked = ", seed & key" if bench.slave.options.seed_key_required else ""
    faults = f", {len(config.faults)} fault(s) configured" if config.faults else ""
    if transport is not None:
        return (
            f"sim: serving XCP on {transport.endpoint} ({config.model} model, speed {bench.speed:g}x, "
            f"MAX_CTO {transport.max_cto}, MAX_DTO {transport.max_dto}{locked}{faults}{a2l_note}); Ctrl-C to stop"
        )
    ids = bench.ids
    frames = f"CAN FD, MAX_DLC {bench.frame_format.max_dlc}" if bench.frame_format.fd else "classic CAN"
    return (
        f"sim: {config.model} model on {args.interface}:{args.channel}, XCP on {frames}, CAN ids "
        f"0x{ids.master:X}/0x{ids.slave:X}{' (29-bit)' if ids.extended else ''}, speed {bench.speed:g}x"
        f"{locked}{faults}{a2l_note}; Ctrl-C to stop"
    )


def _serve(bench: SimulatedBench, args: argparse.Namespace, transport: EthSlaveTransport | None, a2l_note: str) -> int:
    """Run until a signal or the runner dies; print each fault as it fires."""
    stop = threading.Event()

    def _on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    previous = {sig: signal.signal(sig, _on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    print(_ready_line(bench, args, transport, a2l_note), flush=True)
    printed = 0
    try:
        while not stop.wait(0.05):
            status = bench.status()
            printed = _print_faults(status.faults, printed)
            if not status.running:
                break
    finally:
        bench.stop()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    status = bench.status()
    _print_faults(status.faults, printed)
    if status.error:
        _error(f"simulator stopped: {status.error}")
        return EXIT_RUNTIME
    lost = f", {status.daq_packets_lost} DAQ packets lost by faults" if bench.config.faults else ""
    print(f"sim: stopped after {status.sim_time_s:.3f} s simulated, {status.daq_packets_sent} DAQ packets sent{lost}",
          flush=True)
    return EXIT_OK


def _print_faults(records: Sequence[object], printed: int) -> int:
    for record in records[printed:]:
        print(f"sim: fault: {record}", flush=True)
    return len(records)


if __name__ == "__main__":
    try:
        sys.exit(main())
    except KeyboardInterrupt:  # Ctrl-C before the simulator was up
        sys.exit(EXIT_INTERRUPTED)
