"""bfloat16 against float32 matrix products on this CPU, one thread: why training refuses `precision: bf16`
where the CPU has no bfloat16 matrix units (`arise.runtime.cpu_has_bf16_products()` is False: AVX2-only CPUs,
where torch falls back to a reference kernel, and plain AVX-512, where oneDNN emulates bf16).

    python benchmarks/bf16_products.py
"""

from __future__ import annotations

import time

import torch

from arise.runtime import cpu_has_bf16_products

# [m, k] x [k, n]: a Pendulum-preset hidden layer, a SAC humanoid hidden layer, a fused twin-critic first layer
SHAPES = {"64-wide": (256, 64, 64), "256-wide": (256, 256, 256), "twin first layer": (256, 61, 512)}


def product_us(m: int, k: int, n: int, dtype: torch.dtype, repeats: int = 50) -> float:
    a, b = torch.randn(m, k, dtype=dtype), torch.randn(k, n, dtype=dtype)
    for _ in range(5):
        a @ b
    start = time.perf_counter()
    for _ in range(repeats):
        a @ b
    return (time.perf_counter() - start) / repeats * 1e6


def main() -> None:
    torch.set_num_threads(1)
    print(f"CPU capability {torch.backends.cpu.get_cpu_capability()}, native bf16 products: {cpu_has_bf16_products()}")
    print(f"{'product':18} {'shape':>20} {'fp32 us':>9} {'bf16 us':>9} {'bf16/fp32':>9}")
    for name, (m, k, n) in SHAPES.items():
        fp32, bf16 = product_us(m, k, n, torch.float32), product_us(m, k, n, torch.bfloat16)
        print(f"{name:18} {f'[{m},{k}]x[{k},{n}]':>20} {fp32:9.0f} {bf16:9.0f} {bf16 / fp32:8.1f}x")


if __name__ == "__main__":
    main()
