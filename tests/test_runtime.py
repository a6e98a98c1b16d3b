"""The allocator setting (freed torch buffers are reused, not mapped and zeroed again) and the
cooperative cancellation of long work (Job, checkpoint)."""

import json
import subprocess
import sys
import threading
import time

import pytest
import torch

from shapespace.deform.flow import FlowConfig, advect
from shapespace.runtime import Cancelled, Job, checkpoint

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


def test_a_cancelled_job_stops_at_its_next_checkpoint_and_counts_progress():
    """Long work stops where it checks in: a flow (advect) under a cancelled Job raises
    Cancelled at its next step; one past its time limit too; outside a job nothing happens."""
    checkpoint()  # no job: a no-op
    v = torch.rand(50, 3)
    clouds = torch.rand(1, 64, 3) + torch.linspace(0, 1, 400)[:, None, None] * 0.01
    job = Job()
    with job:
        advect(v, clouds[:20])
    assert job.progress == len(range(0, 19, FlowConfig().group))  # one checkpoint per computed flow step
    job = Job()
    threading.Timer(0.05, job.cancel).start()
    with job, pytest.raises(Cancelled) as e:
        for _ in range(10_000):
            advect(v, clouds)
            time.sleep(0.001)
    assert e.value.reason == "cancelled"
    with Job(time_limit=0.0), pytest.raises(Cancelled) as e:
        advect(v, clouds)
    assert e.value.reason == "time limit"
