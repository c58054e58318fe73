"""A private network namespace for python-can's udp_multicast bus.

udp_multicast sends real IP multicast; on the host network that would leave the machine. So the
whole `hil run` is re-executed under `unshare -rn` (a new user + network namespace that holds only
a loopback interface), loopback is given multicast and a route for 224.0.0.0/4, and the namespace
is verified to hold nothing but `lo` before anything is sent. The FSW child inherits it.
"""
from __future__ import annotations

import ctypes
import os
import shutil
import signal
import subprocess
import sys
import threading
from collections.abc import Sequence

from icd.errors import HilError

NETNS_ENV = "HIL_PRIVATE_NETNS"   # set for the re-executed harness: "we are inside"
MULTICAST_ROUTE = "224.0.0.0/4"


class NetnsError(HilError, RuntimeError):
    """The private namespace cannot be made, or the current one is not private."""


def interfaces() -> list[str]:
    """Interface names of the current network namespace, from `ip -o link`."""
    out = subprocess.run(["ip", "-o", "link"], capture_output=True, text=True, check=True).stdout
    # lines look like "1: lo: <LOOPBACK,...> ..."; a veth shows as "5: veth0@if4: ..."
    return [line.split(":")[1].strip().split("@")[0] for line in out.splitlines() if line.strip()]


def only_loopback() -> bool:
    return interfaces() == ["lo"]


def unshare_available() -> bool:
    """True when this user may create a user + network namespace with `unshare -rn`."""
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return False
    probe = subprocess.run(["unshare", "-rn", "true"], capture_output=True)
    return probe.returncode == 0


def prepare_loopback_multicast() -> None:
    """Inside the namespace: bring lo up with multicast and route the IPv4 multicast range to it."""
    if not only_loopback():
        raise NetnsError(f"refusing to configure multicast: interfaces {interfaces()} besides lo")
    for cmd in (["ip", "link", "set", "lo", "up"],
                ["ip", "link", "set", "lo", "multicast", "on"],
                ["ip", "route", "add", MULTICAST_ROUTE, "dev", "lo"]):
        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode != 0 and "File exists" not in done.stderr:
            raise NetnsError(f"{' '.join(cmd)}: {done.stderr.strip()}")


def require_private() -> None:
    """Raise unless this process runs in a namespace we made that holds only lo."""
    if os.environ.get(NETNS_ENV) != "1":
        raise NetnsError("udp_multicast is used only inside the bench's private network namespace")
    names = interfaces()
    if names != ["lo"]:
        raise NetnsError(f"network namespace is not private: interfaces {names}")


def _terminate_with_parent() -> None:
    """In the child before exec: SIGTERM when the process outside dies, even by SIGKILL, so the run
    inside stops at its next safe point (recording finished, FSW ended) instead of running on."""
    PR_SET_PDEATHSIG = 1
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)


def reexec_in_private_netns(argv: Sequence[str]) -> int:
    """Run `python -m harness.cli ARGV` under `unshare -rn`; return its exit code."""
    return run_in_private_netns("harness.cli", argv)


def run_in_private_netns(module: str, argv: Sequence[str]) -> int:
    """Run `python -m MODULE ARGV` under `unshare -rn`; return its exit code.

    SIGINT/SIGTERM are forwarded to the child (unshare execs it, so its pid is the harness's)
    so an interrupted run still closes its recorder.
    """
    if not unshare_available():
        raise NetnsError("cannot create a private network namespace (`unshare -rn` not permitted); "
                         "configure a python-can interface instead (CAN_INTERFACE or --can-interface)")
    env = dict(os.environ, **{NETNS_ENV: "1"})
    child = subprocess.Popen(["unshare", "-rn", sys.executable, "-m", module, *argv], env=env,
                             preexec_fn=_terminate_with_parent)
    if threading.current_thread() is not threading.main_thread():
        return child.wait()              # signal handlers belong to the main thread

    def forward(signum, _frame):
        if child.poll() is None:
            child.send_signal(signum)

    previous = {sig: signal.signal(sig, forward) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        return child.wait()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
