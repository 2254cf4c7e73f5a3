# ruff: noqa
"""A 300-step Pendulum run (tests.test_train.TINY, seed 6) with THREADS torch threads: PYTHONPATH=. python tiny_run_threads.py THREADS (0: torch default)."""
import sys, time, tempfile
from arise.config import validate
from arise.train import train
from tests.test_train import TINY
t = int(sys.argv[1])
d = tempfile.mkdtemp()
s = time.time(); train(validate({**TINY, "seed": 6, "threads": t}), d, "run"); print("threads", t, f"{time.time()-s:.1f} s")
