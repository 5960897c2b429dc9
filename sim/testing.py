"""Start the simulator as a subprocess for tests and user harnesses (no pytest dependency here).

Usage::

    from sim.testing import SimProcess

    with SimProcess(["--profile", "falcon", "--speedup", "5"]) as sim:
        conn = mavutil.mavlink_connection(f"udpout:{sim.host}:{sim.port}", source_system=255)
        ...

The process binds ``127.0.0.1:0`` (unless ``--listen`` is given), prints ``READY udp:127.0.0.1:<port>``; the
handle reads that line (bounded in time), and :meth:`SimProcess.stop` ends the process by its PID (SIGTERM,
then SIGKILL after a grace period).
"""

from __future__ import annotations

import os
import selectors
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType

_ROOT = Path(__file__).resolve().parents[1]


class SimStartError(RuntimeError):
    """The simulator exited or did not print READY in time."""


class SimProcess:
    """A running ``python -m sim`` subprocess.

    Parameters
    ----------
    args : sequence of str
        Extra CLI arguments (see ``selfosc-sim --help``). ``--listen 127.0.0.1:0`` is added unless given.
    ready_timeout_s : float
        How long to wait for the READY line.
    """

    def __init__(self, args: Sequence[str] = (), ready_timeout_s: float = 15.0) -> None:
        self.args = list(args)
        if "--listen" not in self.args:
            self.args += ["--listen", "127.0.0.1:0"]
        self.ready_timeout_s = ready_timeout_s
        self.proc: subprocess.Popen[bytes] | None = None
        self.host = ""
        self.port = 0
        self.stderr_path: Path | None = None

    @property
    def address(self) -> str:
        """``host:port`` the simulator listens on."""
        return f"{self.host}:{self.port}"

    @property
    def pid(self) -> int:
        assert self.proc is not None
        return self.proc.pid

    def start(self) -> SimProcess:
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(_ROOT), env.get("PYTHONPATH", "")) if p)
        env["PYTHONUNBUFFERED"] = "1"
        fd, err_name = tempfile.mkstemp(prefix="selfosc-sim-", suffix=".log")
        self.stderr_path = Path(err_name)
        with os.fdopen(fd, "wb") as err:
            # -P: the working directory is not put on the path, so a folder named sim/ where the tests run
            # cannot stand in for this package; PYTHONPATH above points at the one this module belongs to
            # (the checkout, or site-packages for a non-editable install).
            self.proc = subprocess.Popen([sys.executable, "-P", "-m", "sim", *self.args], stdout=subprocess.PIPE,
                                         stderr=err, stdin=subprocess.DEVNULL, env=env)
        assert self.proc.stdout is not None
        sel = selectors.DefaultSelector()
        sel.register(self.proc.stdout, selectors.EVENT_READ)
        deadline = time.monotonic() + self.ready_timeout_s
        line = b""
        try:
            while not line.endswith(b"\n"):
                remaining = deadline - time.monotonic()
                if remaining <= 0 or not sel.select(remaining):
                    raise SimStartError(f"no READY line within {self.ready_timeout_s} s; {self._stderr()}")
                chunk = os.read(self.proc.stdout.fileno(), 1)
                if not chunk:
                    raise SimStartError(f"simulator exited ({self.proc.poll()}): {self._stderr()}")
                line += chunk
        except BaseException:
            self.stop()
            raise
        finally:
            sel.close()
        text = line.decode().strip()
        if not text.startswith("READY udp:"):
            self.stop()
            raise SimStartError(f"unexpected first line {text!r}")
        self.host, _, port = text.removeprefix("READY udp:").rpartition(":")
        self.port = int(port)
        return self

    def _stderr(self) -> str:
        if self.stderr_path is None:
            return ""
        try:
            return self.stderr_path.read_text(errors="replace")[-2000:]
        except OSError:
            return ""

    def stderr_text(self) -> str:
        """What the simulator logged so far (last 2000 characters)."""
        return self._stderr()

    def stop(self, grace_s: float = 5.0) -> int | None:
        """SIGTERM by PID, wait, SIGKILL if needed; returns the exit code."""
        proc = self.proc
        if proc is None:
            return None
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGTERM)
            try:
                proc.wait(grace_s)
            except subprocess.TimeoutExpired:
                os.kill(proc.pid, signal.SIGKILL)
                proc.wait(grace_s)
        if proc.stdout is not None:
            proc.stdout.close()
        return proc.returncode

    def __enter__(self) -> SimProcess:
        return self.start()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()
        if self.stderr_path is not None:
            self.stderr_path.unlink(missing_ok=True)
