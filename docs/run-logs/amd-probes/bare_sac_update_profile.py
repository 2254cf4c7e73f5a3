# ruff: noqa
"""Bare SAC update on the PyBullet humanoid preset (fp32, one thread): its time and torch.profiler table. PYTHONPATH=. python bare_sac_update_profile.py"""
import time, torch
from pathlib import Path
from tempfile import TemporaryDirectory
from arise.config import load
from arise.train import Trainer
from arise.runtime import configure
cfg = load("sac/humanoid", ["device=cpu","plot=none","threads=1","steps=1000","epochs=1","warm_up=1000","eval_interval=0","eval_episodes=1","buffer_size=100000","precision=fp32"])
configure(1)
with TemporaryDirectory() as d:
    tr = Trainer(cfg, Path(d)/"b"); tr.run()
agent, mem = tr.agent, tr.memory
for _ in range(30): agent.update(mem.samples(256))
t=time.perf_counter()
for _ in range(200): agent.update(mem.samples(256))
print("update ms", (time.perf_counter()-t)/200*1e3)
from torch.profiler import profile, ProfilerActivity
with profile(activities=[ProfilerActivity.CPU]) as p:
    for _ in range(50): agent.update(mem.samples(256))
print(p.key_averages().table(sort_by="self_cpu_time_total", row_limit=25))
