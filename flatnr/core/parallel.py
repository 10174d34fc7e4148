"""Independent, deterministic jobs over worker processes (proofs, code generation)."""
from __future__ import annotations

import os
from typing import Callable, Sequence

__all__ = ["process_map"]


def process_map(fn: Callable, items: Sequence, workers: int | None = None) -> list:
    """``[fn(item) for item in items]``, in order, over up to ``workers`` processes (default: one
    per core; one worker or one item runs in this process).  ``fn`` must be a module-level function."""
    workers = min(len(items), workers or os.cpu_count() or 1)
    if workers <= 1:
        return [fn(item) for item in items]
    from concurrent.futures import ProcessPoolExecutor
    with ProcessPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(fn, items))
