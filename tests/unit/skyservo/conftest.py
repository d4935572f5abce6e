"""Fixtures for the log tools' tests: the synthetic-log builder module and ready-made logs."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest


def _load_logbuilder():
    name = "skyservo_test_logbuilder"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, Path(__file__).with_name("logbuilder.py"))
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module          # dataclasses need the module registered
        spec.loader.exec_module(module)
    return sys.modules[name]


@pytest.fixture(scope="session")
def lb():
    """The logbuilder module (TlogBuilder, build_scripted, EXPECTED, constants)."""
    return _load_logbuilder()


@pytest.fixture
def tlog_builder(lb):
    return lb.TlogBuilder()


@pytest.fixture(scope="session")
def _scripted_records(lb):
    b = lb.TlogBuilder()
    lb.build_scripted(b)
    return b


@pytest.fixture
def scripted_flight(lb, _scripted_records, tmp_path):
    """The scripted SITL flight written to a fresh folder (records packed once per session)."""
    b = lb.TlogBuilder()
    b.records = list(_scripted_records.records)
    return lb.Flight(b.write(tmp_path / "flight.tlog"), lb.scripted_scenario(), b, lb.EXPECTED)


@pytest.fixture
def foreign_flight(lb, tmp_path):
    return lb.foreign_flight(tmp_path)
