"""``sitl`` / ``python -m sitl``: the simulated quadrotor plant process.

Time modes (as PX4 and ArduPilot SITL; ``docs/plant-link.md`` "Time and modes"):

- default: lockstep paced at 1x: one frame per answer, never a frame skipped, simulated time at
  most wall-clock speed;
- ``--speedup N``: lockstep paced at N x wall clock (at most; slower when the peer or the CPU
  cannot keep up); ``--speedup max``: lockstep unpaced, as fast as the answers come;
- ``--lockstep``: alias kept for existing scripts: lockstep, unpaced unless ``--speedup N``;
- ``--free-running [--speedup N]``: the plant advances at N x wall clock (default 1) without
  waiting, holds the last command and cuts the motors after ``link.command_timeout_s``.

Examples::

    sitl                                   # ground-start scenario, lockstep at real time, tcp/127.0.0.1:7447
    sitl --speedup max --scenario paper-nominal --truth-log out/truth.csv
    sitl --instance 1 --speedup 4          # second vehicle: port 7448, keys quad/1/..., lockstep <= 4x
    sitl --free-running                    # free-running at real time (ESC-style command timeout)
    sitl --router tcp/10.0.0.1:7446        # through a zenoh router (python -m sitl.router) on another host

Exit codes: 0 clean stop (signal or --duration), 1 runtime/link error, 2 bad arguments or
configuration (the message names the file and key).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import logging  # noqa: E402
import signal  # noqa: E402
import sys  # noqa: E402

DEFAULT_SCENARIO = "ground-start"

log = logging.getLogger("sitl")


def parse_speedup(text: str) -> float:
    """``max`` -> 0.0 (unpaced lockstep); a positive finite number -> that speed-up."""
    if text.strip().lower() == "max":
        return 0.0
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--speedup must be a positive number or 'max', got {text!r}") from None
    if not (value > 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"--speedup must be a positive number or 'max', got {text!r}")
    return value


def resolve_mode(args: argparse.Namespace) -> tuple[bool, float]:
    """(lockstep, speedup) of the parsed options; speedup 0 = unpaced lockstep."""
    if args.free_running:
        return False, 1.0 if args.speedup is None else args.speedup
    if args.speedup is None:
        return True, 0.0 if args.lockstep else 1.0
    return True, args.speedup


def build_parser() -> argparse.ArgumentParser:
    from autopilot.configuration import add_config_arguments

    p = argparse.ArgumentParser(
        prog="sitl",
        description="Simulated quadrotor plant serving the zenoh plant link (docs/plant-link.md).",
    )
    add_config_arguments(p, scenario_default=DEFAULT_SCENARIO)
    p.add_argument("--seed", type=int, default=0, help="seed of every random source of the plant (default 0)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", action="store_true",
                      help="lockstep (the default mode), unpaced unless --speedup N is given: kept so existing "
                           "scripts keep their meaning (same as --speedup max)")
    mode.add_argument("--free-running", action="store_true",
                      help="free-running plant: advance at --speedup x wall clock (default 1) without waiting "
                           "for answers, hold the last command, cut the motors after link.command_timeout_s")
    p.add_argument("--speedup", type=parse_speedup, default=None, metavar="N|max",
                   help="lockstep: simulated time runs at most N times wall clock (default 1; 'max': unpaced, "
                        "as fast as answered); --free-running: runs at N times wall clock")
    p.add_argument("--instance", type=int, default=0, metavar="I",
                   help="vehicle instance: keys <prefix>/I/..., default port base_port + I")
    p.add_argument("--truth-log", type=str, default=None, metavar="FILE.csv", help="write the ground-truth CSV log")
    p.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help="zenoh endpoint to listen on (repeatable; default tcp/<link.listen_host>:<base_port+I>)")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="zenoh endpoint to connect to as well (repeatable)")
    p.add_argument("--router", default=None, metavar="ENDPOINT",
                   help="reach the autopilot through the zenoh router at ENDPOINT (e.g. tcp/10.0.0.1:7446, "
                        "python -m sitl.router) as its client; the plant then listens nowhere unless --listen "
                        "(default link.router)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds of simulated time")
    p.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=getattr(logging, args.log_level), stream=sys.stderr,
                        format="%(asctime)s %(name)s %(levelname)s: %(message)s")
    if args.free_running and args.speedup == 0.0:
        parser.error("--free-running needs a numeric --speedup (max is lockstep only)")
    if args.duration is not None and not args.duration > 0:
        parser.error(f"--duration must be > 0, got {args.duration}")
    if not 0 <= args.instance <= 1000:
        parser.error(f"--instance must be in [0, 1000], got {args.instance}")

    from autopilot.configuration import ConfigError, config_from_args

    try:
        config = config_from_args(args)
    except ConfigError as exc:
        print(f"sitl: configuration error: {exc}", file=sys.stderr)
        return 2
    from autopilot.plant_link.security import plant_endpoints, session_config
    from autopilot.plant_link.transport import check_link_files

    if args.router is not None:
        try:
            config = dataclasses.replace(config, link=dataclasses.replace(config.link, router=args.router))
            config.link.validate()
        except ConfigError as exc:
            print(f"sitl: --router {args.router!r}: {exc}", file=sys.stderr)
            return 2
    try:
        listen, connect = plant_endpoints(config.link, args.instance, args.listen, args.connect)
        session_config("plant", config.link, listen=listen, connect=connect, instance=args.instance)
        check_link_files(config.link, "plant", args.instance)
    except ConfigError as exc:
        print(f"sitl: configuration error: {exc}", file=sys.stderr)
        return 2
    if config.link.base_port + args.instance > 65535:
        print(f"sitl: configuration error: link.base_port {config.link.base_port} + instance {args.instance} "
              f"exceeds 65535", file=sys.stderr)
        return 2

    from sitl.plant import Plant
    from sitl.server import PlantServer
    from sitl.truth_log import TruthLogWriter

    try:
        plant = Plant(config, seed=args.seed)
    except ConfigError as exc:
        print(f"sitl: configuration error: {exc}", file=sys.stderr)
        return 2
    log.info("sitl starting: scenario %s (%s), seed %d, instance %d, model %s", config.scenario.name or "(none)",
             config.scenario.description, args.seed, args.instance, config.scenario.plant.model)

    truth_log = None
    if args.truth_log:
        try:
            truth_log = TruthLogWriter(args.truth_log)
        except OSError as exc:
            print(f"sitl: cannot write truth log {args.truth_log}: {exc}", file=sys.stderr)
            return 2
        log.info("truth log: %s", args.truth_log)

    lockstep, speedup = resolve_mode(args)
    server = PlantServer(config, plant, instance=args.instance, lockstep=lockstep, speedup=speedup,
                         listen=args.listen, connect=args.connect, truth_log=truth_log,
                         duration_s=args.duration)

    def on_signal(signum, _frame):
        server.request_stop(signal.Signals(signum).name)

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        return server.run()
    except Exception as exc:  # zenoh open failure (port in use, bad endpoint), plant errors
        log.error("sitl failed: %s: %s", type(exc).__name__, exc)
        if truth_log is not None and not truth_log.closed:
            truth_log.close()
        return 1


if __name__ == "__main__":
    sys.exit(main())
