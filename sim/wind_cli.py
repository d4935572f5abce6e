"""Export the wind disturbance (Eq. (7)-(8)) for a vehicle holding still at z_d as CSV.

``skyservo wind [--scenario F] [--set k=v] [--duration S] [--dt S] [--seed N] [--out wind.csv]``
writes one row per sample t_k = k dt with the columns of :data:`COLUMNS` (SI, inertial NED):
the ungated mean-wind and turbulence processes, the gate, the wind that blows
``wind = gate * (mean + gust)`` and the drag (7) on a vehicle at rest (velocity 0). The fully
resolved scenario (with --duration and --seed applied) goes next to it as ``<stem>.scenario.toml``.
"""

from __future__ import annotations

import argparse
import logging
import math
import time
from pathlib import Path

import numpy as np

from flightcore.config import dump_scenario, load_scenario, replace, with_seed
from flightcore.errors import ConfigError
from sim.wind import WindModel, drag_force_array

log = logging.getLogger(__name__)

COLUMNS = ("t", "gate", "mean_x", "mean_y", "mean_z", "gust_x", "gust_y", "gust_z",
           "wind_x", "wind_y", "wind_z", "drag_x", "drag_y", "drag_z")
DEFAULT_DT = 0.01
"""Default sample step [s] (100 Hz)."""
MAX_SAMPLES = 5_000_000
"""Largest export (memory: about 0.46 GB per million samples)."""
_ROWS_PER_CHUNK = 100_000


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``skyservo wind``."""
    parser.add_argument("--scenario", default="paper", help="scenario name or TOML file (default: paper)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a scenario key, e.g. wind.w20=10 (repeatable)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="seconds to export (default: the scenario's duration)")
    parser.add_argument("--dt", type=float, default=DEFAULT_DT, metavar="S",
                        help=f"sample step in seconds (default: {DEFAULT_DT})")
    parser.add_argument("--seed", type=int, default=None, metavar="N",
                        help="derive all random streams from N (default: the scenario's seeds)")
    parser.add_argument("--out", default="wind.csv", metavar="FILE", help="CSV file to write (default: wind.csv)")


def scenario_path_for(csv_path: Path) -> Path:
    """``dir/wind.csv`` -> ``dir/wind.scenario.toml``."""
    return csv_path.with_name(csv_path.stem + ".scenario.toml")


def wind_table(model: WindModel, vehicle, rho: float) -> np.ndarray:
    """(N, 14) array in :data:`COLUMNS` order; drag for a vehicle at rest (d_dot = 0)."""
    drag = drag_force_array(np.zeros_like(model.wind), model.wind, vehicle, rho)  # Eq. (7)
    return np.column_stack([model.t, model.gate, model.mean, model.gust, model.wind, drag])


def write_csv(path: Path, table: np.ndarray) -> None:
    """Write the table with a header line, %.9g per value, in chunks (one C-level format each)."""
    row_fmt = ",".join(["%.9g"] * table.shape[1]) + "\n"
    with path.open("w", newline="") as fh:
        fh.write(",".join(COLUMNS) + "\n")
        for start in range(0, len(table), _ROWS_PER_CHUNK):
            chunk = table[start:start + _ROWS_PER_CHUNK]
            fh.write((row_fmt * len(chunk)) % tuple(chunk.ravel().tolist()))


def _check_args(duration: float, dt: float) -> None:
    if not (math.isfinite(duration) and duration > 0.0):
        raise ConfigError(f"--duration {duration!r} must be a positive number of seconds")
    if duration > 1e6:
        raise ConfigError(f"--duration {duration!r} out of range, must be <= 1000000 s")
    if not (math.isfinite(dt) and dt > 0.0):
        raise ConfigError(f"--dt {dt!r} must be a positive number of seconds")
    if dt > duration:
        raise ConfigError(f"--dt {dt!r} is longer than --duration {duration!r}")
    samples = math.floor(duration / dt + 1e-9) + 1
    if samples > MAX_SAMPLES:
        raise ConfigError(f"--duration {duration!r} / --dt {dt!r} gives {samples} samples, "
                          f"more than {MAX_SAMPLES}")


def main(args: argparse.Namespace) -> int:
    """Run ``skyservo wind``; ConfigError on bad values (the dispatcher prints it, exit 2)."""
    scenario = load_scenario(args.scenario, args.set or [])
    if args.seed is not None:
        scenario = with_seed(scenario, args.seed)
    duration = scenario.duration if args.duration is None else float(args.duration)
    dt = float(args.dt)
    _check_args(duration, dt)
    scenario = replace(scenario, duration=duration)

    out = Path(args.out)
    if out.suffix.lower() != ".csv":
        raise ConfigError(f"--out {str(out)!r} must name a .csv file")
    t0 = time.perf_counter()
    model = WindModel(scenario.wind, dt, duration)
    table = wind_table(model, scenario.vehicle, scenario.wind.rho)
    t1 = time.perf_counter()
    toml_path = scenario_path_for(out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        write_csv(out, table)
        toml_path.write_text(dump_scenario(scenario))
    except OSError as exc:
        raise ConfigError(f"--out {str(out)!r}: cannot write: {exc.strerror or exc}") from None
    t2 = time.perf_counter()
    log.info("wrote %s (%d samples, dt %g s, %g s; model %.2f s, csv %.2f s) and %s",
             out, len(model), dt, duration, t1 - t0, t2 - t1, toml_path)
    return 0
