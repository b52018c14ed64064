"""Numbers from the command line: "a,b,c" into a tuple of floats, with a one-line error naming the option.

Its own module (no python-control, no numpy) so that light commands such as ``cartpole device-emulator``
start in a fraction of a second instead of importing the design stack (~18 s on a loaded machine).
"""

from __future__ import annotations

import math

from cartpole_ros.core.errors import CartpoleError


def parse_floats(text: str, count: int | None, what: str) -> tuple[float, ...]:
    """Parse ``"a,b,c"``; raise CartpoleError naming ``what`` if malformed."""
    try:
        values = tuple(float(v) for v in str(text).split(","))
    except ValueError:
        raise CartpoleError(f"{what}: expected comma-separated numbers, got {text!r}") from None
    if count is not None and len(values) != count:
        raise CartpoleError(f"{what}: expected {count} numbers, got {len(values)} ({text!r})")
    if not all(math.isfinite(v) for v in values):
        raise CartpoleError(f"{what}: values must be finite, got {text!r}")
    return values
