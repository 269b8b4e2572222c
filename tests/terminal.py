"""Running a command on a pseudo-terminal, as a user at a shell does: progress bars draw only there."""

from __future__ import annotations

import fcntl
import os
import pty
import re
import select
import struct
import subprocess
import termios
import time


class OnTerminal:
    """``argv`` started with stdin, stdout and stderr on a new pseudo-terminal; ``wait_for`` reads its output."""

    def __init__(self, argv: list[str], **kw):
        self.master, slave = pty.openpty()
        fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 120, 0, 0))   # a 120 x 24 window
        self.proc = subprocess.Popen(argv, stdin=slave, stdout=slave, stderr=slave, close_fds=True, **kw)
        os.close(slave)
        self.text = ""

    def _read(self, timeout: float) -> bool:
        r, _, _ = select.select([self.master], [], [], timeout)
        if not r:
            return False
        try:
            data = os.read(self.master, 65536)
        except OSError:          # the child closed the terminal
            return False
        self.text += data.decode(errors="replace")
        return bool(data)

    def wait_for(self, pattern: str, timeout: float = 60.0) -> bool:
        """Read until ``pattern`` (a regex) appears in the output; False on timeout or exit."""
        t0 = time.monotonic()
        while not re.search(pattern, self.text):
            if time.monotonic() - t0 > timeout:
                return False
            if not self._read(0.1) and self.proc.poll() is not None:
                return bool(re.search(pattern, self.text))
        return True

    def finish(self, timeout: float = 60.0) -> int:
        """Wait for the exit, reading what is left; returns the exit status."""
        t0 = time.monotonic()
        while self.proc.poll() is None and time.monotonic() - t0 < timeout:
            self._read(0.1)
        while self._read(0.05):
            pass
        os.close(self.master)
        return self.proc.wait(timeout=1)
