"""The Dynamixel bus emulator (:mod:`cabletree.hil.dynamixel`) for the tests, a polling helper,
and the SDK settings that give an in-process emulator time to answer."""

from __future__ import annotations

import contextlib
import sys
import time
from collections.abc import Iterator

from cabletree.hil.dynamixel import *  # noqa: F403
from cabletree.hil.dynamixel import __all__ as _emulator_names

__all__ = [*_emulator_names, "patient_sdk", "wait_until"]


def wait_until(predicate, timeout_s: float = 2.0) -> bool:
    """Poll ``predicate`` until true or ``timeout_s`` passed (for tests)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.01)
    return bool(predicate())


@contextlib.contextmanager
def patient_sdk(monkeypatch) -> Iterator[None]:
    """Inside the block, allow an emulator thread ~50 ms to answer (the SDK assumes a 16 ms USB
    latency timer; a Python emulator sharing a busy machine can be descheduled longer than
    that), and hand the GIL over quickly between the SDK's polling loop and the emulator."""
    import dynamixel_sdk.port_handler as ph

    monkeypatch.setattr(ph, "LATENCY_TIMER", 25)
    old = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)
    try:
        yield
    finally:
        sys.setswitchinterval(old)
