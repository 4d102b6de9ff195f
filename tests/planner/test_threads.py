"""controller.planner.threads: the planner's BLAS runs on one thread, and what was set before comes back."""
from __future__ import annotations

import numpy as np
from threadpoolctl import threadpool_info

from controller.planner.threads import one_blas_thread
from controller.rotation import quat_from_euler


def _blas_threads():
    return [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"]


def test_one_blas_thread_inside_and_the_setting_before_after():
    before = _blas_threads()
    assert before, "numpy's BLAS is loaded"
    with one_blas_thread():
        assert _blas_threads() == [1] * len(before)
        with one_blas_thread():                           # nested: still one
            assert _blas_threads() == [1] * len(before)
        assert _blas_threads() == [1] * len(before)
    assert _blas_threads() == before


def test_planning_leaves_the_blas_setting_as_it_found_it(rigs):
    camera_planner = rigs["camera_gimbal"][1]
    before = _blas_threads()
    t = np.linspace(0.0, 2.0, 41)
    q = quat_from_euler(np.column_stack((40 * np.sin(t), 10 * t, np.zeros_like(t))), "ZYX", degrees=True)
    traj, report = camera_planner.follow(t, q)
    assert report.max_exact_speed == 1.0                      # the lazily searched figure, read outside
    assert _blas_threads() == before
    camera_planner.move(np.zeros(3), q[-1])
    assert _blas_threads() == before
