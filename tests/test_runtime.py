"""Process settings of runtime.configure, which every training and acting command calls."""

import torch

from arise.runtime import configure, has_bf16_units


def test_configure_flushes_subnormal_floats_and_sets_the_threads() -> None:
    threads = torch.get_num_threads()
    try:
        configure(1)
        assert torch.get_num_threads() == 1
        subnormal = torch.tensor([1e-39])  # below float32's smallest normal, ~1.18e-38
        assert (subnormal * 1.0).item() == 0.0  # flushed: no ~100-cycle slow path per value
        assert (torch.tensor([1e-30]) * 1.0).item() > 0  # normal numbers untouched
    finally:
        torch.set_num_threads(threads)


def test_bf16_counts_as_native_only_with_bfloat16_matrix_units() -> None:
    skylake = {"fma", "avx2", "avx512f", "avx512dq", "avx512cd", "avx512bw", "avx512vl"}  # oneDNN emulates bf16
    assert not has_bf16_units(skylake)
    assert not has_bf16_units({"fma", "avx2"})  # AMD Zen 3: a reference kernel
    assert has_bf16_units(skylake | {"avx512_vnni", "avx512_bf16"})  # Cooper Lake
    assert has_bf16_units(skylake | {"avx512_vnni", "amx_tile", "amx_bf16"})  # Sapphire Rapids
