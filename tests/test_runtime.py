"""The allocator setting: freed torch buffers are reused, not mapped and zeroed again."""

import json
import subprocess
import sys

import pytest

# Measured in a fresh interpreter, as the CLI sets it, and in the steady state: the heap first
# grows over a few rounds (freed chunks split by small allocations in between) and only then
# serves the rounds from freed memory; one CI run measured the second round and saw 45k faults,
# and a later one saw one 200 MB buffer of the last 4 rounds take new pages (51,200 faults),
# so the last 8 rounds are counted and a few such buffers allowed.
_PROBE = """
import json, resource, sys
import torch
from shapespace.runtime import keep_freed_memory
ok = keep_freed_memory() if sys.argv[1] == "on" else True
n = 200 << 20  # bytes: far above glibc's own 32 MB mmap ceiling
counts = []
for _ in range(16):  # a training step's pattern: large temporaries, small results kept between
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    x = torch.ones(n // 4)
    s = (2 * x + x).sum()
    del x
    counts.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
print(json.dumps({"ok": ok, "faults": sum(counts[-8:]), "pages": 8 * 3 * n // 4096}))
"""


def _faults(setting: str) -> dict:
    out = subprocess.run([sys.executable, "-c", _PROBE, setting], capture_output=True, text=True,
                         check=True, timeout=300)
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_a_freed_large_buffer_is_reused_without_page_faults():
    on, off = _faults("on"), _faults("off")
    assert on["ok"]
    # without the setting every round faults in all its 4 KiB pages again (3 x 51,200 a round)
    assert off["faults"] > 0.5 * off["pages"]
    assert on["faults"] < 0.15 * on["pages"]  # at most 3 of the 24 buffers on new pages
