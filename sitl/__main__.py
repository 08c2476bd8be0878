"""``sitl`` / ``python -m sitl``: the simulated quadrotor plant process.

Examples::

    sitl                                   # ground-start scenario, paced at real time, tcp/127.0.0.1:7447
    sitl --lockstep --scenario paper-nominal --truth-log out/truth.csv
    sitl --instance 1 --speedup 4          # second vehicle: port 7448, keys quad/1/...
    sitl --connect tcp/10.0.0.2:7447       # also reach a zenoh router

Exit codes: 0 clean stop (signal or --duration), 1 runtime/link error, 2 bad arguments or
configuration (the message names the file and key).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import logging  # noqa: E402
import signal  # noqa: E402
import sys  # noqa: E402

DEFAULT_SCENARIO = "ground-start"

log = logging.getLogger("sitl")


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
                      help="advance one frame only when a command answering the current frame arrives")
    mode.add_argument("--speedup", type=float, default=None, metavar="X",
                      help="paced mode: run at X times wall-clock speed (default 1)")
    p.add_argument("--instance", type=int, default=0, metavar="I",
                   help="vehicle instance: keys <prefix>/I/..., default port base_port + I")
    p.add_argument("--truth-log", type=str, default=None, metavar="FILE.csv", help="write the ground-truth CSV log")
    p.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help="zenoh endpoint to listen on (repeatable; default tcp/<link.listen_host>:<base_port+I>)")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="zenoh endpoint to connect to, e.g. a router (repeatable)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds of simulated time")
    p.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=getattr(logging, args.log_level), stream=sys.stderr,
                        format="%(asctime)s %(name)s %(levelname)s: %(message)s")
    if args.speedup is not None and not args.speedup > 0:
        parser.error(f"--speedup must be > 0, got {args.speedup}")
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

    server = PlantServer(config, plant, instance=args.instance, lockstep=args.lockstep,
                         speedup=args.speedup if args.speedup is not None else 1.0,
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
