"""Fixtures shared by several test files: the bundled systems, loaded once per session.

A :class:`~hybridsmm.systems.System` is immutable apart from its lazily built, cached true
model, so one instance can serve every test.
"""

from __future__ import annotations

import pytest

import hybridsmm as hs


@pytest.fixture(scope="session")
def cartpole():
    """The paper's cart-pole (frictionless)."""
    return hs.systems.load("cartpole")


@pytest.fixture(scope="session")
def cartpole_friction():
    """The cart-pole with joint friction (the ``"friction"`` variant)."""
    return hs.systems.load("cartpole", "friction")


@pytest.fixture(scope="session")
def furuta():
    """The paper's Furuta pendulum (frictionless)."""
    return hs.systems.load("furuta")


@pytest.fixture(scope="session")
def furuta_friction():
    """The Furuta pendulum with joint friction (the ``"friction"`` variant)."""
    return hs.systems.load("furuta", "friction")
