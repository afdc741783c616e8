"""Per-stage wall-clock timings, as RegistrationResult.timings holds them."""

from __future__ import annotations

import time


class StageTimer:
    """``lap(stage)`` records the seconds since the previous lap (or the start) under ``stage``.

    ``timings`` is the dict of {stage: seconds}, in the order the stages ran.
    """

    def __init__(self):
        self.timings: dict[str, float] = {}
        self._clock = time.perf_counter()

    def lap(self, stage: str) -> None:
        now = time.perf_counter()
        self.timings[stage] = now - self._clock
        self._clock = now

    def skip(self) -> None:
        """Start the next lap now: the time since the previous lap is counted in no stage."""
        self._clock = time.perf_counter()
