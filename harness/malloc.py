"""Keep freed memory mapped, so each update's temporaries do not page-fault.

PyTorch's CPU allocator passes every tensor to malloc, and glibc hands large freed blocks back
to the kernel. A 5-seed SAC update allocates dozens of activations of 1-3 MB, so without this
each one lands on fresh pages: about 1,400 minor page faults per update, measured here. With
glibc's mmap and trim thresholds raised, freed blocks stay in the heap and are reused.
"""

import ctypes
import ctypes.util

M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # glibc's <malloc.h>


def keep_freed_memory() -> bool:
    """Raise glibc's thresholds; False where the C library has no `mallopt` (macOS, musl)."""
    try:
        mallopt = ctypes.CDLL(ctypes.util.find_library("c")).mallopt
    except (OSError, AttributeError, TypeError):
        return False
    # Blocks under 32 MiB (glibc's ceiling) come from the heap; up to 256 MiB of free heap is kept.
    return mallopt(M_MMAP_THRESHOLD, 32 << 20) == 1 and mallopt(M_TRIM_THRESHOLD, 256 << 20) == 1
