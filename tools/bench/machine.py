"""What every benchmark prints beside its numbers: the machine, and (for per-core claims) the
core it was pinned to. Imported by the scripts beside it (run as ``python tools/bench/X.py``,
so this folder is on sys.path)."""

from __future__ import annotations

import json
import os
import platform
from pathlib import Path

__all__ = ["describe_machine", "emit", "pin_one_core"]


def _cpu_model() -> str:
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return model


def describe_machine(*extra: str) -> str:
    """CPU model, cores, Python, ``extra`` (library versions), OS and the 1-minute load: a
    figure is only comparable to one measured on the same machine under similar load."""
    parts = [_cpu_model(), f"{os.cpu_count()} cores", f"Python {platform.python_version()}",
             *extra, f"{platform.system()} {platform.release()}"]
    if hasattr(os, "getloadavg"):
        parts.append(f"load {os.getloadavg()[0]:.1f}")
    return ", ".join(parts)


def pin_one_core() -> str:
    """Run on one core, as the claim is per core; returns which (or why not)."""
    if not hasattr(os, "sched_setaffinity"):
        return "not pinned (no sched_setaffinity)"
    core = min(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {core})
    return f"pinned to core {core}"


def emit(text: str, result: dict, out: Path | None, as_json: bool) -> int:
    """Print a bench's table; also write its result as JSON to ``out``, and print it as the
    last line with ``as_json`` (what the tests and other scripts read). Returns 0."""
    print(text)
    if out:
        out.write_text(json.dumps(result, indent=2) + "\n")
    if as_json:
        print(json.dumps(result))
    return 0
