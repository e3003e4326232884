"""A small three-mass study run through every stage, shared by the pipeline and API tests
(one run per test session: the ``small_run`` fixture of conftest.py)."""

from __future__ import annotations

SMALL = """
[study]
name = "pipe_small"
[plant]
kind = "three_mass"
[frf]
n_points = 400
[design]
fbw_hz = 3.5
orders = [2, 4]
[synthesis]
dk_max_iter = 2
d_order = 2
[cosim]
duration_s = 0.3
move_time_s = 0.1
[hil]
duration_s = 0.05
"""
