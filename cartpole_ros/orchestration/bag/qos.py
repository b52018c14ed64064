"""QoS between rclpy and the bag's ``offered_qos_profiles`` (rosbags ``Qos``).

The rules follow what rosbag2 does:

* record: subscribe RELIABLE only if every publisher offers RELIABLE (else
  BEST_EFFORT), TRANSIENT_LOCAL only if every publisher offers it (else
  VOLATILE), so the subscription matches every publisher;
* play: publish with the reliability and durability that the recorded
  publishers offered (RELIABLE / VOLATILE when the bag lists none).

History depth is not part of QoS compatibility (and DDS does not propagate it:
offered profiles say ``history: unknown, depth: 0``), so both sides use a depth
of their own, large enough not to drop messages in bursts.
"""

from __future__ import annotations

from collections.abc import Sequence

from rclpy.duration import Duration
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)

_NS = 1_000_000_000


def _time(d: Duration) -> QosTime:
    ns = int(d.nanoseconds)
    return QosTime(ns // _NS, ns % _NS)


def _enum(cls: type, value: int, unknown: object) -> object:
    try:
        return cls(int(value))
    except ValueError:
        return unknown


def qos_to_bag(profile: QoSProfile) -> Qos:
    """An offered rclpy profile in the bag's form (enum values are the rmw values)."""
    return Qos(
        history=_enum(QosHistory, profile.history, QosHistory.UNKNOWN),  # type: ignore[arg-type]
        depth=int(profile.depth),
        reliability=_enum(QosReliability, profile.reliability, QosReliability.UNKNOWN),  # type: ignore[arg-type]
        durability=_enum(QosDurability, profile.durability, QosDurability.UNKNOWN),  # type: ignore[arg-type]
        deadline=_time(profile.deadline),
        lifespan=_time(profile.lifespan),
        liveliness=_enum(QosLiveliness, profile.liveliness, QosLiveliness.UNKNOWN),  # type: ignore[arg-type]
        liveliness_lease_duration=_time(profile.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions),
    )


def _profile(reliable: bool, transient: bool, depth: int) -> QoSProfile:
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if transient else DurabilityPolicy.VOLATILE,
        liveliness=LivelinessPolicy.AUTOMATIC,
    )


def subscription_qos(offers: Sequence[Qos], depth: int) -> QoSProfile:
    """A subscription profile compatible with every offered profile."""
    reliable = bool(offers) and all(q.reliability == QosReliability.RELIABLE for q in offers)
    transient = bool(offers) and all(
        q.durability == QosDurability.TRANSIENT_LOCAL for q in offers
    )
    return _profile(reliable, transient, depth)


def default_subscription_qos(depth: int) -> QoSProfile:
    """Before any publisher is known: the topic contract's RELIABLE / VOLATILE."""
    return _profile(True, False, depth)


def publisher_qos(offers: Sequence[Qos], depth: int) -> QoSProfile:
    """A playback profile that offers what the recorded publishers offered."""
    if not offers:
        return _profile(True, False, depth)
    reliable = all(q.reliability != QosReliability.BEST_EFFORT for q in offers)
    transient = all(q.durability == QosDurability.TRANSIENT_LOCAL for q in offers)
    return _profile(reliable, transient, depth)


def is_reliable(profile: QoSProfile) -> bool:
    return int(profile.reliability) == int(ReliabilityPolicy.RELIABLE)


def describe(profile: QoSProfile) -> str:
    """'reliable/volatile' etc. for log lines."""
    rel = "reliable" if is_reliable(profile) else "best_effort"
    dur = (
        "transient_local"
        if int(profile.durability) == int(DurabilityPolicy.TRANSIENT_LOCAL)
        else "volatile"
    )
    return f"{rel}/{dur}"
