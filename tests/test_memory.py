"""glibc keeps freed tensor memory for reuse in a charm3r process (charm3r._memory): a large tensor
comes from the heap and its pages stay there when it is freed."""

import os
import subprocess
import sys

import pytest

from charm3r._memory import keep_freed_memory
from charm3r.errors import ConfigError

glibc = pytest.mark.skipif(not sys.platform.startswith("linux") or not os.confstr("CS_GNU_LIBC_VERSION"),
                           reason="glibc's malloc only")

# a 64 MiB tensor (above glibc's largest mmap threshold, 32 MiB), made and freed; prints whether the
# setting was made, whether the tensor lay in the heap (not a mapping of its own) and how much of
# the resident memory its freeing gave back to the kernel (MiB)
CODE = """
import torch
from charm3r._memory import keep_freed_memory

def rss_mib():
    return next(int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmRSS")) / 1024

made = keep_freed_memory()
x = torch.ones(16 * 2**20)
heap = next(l for l in open("/proc/self/maps") if l.rstrip().endswith("[heap]"))
lo, hi = (int(a, 16) for a in heap.split()[0].split("-"))
in_heap, before = lo <= x.data_ptr() < hi, rss_mib()
del x
print(made, in_heap, before - rss_mib())
"""


def _run(choice: str) -> tuple[str, str, float]:
    env = dict(os.environ, CHARM3R_MALLOC=choice)
    env.pop("GLIBC_TUNABLES", None)
    made, in_heap, freed = subprocess.run([sys.executable, "-c", CODE], env=env, check=True, capture_output=True,
                                          text=True).stdout.split()
    return made, in_heap, float(freed)


@glibc
def test_a_freed_tensor_stays_in_the_heap_for_reuse():
    made, in_heap, freed = _run("keep")
    assert (made, in_heap) == ("True", "True")
    assert freed < 8  # kept: the next tensor reuses these pages instead of faulting new ones in
    made, in_heap, freed = _run("default")  # glibc as it starts: a mapping of its own, unmapped when freed
    assert (made, in_heap) == ("False", "False")
    assert freed > 60


def test_a_bad_choice_names_the_variable(monkeypatch):
    monkeypatch.setenv("CHARM3R_MALLOC", "jemalloc")
    with pytest.raises(ConfigError, match="CHARM3R_MALLOC='jemalloc'"):
        keep_freed_memory()
