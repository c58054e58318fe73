"""The FSW under test as a child OS process: command line, link environment, orderly end."""
from __future__ import annotations

import json
import os
import shlex
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

BUILTIN_FSWS = ("build47", "build49", "ours")
EXTERNAL = "external"


def fsw_command(fsw: str, serial_url: str = "") -> list[str] | None:
    """argv for a built-in FSW name, None for "external", else a command string split by shlex.

    A custom command may name the FSW's port as {serial_url}.
    """
    if fsw == EXTERNAL:
        return None
    if fsw in BUILTIN_FSWS:
        return [sys.executable, "-m", f"fsw_under_test.{fsw}"]
    argv = shlex.split(fsw.replace("{serial_url}", shlex.quote(serial_url) if serial_url else "''"))
    if not argv:
        raise ValueError("empty FSW command")
    return argv


def fsw_environment(link_env: dict[str, str], fsw_params: dict) -> dict[str, str]:
    """The harness's environment plus the link variables and the profile's flight parameters."""
    env = dict(os.environ)
    env.update(link_env)
    env["HIL_FSW_PARAMS"] = json.dumps(fsw_params)
    # the FSW must find the bench's packages (icd) even when the harness runs from a checkout
    root = str(Path(__file__).resolve().parent.parent)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH", "")) if p)
    return env


@dataclass
class FswProcess:
    """A started FSW; ended only through its own pid (terminate, then kill after a grace period)."""
    argv: list[str]
    popen: subprocess.Popen
    stderr_path: Path
    _stderr: object = field(repr=False, default=None)
    peak_rss_kb: int | None = None      # VmHWM as last sampled (sample_resources), while it ran
    cpu_s: float | None = None          # user + system CPU as last sampled

    @classmethod
    def start(cls, argv: list[str], env: dict[str, str], stderr_path: Path) -> "FswProcess":
        stderr = open(stderr_path, "wb")
        # own session: a terminal's Ctrl-C reaches the harness only, which then stops the FSW in order
        popen = subprocess.Popen(argv, env=env, stdin=subprocess.DEVNULL, stdout=stderr,
                                 stderr=stderr, start_new_session=True)
        return cls(argv, popen, stderr_path, stderr)

    @property
    def pid(self) -> int:
        return self.popen.pid

    def poll(self) -> int | None:
        """Exit code once the process has ended, else None. The ended process is not reaped yet
        (waitid WNOWAIT): while it is a zombie its id cannot be reused, so stop() can still signal
        its process group by that id."""
        if self.popen.returncode is not None:
            return self.popen.returncode
        try:
            info = os.waitid(os.P_PID, self.pid, os.WEXITED | os.WNOHANG | os.WNOWAIT)
        except ChildProcessError:
            return self.popen.poll()
        if info is None:
            return None
        return -info.si_status if info.si_code in (os.CLD_KILLED, os.CLD_DUMPED) else info.si_status

    def sample_resources(self) -> None:
        """Read the FSW's peak RSS so far (VmHWM; wait4's ru_maxrss would count the harness's pages
        the child shared between fork and exec) and its CPU time, from /proc."""
        try:
            status = Path(f"/proc/{self.pid}/status").read_text()
            stat = Path(f"/proc/{self.pid}/stat").read_text()
        except OSError:
            return
        for line in status.splitlines():
            if line.startswith("VmHWM:"):
                self.peak_rss_kb = max(self.peak_rss_kb or 0, int(line.split()[1]))
        ticks = stat[stat.rindex(")") + 2:].split()          # fields from 3 on: utime is 14, stime 15
        self.cpu_s = (int(ticks[11]) + int(ticks[12])) / os.sysconf("SC_CLK_TCK")

    def wait(self, timeout: float) -> int | None:
        """The exit code within timeout (not reaped, as poll()), else None."""
        deadline = time.monotonic() + timeout
        while (code := self.poll()) is None and time.monotonic() < deadline:
            time.sleep(0.005)
        return code

    def stop(self, grace_s: float = 3.0) -> int:
        """Wait up to grace_s for a voluntary exit, then SIGTERM, then SIGKILL; then SIGKILL whatever
        is left of its process group (children it started: its own session made it the group's
        leader), and reap it. Returns its exit code."""
        code = self.wait(grace_s)
        for sig in (signal.SIGTERM, signal.SIGKILL):
            if code is not None:
                break
            self._signal_group(sig)
            code = self.wait(grace_s)
        self._signal_group(signal.SIGKILL)       # the leader is a zombie or alive: the id is still ours
        self.popen.wait()
        if self._stderr is not None:
            self._stderr.close()
            self._stderr = None
        return code if code is not None else self.popen.returncode

    def _signal_group(self, sig: int) -> None:
        if self.popen.returncode is not None:     # reaped elsewhere: the id may belong to another
            return
        try:
            os.killpg(self.pid, sig)
        except ProcessLookupError:
            pass

    def stderr_tail(self, max_bytes: int = 2000) -> str:
        """The end of the FSW's captured output, for crash reports."""
        try:
            data = self.stderr_path.read_bytes()
        except OSError:
            return ""
        return data[-max_bytes:].decode("utf-8", "replace")
