"""A local fleet's children stop with the process that holds it, also when it is simply killed."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

from support.waiting import wait_for

HOLDER = textwrap.dedent(
    """
    import signal, sys
    from pathlib import Path
    from fleet.supervisor import LocalFleet

    run, endpoint = Path(sys.argv[1]), sys.argv[2]
    with LocalFleet(run / "run", endpoint) as fleet:
        fleet.start_coordinator(run / "store")
        print(fleet.children["coordinator"].pid, flush=True)
        signal.pause()  # until the test's SIGTERM
    """
)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A child that exited but was not yet reaped by its (dead) parent is a zombie: not running.
    state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    return state != "Z"


def test_sigterm_to_the_holder_stops_the_fleets_children(tmp_path: Path, endpoint: str) -> None:
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(tmp_path), endpoint], stdout=subprocess.PIPE, text=True
    )
    coordinator = 0
    try:
        coordinator = int(holder.stdout.readline())
        assert _alive(coordinator)
        holder.send_signal(signal.SIGTERM)
        assert holder.wait(timeout=60) == 128 + signal.SIGTERM
        wait_for(lambda: not _alive(coordinator), 10, "the coordinator to stop with its holder")
    finally:
        if coordinator and _alive(coordinator):
            os.kill(coordinator, signal.SIGKILL)
        holder.kill()
        holder.wait()
        holder.stdout.close()
