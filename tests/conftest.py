"""Fixtures shared by every test folder; shared functions are in tests/helpers.py."""

import pytest

import dempar
from tests.helpers import REQUIRE_PEERS, peers_required


def pytest_report_header(config):
    """Say whether a missing LAMMPS peer skips or fails the cross-checks."""
    if peers_required():
        return f"LAMMPS peer required ({REQUIRE_PEERS}=1): its absence fails the cross-checks"
    return f"LAMMPS peer optional: without it the cross-checks skip (set {REQUIRE_PEERS}=1 to require it)"


@pytest.fixture(scope="module")
def dense():
    """Polydisperse, periodic, many contacts."""
    return dempar.random_dense(700, seed=3)


@pytest.fixture(scope="module")
def dense_friction():
    """Polydisperse, periodic, frictional."""
    return dempar.random_dense(500, seed=4, friction=0.5)


@pytest.fixture(scope="module")
def dense_walled():
    """Walls on every axis, odd and even cell counts."""
    return dempar.random_dense(500, seed=5, periodic=(False, True, False), box_length=9.9)


@pytest.fixture(scope="module")
def dense_hertz():
    """The Hertz law, frictional, walls on two axes, moved off its random start."""
    s = dempar.random_dense(500, seed=6, friction=0.5, periodic=(False, True, False))
    s.contact = dempar.ContactModel(8000.0, 50.0, 0.5, law="hertz")
    s.step(20, "private", 1)
    return s
