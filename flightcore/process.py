"""Process-wide settings both entry points (plant, companion) apply once, from their CLI."""

from __future__ import annotations

from flightcore.errors import ConfigError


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
