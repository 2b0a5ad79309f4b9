"""A text progress bar on stderr for long Monte Carlo and MEgPC runs."""

import sys
import time


class ProgressBar:
    """`[#####-----]  50%  <what>  12.3 s`, redrawn in place on stderr.

    **Arguments:**

    - `label`: the method's name, printed first.
    - `total`: the amount of work at completion (samples, or simulated time).
    - `enabled`: `False` makes every call a no-op, so callers need no branches.
    """

    width = 30

    def __init__(self, label: str, total: float, enabled: bool = True):
        self.label = label
        self.total = float(total)
        self.enabled = enabled
        self.start = time.perf_counter()

    def update(self, done: float, detail: str = "") -> None:
        if not self.enabled:
            return
        share = min(max(done / self.total, 0.0), 1.0) if self.total > 0 else 1.0
        filled = int(round(share * self.width))
        bar = "#" * filled + "-" * (self.width - filled)
        elapsed = time.perf_counter() - self.start
        print(
            f"\r{self.label} [{bar}] {share:4.0%}  {detail}  {elapsed:.1f} s",
            end="",
            file=sys.stderr,
            flush=True,
        )

    def close(self) -> None:
        if self.enabled:
            print(file=sys.stderr, flush=True)
