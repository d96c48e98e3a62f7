"""Keep a reading process's memory flat: large buffers go back to the system when freed.

glibc serves an allocation from its heap when it is below the mmap threshold, and it raises
that threshold to the size of each large buffer it frees (up to 32 MiB). A loader allocates
buffers of many sizes in the megabytes (fetched shards, decoded blocks, batch tensors), so
after the first few free()s they all come from the heap, whose freed pieces are rarely
returned: a process walking through a store grew by about 1 MB per 270x480 frame read, and
filling `train sevae --cache` with 8,000 frames left 6.5 GB resident for a 2.4 GB cache.
Pinning the threshold at 4 MiB turns off that adjustment: buffers from 4 MiB up are mapped
and unmapped, and the resident size stays flat.

Called by the store readers (`StoreDataset`, the training cache) once per process; a
``MALLOC_MMAP_THRESHOLD_`` in the environment is left to rule, and other C libraries are
left alone.
"""

from __future__ import annotations

import ctypes
import os
import sys

__all__ = ["MMAP_THRESHOLD", "keep_heap_flat"]

MMAP_THRESHOLD = 4 << 20
_M_MMAP_THRESHOLD = -3  # mallopt parameter number (malloc.h)
_done: bool | None = None


def keep_heap_flat(threshold: int = MMAP_THRESHOLD) -> bool:
    """Pin glibc's mmap threshold (once per process); True where it is pinned."""
    global _done
    if _done is not None:
        return _done
    _done = False
    if sys.platform.startswith("linux") and "MALLOC_MMAP_THRESHOLD_" not in os.environ:
        try:
            _done = bool(ctypes.CDLL("libc.so.6").mallopt(_M_MMAP_THRESHOLD, threshold))
        except (OSError, AttributeError):  # not glibc
            _done = False
    return _done
