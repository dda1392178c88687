"""A dependency-free progress bar for host loops (stderr; redraws in place on a terminal,
prints a line every 10 % otherwise so CI logs stay short)."""

from __future__ import annotations

import sys
import time


class Progress:
    def __init__(self, total: int, desc: str = "", stream=None, enabled: bool = True, width: int = 30):
        self.total, self.desc, self.width = max(int(total), 0), desc, width
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.n = 0
        self._t0 = time.monotonic()
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._last_decile = -1

    def update(self, n: int = 1, note: str = "") -> None:
        self.n += n
        if not self.enabled:
            return
        frac = self.n / self.total if self.total else 1.0
        decile = int(frac * 10)
        if not self._tty and decile == self._last_decile and self.n < self.total:
            return
        self._last_decile = decile
        elapsed = time.monotonic() - self._t0
        rate = self.n / elapsed if elapsed > 0 else 0.0
        eta = (self.total - self.n) / rate if rate > 0 else float("inf")
        fill = int(round(frac * self.width))
        bar = "#" * fill + "." * (self.width - fill)
        line = (
            f"{self.desc} [{bar}] {self.n}/{self.total} {rate:.1f}/s "
            f"eta {eta:.0f}s{(' ' + note) if note else ''}"
        )
        if self._tty:
            self.stream.write("\r" + line + "\033[K")
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled and self._tty:
            self.stream.write("\n")
            self.stream.flush()
