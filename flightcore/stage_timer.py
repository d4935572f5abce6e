"""Cheap per-stage wall-time sums for the end-to-end benchmark (``--stage-stats FILE``).

A :class:`StageTimer` is a running stopwatch: ``lap(name)`` adds the time since the previous
lap to ``name``. The disabled timer (:data:`OFF`) does nothing, so a normal run pays one no-op
method call per lap. Wall time only measures the loop; it never feeds back into it.
"""

from __future__ import annotations

import json
import time
from pathlib import Path


class StageTimer:
    """Sums of time.perf_counter intervals per stage name [s], plus a frame counter."""

    enabled = True

    def __init__(self) -> None:
        self.stages_s: dict[str, float] = {}
        self.frames = 0
        self._t = time.perf_counter()
        self._t0 = self._t

    def lap(self, name: str) -> None:
        """Charge the time since the previous lap (or :meth:`start`) to ``name``."""
        now = time.perf_counter()
        self.stages_s[name] = self.stages_s.get(name, 0.0) + (now - self._t)
        self._t = now

    def start(self) -> None:
        """Restart the stopwatch without charging anything (e.g. after a hold at t = 0)."""
        self._t = self._t0 = time.perf_counter()
        self.stages_s.clear()
        self.frames = 0

    def frame(self) -> None:
        self.frames += 1

    def as_dict(self, **extra: float) -> dict:
        return {"frames": self.frames, "loop_s": time.perf_counter() - self._t0,
                "stages_s": dict(self.stages_s), **extra}

    def write(self, path: str | Path, **extra: float) -> None:
        Path(path).write_text(json.dumps(self.as_dict(**extra), indent=1) + "\n")


class _Off:
    """The disabled timer: every method is a no-op."""

    enabled = False
    frames = 0

    def lap(self, name: str) -> None:
        pass

    def start(self) -> None:
        pass

    def frame(self) -> None:
        pass


OFF = _Off()
