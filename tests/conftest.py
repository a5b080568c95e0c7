import json

import numpy as np
import pytest

import dempar


@pytest.fixture(scope="module")
def dense():
    """Polydisperse, periodic, many contacts."""
    return dempar.random_dense(700, seed=3)


@pytest.fixture(scope="module")
def dense_friction():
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


def max_rel_err(a, b):
    scale = max(np.abs(b).max(), 1e-300)
    return np.abs(a - b).max() / scale


def resealed(path, dest, change):
    """A copy of checkpoint ``path`` with ``change(meta, arrays)`` applied and the
    checksum recomputed: what a tool that rewrites checkpoints could leave."""
    from dempar.output import _digest

    arrays = {k: v for k, v in np.load(path).items()}
    meta = json.loads(arrays["meta"].tobytes())
    change(meta, arrays)
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    arrays.pop("checksum")
    arrays["checksum"] = np.frombuffer(_digest(arrays).encode(), dtype=np.uint8)
    np.savez(dest, **arrays)
    return dest
