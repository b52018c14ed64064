"""CPU lists as the command line writes them: ``0``, ``0,1``, ``0-1`` (pure functions, no system calls).

The one parser of the list syntax: ``--cpu-affinity`` of ``cartpole launch`` / ``cartpole view``
(:func:`cartpole_ros.orchestration.launch.options.parse_cpu_affinity`, which adds ``auto`` and the
check against the CPUs this process may use) and of the benchmarks.
"""

from __future__ import annotations

from typing import Iterable


def parse_cpu_list(text: str | Iterable[int] | None) -> set[int] | None:
    """'0' / '0,1' / '0-1' / [0, 1] -> {0, 1}; None or '' -> None (no pinning).

    ValueError for anything else (an empty part, a reversed range, a negative CPU, an empty iterable)."""
    if text is None:
        return None
    if not isinstance(text, str):
        cpus = {int(c) for c in text}
        if not cpus:
            raise ValueError("empty CPU list")
        return cpus
    text = text.strip()
    if not text:
        return None
    cpus: set[int] = set()
    for part in text.split(","):
        part = part.strip()
        if not part:
            raise ValueError(f"bad CPU list {text!r}")
        if "-" in part:
            lo_s, hi_s = part.split("-", 1)
            lo, hi = int(lo_s), int(hi_s)
            if hi < lo:
                raise ValueError(f"bad CPU range {part!r} in {text!r}")
            cpus.update(range(lo, hi + 1))
        else:
            cpus.add(int(part))
    if any(c < 0 for c in cpus):
        raise ValueError(f"bad CPU list {text!r}")
    return cpus


def format_cpu_list(cpus: Iterable[int] | None) -> str:
    """{1, 0} -> '0,1'; None or empty -> ''."""
    return "" if not cpus else ",".join(str(c) for c in sorted(cpus))
