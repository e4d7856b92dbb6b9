"""A screenshot of the Rerun viewer showing a recording, without a display
(``deploy/screenshot.sh``, which provides the software Vulkan driver this needs).

The viewer binary runs headless (``--headless``), its server bound to loopback on a free
port; `rerun.experimental.ViewerClient` opens the recording, waits for it to load, moves the
time cursor to the recording's last tick and takes the picture (the plain ``--screenshot-to``
fires before a large file has loaded). The viewer is then stopped by its pid.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

from operations.processes import free_port
from operations.viewer import viewer_binary


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m operations.screenshot", description=__doc__)
    p.add_argument("rrd", type=Path)
    p.add_argument("png", type=Path)
    p.add_argument("--size", default="1600x900", help="window size, WIDTHxHEIGHT")
    p.add_argument("--timeout", type=float, default=60.0, help="seconds for the viewer to start")
    args = p.parse_args(argv)
    from observer.recorder import screenshot  # the one module that speaks to rerun

    port = free_port()
    cmd = [
        viewer_binary(), "--headless", "--renderer", "vulkan", "--bind", "127.0.0.1",
        "--port", str(port), "--window-size", args.size, "--hide-welcome-screen",
    ]  # fmt: skip
    viewer = subprocess.Popen(
        cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    try:
        png = screenshot(
            f"rerun+http://127.0.0.1:{port}/proxy", args.rrd, alive=lambda: viewer.poll() is None,
            timeout_s=args.timeout,
        )  # fmt: skip
        if png is None:
            print(f"no headless viewer answered on port {port}", file=sys.stderr)
            return 1
        args.png.parent.mkdir(parents=True, exist_ok=True)
        args.png.write_bytes(png)
        print(f"wrote {args.png} ({len(png) // 1024} KB)", file=sys.stderr)
        return 0
    finally:
        viewer.terminate()
        try:
            viewer.wait(timeout=10)
        except subprocess.TimeoutExpired:
            viewer.kill()
            viewer.wait()


if __name__ == "__main__":
    sys.exit(main())
