"""``python -m experiments {bench,compile,replicate,report,secure,swarm,sweep}``: the command
line."""

from __future__ import annotations

import argparse
import signal
import sys

from analysis import report, sweep
from benchmarks import bench
from experiments import kernels, replicate
from operations import launch, secure
from swarm_protocol.errors import SwarmError
from swarm_protocol.files import EXIT_WRITE_FAILED


def main(argv: list[str] | None = None) -> int:
    # Ctrl-C stops every command, also when its shell started it with SIGINT ignored (a
    # background job of a script, nohup): Python leaves an ignored SIGINT ignored
    signal.signal(signal.SIGINT, signal.default_int_handler)
    parser = argparse.ArgumentParser(prog="python -m experiments", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    bench.add_parser(sub)
    kernels.add_parser(sub)
    replicate.add_parser(sub)
    report.add_parser(sub)
    launch.add_parser(sub)
    secure.add_parser(sub)
    sweep.add_parser(sub)
    args = parser.parse_args(argv)
    try:
        return int(args.run(args) or 0)
    except SwarmError as exc:  # bad config, arena or directory: a clear message, no trace
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a full disk, a read-only or missing directory
        print(
            f"error: cannot write results: {exc}. Checkpoints already written are intact; "
            f"free the space (or fix the directory) and rerun the same command to resume.",
            file=sys.stderr,
        )
        return EXIT_WRITE_FAILED
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
