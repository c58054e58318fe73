"""A run's progress: tqdm's bar on a terminal; anywhere else (a log file, CI, nohup) one line of
the same meter every LINE_INTERVAL_S of wall time, so that a many-hour run tells where it is and
when it will end without a terminal's carriage returns filling its log."""
from __future__ import annotations

import sys
import time
from typing import TextIO

from tqdm import tqdm

LINE_INTERVAL_S = 60.0


class Progress:
    def __init__(self, total: int, unit: str, desc: str, enabled: bool = True, stream: TextIO | None = None) -> None:
        self.stream = sys.stderr if stream is None else stream
        terminal = enabled and getattr(self.stream, "isatty", lambda: False)()
        self.bar = tqdm(total=total, unit=unit, desc=desc, file=self.stream, disable=not terminal, leave=False)
        self.lines = enabled and not terminal
        self.total, self.unit, self.desc, self.done = total, unit, desc, 0
        self.start = time.perf_counter()
        self.next_line = self.start + LINE_INTERVAL_S

    def update(self, n: int = 1) -> None:
        self.done += n
        self.bar.update(n)
        if self.lines and (now := time.perf_counter()) >= self.next_line:
            meter = tqdm.format_meter(self.done, self.total, now - self.start, unit=self.unit, prefix=self.desc,
                                     ascii=True)
            self.next_line = now + LINE_INTERVAL_S
            try:
                print(f"hil: {meter}", file=self.stream, flush=True)
            except (OSError, ValueError):       # a closed pipe or file: the run goes on without its lines
                self.lines = False

    def close(self) -> None:
        self.bar.close()
