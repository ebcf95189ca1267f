#!/usr/bin/env python3
"""Python-level split of the warm walk: the compiled batch loop vs the solve_batch wrapper.

    NUMBA_NUM_THREADS=1 PYTHONPATH=. python benchmarks/profile_model_wrapper.py

cProfile (process CPU time) of 40 warm steps of bench_model's walk (5 modules, batch 256):
``solve_many`` is the compiled kernel; the rest of ``solve_batch``'s time is the wrapper
(input checks, the start state's copies, the result's poses and arrays).
"""
import cProfile
import pstats
import time

import numpy as np

from origami_ros.model import ForwardModel

fm = ForwardModel(5)
rng = np.random.default_rng(0)
B = 256
S = rng.uniform(0.4, 2.5, (B, 15))
walk = [rng.uniform(0, 60, (B, 3))]
for _ in range(40):
    walk.append(np.clip(walk[-1] + rng.uniform(-5, 5, (B, 3)), 0, 170))
e = fm.solve_batch(walk[0], S)
e2 = fm.solve_batch(walk[1], S, start=e)


def run() -> None:
    """The 40 warm steps from ``e``."""
    x = e
    for D in walk[1:]:
        x = fm.solve_batch(D, S, start=x)


pr = cProfile.Profile(timer=time.process_time)
pr.enable()
run()
pr.disable()
pstats.Stats(pr).sort_stats('tottime').print_stats(12)
