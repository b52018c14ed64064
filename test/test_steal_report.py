"""The conftest's VM-steal figure: read from the 8th number of each per-CPU line of /proc/stat."""

from __future__ import annotations

from conftest import steal_ms

# A /proc/stat of this VM (2 CPUs); steal: cpu0 1747, cpu1 1716 ticks; the "cpu " total line is not counted twice.
PROC_STAT = """cpu  1639788 15817 101511 577116 1383 0 13117 3463 0 0
cpu0 813694 364 57359 294558 150 0 9771 1747 0 0
cpu1 826094 15453 44152 282558 1233 0 3346 1716 0 0
intr 123 0
"""


def test_steal_is_summed_over_the_cpus_in_ms():
    assert steal_ms(PROC_STAT, 100) == (1747 + 1716) * 10.0


def test_steal_at_another_tick_rate():
    assert steal_ms(PROC_STAT, 250) == (1747 + 1716) * 4.0
