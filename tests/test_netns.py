"""The private network namespace: only lo inside, multicast routed to it, refused outside."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from harness import netns
from harness.links import open_can_link

ROOT = Path(__file__).resolve().parent.parent
needs_unshare = pytest.mark.skipif(not netns.unshare_available(), reason="unshare -rn not permitted here")

INSIDE = """
import json, can
from harness import netns
netns.prepare_loopback_multicast()
netns.require_private()
import subprocess
route = subprocess.run(["ip", "route", "show", "table", "all"], capture_output=True, text=True).stdout
print(json.dumps({"interfaces": netns.interfaces(), "route": route}))
"""


def _inside(code: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, **{netns.NETNS_ENV: "1"}, PYTHONPATH=str(ROOT))
    return subprocess.run(["unshare", "-rn", sys.executable, "-c", code], env=env, capture_output=True,
                          text=True, timeout=30)


@needs_unshare
def test_namespace_holds_only_loopback_with_multicast_route():
    import json
    done = _inside(INSIDE)
    assert done.returncode == 0, done.stderr
    seen = json.loads(done.stdout)
    assert seen["interfaces"] == ["lo"]
    assert "224.0.0.0/4 dev lo" in seen["route"]


@needs_unshare
def test_udp_multicast_crosses_between_two_processes_inside():
    code = """
import subprocess, sys, can
from harness import netns
netns.prepare_loopback_multicast(); netns.require_private()
rx = subprocess.Popen([sys.executable, "-c", '''
import can
bus = can.Bus(interface="udp_multicast", channel="239.74.163.2", fd=True)
print("ready", flush=True)
m = bus.recv(10)
print(m.arbitration_id, bytes(m.data).hex(), flush=True)
bus.shutdown()
'''], stdout=subprocess.PIPE, text=True)
assert rx.stdout.readline().strip() == "ready"
tx = can.Bus(interface="udp_multicast", channel="239.74.163.2", fd=True)
import time
for _ in range(50):
    tx.send(can.Message(arbitration_id=0x123, data=bytes(range(48)), is_fd=True, is_extended_id=False))
    if rx.poll() is not None: break
    time.sleep(0.05)
print(rx.stdout.read().strip())
tx.shutdown()
"""
    done = _inside(code)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == f"{0x123} {bytes(range(48)).hex()}"


def test_host_namespace_is_not_private():
    # this machine has interfaces besides lo, or the marker is missing: both must refuse
    with pytest.raises(netns.NetnsError):
        netns.require_private()


def test_marker_alone_does_not_make_a_namespace_private(monkeypatch):
    if netns.only_loopback():
        pytest.skip("this test process already runs in a loopback-only namespace")
    monkeypatch.setenv(netns.NETNS_ENV, "1")
    with pytest.raises(netns.NetnsError, match="not private"):
        netns.require_private()


def test_udp_multicast_refused_outside_namespace(monkeypatch):
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_CONFIG", netns.NETNS_ENV):
        monkeypatch.delenv(var, raising=False)
    with pytest.raises(netns.NetnsError):
        open_can_link(fd=True, interface="udp_multicast")
