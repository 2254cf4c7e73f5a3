"""Process-level settings that make small-tensor training fast on a CPU."""

from __future__ import annotations

import ctypes
import ctypes.util
import math
import os
import sys
import time
from typing import NamedTuple

import torch

_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc mallopt parameters
_HEAP_LIMIT = 64 << 20
# Acting on one observation at a time: a second thread only adds synchronisation (`arise evaluate`, 10
# Humanoid-v5 episodes beside a training run: 25.3 s with torch's default 2 threads, 10.9 s with one).
ACTING_THREADS = 1


def keep_tensors_on_the_heap() -> bool:
    """Serve allocations up to 64 MiB from glibc's heap instead of fresh mmap()s.

    By default glibc maps every block over 128 KiB anew, and the kernel zero-fills its pages on first
    touch: a 128x256 float activation then costs ~60 us to allocate, more than the matmul that fills
    it (measured with torch.profiler: aten::empty_strided 63 us -> 3 us). Returns False where the C
    library is not glibc.
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        return bool(libc.mallopt(_M_MMAP_THRESHOLD, _HEAP_LIMIT)) and bool(libc.mallopt(_M_TRIM_THRESHOLD, _HEAP_LIMIT))
    except (OSError, AttributeError):
        return False


# CPU flags of bfloat16 matrix units: Cooper Lake and later Xeons (AVX512-BF16), Sapphire Rapids (AMX).
_BF16_UNIT_FLAGS = frozenset({"avx512_bf16", "amx_bf16"})


def has_bf16_units(cpu_flags: set[str]) -> bool:
    """Whether a CPU with these /proc/cpuinfo flags multiplies bfloat16 matrices in hardware.

    oneDNN also accepts bf16 on plain AVX-512 (Skylake), emulating it: 3.1-4.1x slower than float32 on a
    2-core Skylake Xeon. AVX2-only CPUs fall back to a reference kernel: a [256, 256] x [256, 256] bf16
    product took 27.7 ms against float32's 0.42 ms on a 2-core AVX2 AMD EPYC (docs/results.md)."""
    return bool(cpu_flags & _BF16_UNIT_FLAGS)


def cpu_flags() -> set[str] | None:
    """This CPU's feature flags, or None where the kernel does not list them (not Linux)."""
    try:
        with open("/proc/cpuinfo") as cpuinfo:
            for line in cpuinfo:
                if line.startswith("flags"):
                    return set(line.partition(":")[2].split())
    except OSError:
        pass
    return None


def cpu_has_bf16_products() -> bool:
    """Whether bfloat16 matrix products run faster than float32 here (`precision: bf16` pays)."""
    flags = cpu_flags()
    if flags is None:  # no flags to read: trust oneDNN's own answer
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    return has_bf16_units(flags)


def ram_bytes() -> int:
    """This machine's physical memory."""
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


# Threads `threads: 0` chooses at most: the networks are small (256-400 units, batches of 64-256), and a big idle
# machine serves more by running seeds side by side (arise sweep) than by splitting one run's products further.
AUTO_MAX_THREADS = 4
_SAMPLE_S = 0.1  # how long the other processes' CPU time is watched, from /proc/stat
_REMEMBER_S = 60.0  # ... and for how long that answer stands (a test suite builds many runs a minute)
_busy_seen: tuple[float, float | None] | None = None  # (when, other processes' cores' worth of CPU time)


class ThreadChoice(NamedTuple):
    """Torch's intra-op threads for a run, and why: `torch threads: 1 (auto: ...)` for a progress bar or status."""

    threads: int
    reason: str

    def __str__(self) -> str:
        return f"torch threads: {self.threads} ({self.reason})"


def usable_cores() -> int:
    """The cores this process may run on: its CPU affinity, capped by a cgroup's CPU quota (a container's)."""
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        cores = os.cpu_count() or 1
    quota = _cgroup_cpu_quota()
    return max(1, min(cores, math.ceil(quota)) if quota else cores)


def _cgroup_cpu_quota() -> float | None:
    """cgroup v2's cpu.max (or v1's CFS quota) in cores, or None where there is no limit ('max', -1)."""
    v2 = (_read("/sys/fs/cgroup/cpu.max") or "").split()  # "max 100000", or "200000 100000" for two cores
    if len(v2) == 2 and v2[0].isdigit() and v2[1].isdigit():
        return int(v2[0]) / max(1, int(v2[1]))
    quota, period = (_read(f"/sys/fs/cgroup/cpu/cpu.cfs_{name}_us") or "" for name in ("quota", "period"))
    if quota.strip().isdigit() and period.strip().isdigit():
        return int(quota) / max(1, int(period))
    return None


def _read(path: str) -> str | None:
    try:
        with open(path) as handle:
            return handle.read()
    except OSError:
        return None


def _cpu_ticks(cpus: set[int]) -> tuple[int, int] | None:
    """(busy, total) clock ticks of these CPUs since boot, from /proc/stat (iowait counts as idle)."""
    text = _read("/proc/stat")
    if text is None:
        return None
    busy = total = 0
    for line in text.splitlines():
        name, *fields = line.split()
        if name.startswith("cpu") and name[3:].isdigit() and int(name[3:]) in cpus:
            ticks = [int(f) for f in fields[:8]]  # user nice system idle iowait irq softirq steal
            total += sum(ticks)
            busy += sum(ticks) - ticks[3] - ticks[4]
    return (busy, total) if total else None


def _own_ticks() -> int | None:
    """This process's user + system clock ticks, all its threads."""
    text = _read("/proc/self/stat")
    if text is None:
        return None
    fields = text.rpartition(")")[2].split()  # past the command name, which may hold spaces
    return int(fields[11]) + int(fields[12])  # utime, stime: fields 14 and 15 of proc(5)


def busy_elsewhere(seconds: float = _SAMPLE_S) -> float | None:
    """How many of this process's usable CPUs other processes keep busy, in cores' worth of CPU time over the next
    `seconds` (Linux: /proc/stat, less this process's own time), else the 1-minute load average; None where neither
    can be read."""
    try:
        cpus = os.sched_getaffinity(0)
    except (AttributeError, OSError):
        cpus = set(range(os.cpu_count() or 1))
    before, own_before = _cpu_ticks(cpus), _own_ticks()
    if before is None or own_before is None:
        try:
            return os.getloadavg()[0]
        except (AttributeError, OSError):
            return None
    time.sleep(seconds)
    after, own_after = _cpu_ticks(cpus), _own_ticks()
    if after is None or own_after is None or after[1] <= before[1]:
        return None
    others = (after[0] - before[0]) - (own_after - own_before)
    return max(0.0, len(cpus) * others / (after[1] - before[1]))


def torch_threads(requested: int = 0, reserved: int = 0) -> ThreadChoice:
    """The torch threads a run gets, and why. `requested` (the config's `threads`) is honoured when it is not 0; 0
    chooses one thread, or more where the machine has idle cores for them (at most AUTO_MAX_THREADS), since a second
    thread beside a busy core crawls: DDPG 400-300 on Pendulum made 70 steps/s with torch's default two threads against
    301 with one, another training on the second core. `reserved`: cores this run keeps busy itself besides its
    threads (1 for env_process's child)."""
    if requested:
        return ThreadChoice(requested, f"set by threads={requested}")
    global _busy_seen
    if _busy_seen is None or time.monotonic() - _busy_seen[0] > _REMEMBER_S:
        _busy_seen = (time.monotonic(), busy_elsewhere())
    cores, busy = usable_cores(), _busy_seen[1]
    choose = "set threads=N to choose"
    if busy is None:
        return ThreadChoice(1, f"auto: how busy this {cores}-core machine is cannot be read; {choose}")
    others = min(cores, int(busy + 0.5))  # cores' worth of other processes' work, rounded
    idle = cores - others - reserved
    threads = max(1, min(idle, AUTO_MAX_THREADS))
    child = ", one kept for the env's child process" if reserved else ""
    if cores == 1:
        why = "this machine has one core"
    elif others == 0:
        why = f"{idle} idle core{'s' if idle != 1 else ''} of {cores}{child}" + (
            f", at most {AUTO_MAX_THREADS}" if idle > AUTO_MAX_THREADS else "")
    elif others == 1:
        why = f"another process is busy on this {cores}-core machine{child}"
    else:
        why = f"other processes keep {others} of this machine's {cores} cores busy{child}"
    return ThreadChoice(threads, f"auto: {why}; {choose}")


def configure(threads: int, reserved: int = 0) -> ThreadChoice:
    """Called once per run (training, or acting from a checkpoint), before the networks work; `threads` and
    `reserved` as torch_threads takes them. Returns the threads chosen and why, for the run to say."""
    keep_tensors_on_the_heap()
    # Subnormal floats (below ~1.2e-38) are flushed to zero: a trained SAC humanoid's Adam moments hold
    # thousands of them, and each costs the CPU ~100 cycles (its update: 9.71 -> 8.84 ms, docs/results.md).
    torch.set_flush_denormal(True)
    choice = torch_threads(threads, reserved)
    torch.set_num_threads(choice.threads)
    return choice
