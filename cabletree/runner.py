"""The runner, under its older import path.

The runner lives in :mod:`cabletree.trees.runner`; this module keeps the old import path.
"""

from cabletree.trees.runner import OPENCV_THREADS, RunResult, opencv_thread_count, run_tree

__all__ = ["OPENCV_THREADS", "RunResult", "opencv_thread_count", "run_tree"]
