"""Process-wide settings both entry points (plant, companion) apply once, from their CLI."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Callable

from flightcore.errors import ConfigError

LOG_FORMAT = "%(asctime)s %(name)s %(levelname)s %(message)s"


def attach_log_file(path: Path) -> Callable[[], None]:
    """Send this process's log (INFO and up at least) to ``path`` (plant.log, companion.log);
    returns the function that detaches and closes the file."""
    handler = logging.FileHandler(path)
    handler.setFormatter(logging.Formatter(LOG_FORMAT))
    root = logging.getLogger()
    root.addHandler(handler)
    if root.level > logging.INFO or root.level == logging.NOTSET:
        root.setLevel(logging.INFO)

    def detach() -> None:
        root.removeHandler(handler)
        handler.close()

    return detach


def add_cv_threads_argument(parser) -> None:
    """The ``--cv-threads N`` option both process CLIs take (see :func:`set_cv_threads`)."""
    parser.add_argument("--cv-threads", type=int, default=1, metavar="N",
                        help="OpenCV worker threads (default 1: in lockstep the other process has the other "
                             "core; 0 = OpenCV's default)")


def set_cv_threads(n: int | None) -> None:
    """OpenCV's worker threads for this process; None or 0 keeps OpenCV's default.

    In lockstep the other process needs the other core, so both CLIs default to 1.
    """
    if n is None or n == 0:
        return
    if n < 0:
        raise ConfigError(f"--cv-threads {n}: must be >= 0")
    import cv2

    cv2.setNumThreads(n)
