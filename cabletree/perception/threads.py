"""OpenCV's worker threads while perception runs in a control loop."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import cv2

__all__ = ["OPENCV_THREADS", "opencv_thread_count"]

OPENCV_THREADS = 1
"""OpenCV worker threads while a tree runs. A tactile frame is small: waking OpenCV's pool
for it cost more than it saved (a usb_nylon follow, P, seed 0, the mean of two
runs: 36.2 s of wall and 36.4 s of CPU time with one thread, 39.0 s and 45.1 s with the
default two); ``bench all --trials 5 --jobs 2`` went from 1212 and 1234 s to 1151 and 1146 s
on two cores. Results are the same bit for bit."""


@contextlib.contextmanager
def opencv_thread_count(threads: int | None) -> Iterator[None]:
    """OpenCV's worker thread count inside the block (``cv2.setNumThreads``), restored on
    leaving it, whatever happens inside.

    Args:
        threads: the count, >= 1; None leaves OpenCV's setting alone.

    Raises:
        ValueError: a count below 1 (OpenCV would read 0 as "no pool" and a negative count
            as its default, neither of which the caller meant).
    """
    if threads is not None and threads < 1:
        raise ValueError(f"opencv_threads must be >= 1 or None, got {threads}")
    previous = cv2.getNumThreads()
    if threads is not None:
        cv2.setNumThreads(int(threads))
    try:
        yield
    finally:
        cv2.setNumThreads(previous)
