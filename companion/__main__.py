"""``python -m companion``: the same as ``skyservo companion``."""

from __future__ import annotations

import sys

from flightcore import mavlink_env

mavlink_env.configure()

from skyservo.cli import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main(["companion", *sys.argv[1:]]))
