"""Which DDS transport the nodes use (no rclpy): UDP on loopback instead of rmw_fastrtps' LOCALHOST set-up.

Why (measured, docs/reliability.md "Stalls when participants join"): with
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` rmw_fastrtps (Jazzy) gives every
participant a shared-memory transport plus UDP, whatever an XML profile or
``FASTDDS_BUILTIN_TRANSPORTS`` says.  When a new participant joins (every ``ros2``
CLI call), Fast DDS 2.14 opens that participant's SHM port the first time it sends
to it and runs a health check on the port that can sleep ``healthy_check_timeout_ms
/ 3`` = 333 ms -- while the participant-wide send lock is held.  Every publish of
the node waits behind it: the ~340 ms stalls of issue 8.

The nodes therefore turn LOCALHOST into an explicit profile with the same reach
(``config/fastdds_loopback.xml``: UDPv4 bound to 127.0.0.1, no multicast,
127.0.0.1 as initial peer over 32 participant ids) and hand it to rmw with the range
``SYSTEM_DEFAULT`` so rmw leaves the transports alone.  Other processes (``ros2``
CLI, rviz, recorders) keep their defaults and still meet the nodes over UDP.

Nothing is changed when the user chose a transport themselves (a profiles file, a
different rmw, another discovery range) or sets ``CARTPOLE_DDS_TRANSPORT=rmw``.
"""

from __future__ import annotations

from typing import Mapping, MutableMapping

from cartpole_ros.core.errors import CartpoleError

ENV_SWITCH = "CARTPOLE_DDS_TRANSPORT"  # "loopback-udp" (default) or "rmw" (rmw_fastrtps' own set-up)
CHOICES = ("loopback-udp", "rmw")
PROFILE_FILE = "fastdds_loopback.xml"
PROFILE_VARS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")
RANGE_VAR = "ROS_AUTOMATIC_DISCOVERY_RANGE"
APPLIED_VAR = "CARTPOLE_DDS_TRANSPORT_APPLIED"  # what was decided, for the node's start line / diagnostics


class TransportError(CartpoleError):
    """The transport choice cannot be made (bad CARTPOLE_DDS_TRANSPORT, missing profile)."""


def plan(environ: Mapping[str, str], profile_path: str | None) -> tuple[dict[str, str], str]:
    """(variables to set, one-line description) for a node process about to call rclpy.init.

    ``profile_path`` is the shipped XML (None when it cannot be found: then nothing changes).
    """
    choice = environ.get(ENV_SWITCH, "").strip() or "loopback-udp"
    if choice not in CHOICES:
        raise TransportError(f"{ENV_SWITCH}={choice!r}: must be one of {', '.join(CHOICES)}")
    if choice == "rmw":
        return {}, f"rmw default transports ({ENV_SWITCH}=rmw)"
    rmw = environ.get("RMW_IMPLEMENTATION", "").strip()
    if rmw and rmw != "rmw_fastrtps_cpp":
        return {}, f"rmw default transports ({rmw})"
    for var in PROFILE_VARS:
        if environ.get(var):
            return {}, f"Fast DDS profile from ${var}"
    if environ.get(RANGE_VAR, "").strip().upper() != "LOCALHOST":
        return {}, f"rmw default transports ({RANGE_VAR}={environ.get(RANGE_VAR, '') or 'unset'})"
    if profile_path is None:
        return {}, f"rmw default transports (config/{PROFILE_FILE} not found)"
    desc = f"{LOOPBACK_DESC_START} only, no shared memory (config/{PROFILE_FILE}; {RANGE_VAR}=LOCALHOST)"
    return {"FASTRTPS_DEFAULT_PROFILES_FILE": profile_path, RANGE_VAR: "SYSTEM_DEFAULT", APPLIED_VAR: desc}, desc


LOOPBACK_DESC_START = "UDP on loopback"  # the description :func:`plan` gives the loopback profile


def loopback_applied(environ: Mapping[str, str]) -> bool:
    """This environment has the loopback profile applied (rmw sees SYSTEM_DEFAULT: the reach is LOCALHOST's)."""
    return environ.get(APPLIED_VAR, "").startswith(LOOPBACK_DESC_START)


def apply(environ: MutableMapping[str, str]) -> str:
    """Apply :func:`plan` to ``environ`` (a node's ``os.environ``, before rclpy.init); returns the description."""
    try:
        from cartpole_ros.core.paths import config_path

        profile = str(config_path(PROFILE_FILE))
    except CartpoleError:
        profile = None
    if environ.get(APPLIED_VAR):  # a child of a process that applied it (or this one, twice)
        if environ.get(RANGE_VAR, "").strip().upper() != "LOCALHOST":
            return environ[APPLIED_VAR]
        # Applied, then the range set back to LOCALHOST by whoever built this environment (a
        # child's env from os.environ plus the range): decide again, without our own profile
        # left over -- LOCALHOST beside a profile file would give rmw's SHM transport back.
        del environ[APPLIED_VAR]
        for var in PROFILE_VARS:
            if profile is not None and environ.get(var) == profile:
                del environ[var]
    changes, desc = plan(environ, profile)
    environ.update(changes)
    environ[APPLIED_VAR] = desc
    return desc
