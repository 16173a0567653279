"""Loopback emulators of the station's hardware, each run in a process of its own.

ur_rtde, dynamixel_sdk and the camera libraries block while they hold the GIL, so an
emulator never shares a process with the client under test: the launchers here start
`python <emulator>.py ...` as a subprocess and talk to it over its stdin/stdout (one
JSON command a line). Every emulator binds 127.0.0.x only, uses bounded socket
timeouts and exits by itself when its stdin closes (the test died) or it sat idle.
"""

import itertools as _itertools
import os as _os

# One counter for the whole pytest process: every emulator gets an address no other
# emulator of this run has used (a port in TIME_WAIT on one cannot refuse the next),
# offset per run so that two runs on one machine start apart. Under pytest-xdist each
# worker takes its own residue of the addresses (worker k of n: k, k + n, ...), from an
# offset all workers of the run share, so no two workers ever hand out one address.
_worker = int(_os.environ.get("PYTEST_XDIST_WORKER", "gw0").removeprefix("gw") or 0)
_workers = max(1, int(_os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")))
_run = _os.environ.get("PYTEST_XDIST_TESTRUNUID")
_slots = 230 // _workers
_hosts = _itertools.count((int(_run[:8], 16) if _run else _os.getpid()) % 100)


def fresh_host() -> str:
    """A loopback address 127.0.0.20-249 not used before in this process (until it wraps)
    nor by another xdist worker of this run."""
    return f"127.0.0.{20 + (next(_hosts) % _slots) * _workers + _worker}"
