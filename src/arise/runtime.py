"""Process-level settings that make small-tensor training fast on a CPU."""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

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

    oneDNN also accepts bf16 on plain AVX-512 (Skylake), emulating it: 3.1-4.1x slower than float32 on
    this project's Skylake VM. AVX2-only CPUs fall back to a reference kernel: a [256, 256] x [256, 256]
    bf16 product took 27.7 ms against float32's 0.42 ms on its AMD EPYC VM (docs/results.md)."""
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


def configure(threads: int) -> None:
    """Called once per run (training, or acting from a checkpoint), before the networks work."""
    keep_tensors_on_the_heap()
    # Subnormal floats (below ~1.2e-38) are flushed to zero: a trained SAC humanoid's Adam moments hold
    # thousands of them, and each costs the CPU ~100 cycles (its update: 9.71 -> 8.84 ms, docs/results.md).
    torch.set_flush_denormal(True)
    if threads:
        torch.set_num_threads(threads)
