"""The allocator setting: freed torch buffers are reused, not mapped and zeroed again."""

import resource
import sys

import pytest
import torch

from shapespace.runtime import keep_freed_memory


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_a_freed_large_buffer_is_reused_without_page_faults():
    assert keep_freed_memory()
    n = 200 << 20  # bytes: far above glibc's own 32 MB mmap ceiling
    torch.ones(n // 4).sum()  # the first time the pages are new

    def faults() -> int:
        before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        torch.ones(n // 4).sum()
        return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before

    # without the setting every allocation faults in all its 4 KiB pages again (51,200 here)
    assert faults() < 0.05 * n / 4096
