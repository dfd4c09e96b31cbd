"""Fixtures shared by the test modules."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from pmoloc.plants.emulator import Emulator
from pmoloc.plants.sim import ACTUATORS


@pytest.fixture
def emulator() -> Iterator:
    """Factory: ``emulator(cls=Emulator, **options) -> (emulator, port)``: an emulated rig of
    actuator A on a fresh pseudo-terminal; every one started is stopped after the test."""
    started: list[Emulator] = []

    def start(cls: type[Emulator] = Emulator, **kwargs) -> tuple[Emulator, str]:
        emu = cls(ACTUATORS["A"], **kwargs)
        started.append(emu)
        return emu, emu.start()

    yield start
    for emu in started:
        emu.stop()
