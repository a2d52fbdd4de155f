"""Progress of long commands (report, stability): what is done, and about how long is left."""

from __future__ import annotations

import time


class Progress:
    """'[k/n], t s so far, about r s left' for a run of n similar tasks (the estimate: the
    mean time of those done so far, for each left)."""

    def __init__(self, n: int, what: str):
        self.n, self.what, self.done, self.t0 = n, what, 0, time.perf_counter()

    def step(self) -> str:
        self.done += 1
        elapsed = time.perf_counter() - self.t0
        left = elapsed / self.done * (self.n - self.done)
        return (
            f"[{self.done}/{self.n} {self.what}, {elapsed:.0f} s so far, about {left:.0f} s left]"
        )
