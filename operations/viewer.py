"""A Rerun viewer for a live run (``deploy/launch_swarm.sh N --viewer``).

The launcher starts the viewer binary itself (not ``.venv/bin/rerun``, a Python wrapper whose
death would orphan the viewer), its gRPC server bound to loopback, in a session of its own:
it is the user's window, so it stays open after the run and after Ctrl-C, and the user closes
it. The observer streams to it (``--viewer-url``) while it writes the recording's file. Without
a display there is nothing to show: the launcher says so and the run goes on, file only.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

from operations.processes import free_port


def viewer_binary() -> str:
    import rerun_cli  # the rerun-sdk wheel's viewer

    return os.path.join(os.path.dirname(rerun_cli.__file__), "rerun")


def has_display(env: dict[str, str] | None = None) -> bool:
    env = os.environ if env is None else env
    return bool(env.get("DISPLAY") or env.get("WAYLAND_DISPLAY"))


def start_viewer(recording: Path, *, timeout_s: float = 15.0) -> str | None:
    """Start a viewer listening on a free loopback port; its URL for the observer, or None
    (said on stderr) when there is no display or the viewer does not come up."""
    if not has_display():
        print(
            f"--viewer: no display (neither DISPLAY nor WAYLAND_DISPLAY is set), so no viewer; "
            f"the recording goes to {recording}: open it with `rerun {recording}` on a machine "
            f"with a display, or stream to a viewer there with --viewer-url",
            file=sys.stderr,
        )
        return None
    port = free_port()
    cmd = [viewer_binary(), "--port", str(port), "--bind", "127.0.0.1", "--expect-data-soon"]
    proc = subprocess.Popen(
        cmd,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,  # the user's window: Ctrl-C on the run leaves it open
    )
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            print(
                f"--viewer: the viewer exited at once (code {proc.returncode}); "
                f"the recording goes to {recording} only",
                file=sys.stderr,
            )
            return None
        with socket.socket() as s:
            s.settimeout(0.2)
            if s.connect_ex(("127.0.0.1", port)) == 0:
                print(
                    f"--viewer: viewer (pid {proc.pid}) at 127.0.0.1:{port}; it stays open "
                    f"after the run, close its window when done",
                    file=sys.stderr,
                )
                return f"rerun+http://127.0.0.1:{port}/proxy"
        time.sleep(0.1)
    proc.terminate()
    print(
        f"--viewer: no viewer listening on 127.0.0.1:{port} after {timeout_s:.0f} s; "
        f"the recording goes to {recording} only",
        file=sys.stderr,
    )
    return None
