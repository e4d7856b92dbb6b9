"""A child for the spawner's tests: ``python -m tests.operations.spawned FLAG``. It writes
"up" to FLAG, its own memory's USS (MB, from /proc/self/smaps_rollup) to FLAG.uss, then
waits; on SIGINT it writes "ended by SIGINT" and exits 0, on SIGTERM "ended by SIGTERM" and
exits 3."""

import pathlib
import signal
import sys
import time


def _uss_mb() -> float:
    kb = 0
    for line in pathlib.Path("/proc/self/smaps_rollup").read_text().splitlines():
        name, _, rest = line.partition(":")
        if name in ("Private_Clean", "Private_Dirty"):
            kb += int(rest.split()[0])
    return kb / 1024


def main() -> int:
    flag = pathlib.Path(sys.argv[1])

    def bye(signum, frame):
        name = signal.Signals(signum).name
        flag.write_text(f"ended by {name}")
        sys.exit(0 if signum == signal.SIGINT else 3)

    signal.signal(signal.SIGINT, bye)
    signal.signal(signal.SIGTERM, bye)
    flag.with_suffix(".uss").write_text(f"{_uss_mb():.1f}")
    flag.write_text("up")
    print("spawned: up", flush=True)
    while True:
        time.sleep(0.05)


if __name__ == "__main__":
    sys.exit(main())
