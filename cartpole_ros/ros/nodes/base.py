"""NodeMixin: what the three nodes share at run time (parameter sets, loop QoS, logging, diagnostics).

Each node publishes a ``diagnostic_msgs/DiagnosticArray`` on ``/diagnostics`` at
1 Hz (wall clock, also in lockstep) and prints a summary when it exits; its
durations are kept in :class:`cartpole_ros.core.statistics.Stat`.
"""

from __future__ import annotations

import math
import os
import time

from cartpole_ros.core.errors import CartpoleError
from cartpole_ros.ros.nodes.params import Param, check_value, declare, design_record_params, param_value, \
    realtime_params, shipped_defaults
from cartpole_ros.ros.nodes.spin import EXECUTOR_ENV, EXECUTORS, spin_nodes

DIAGNOSTICS_PERIOD_S = 1.0


# --------------------------------------------------------------------------- repeated warnings

class RepeatedWarnings:
    """Warnings that repeat, throttled and summarised (plain Python; the node logs the lines).

    Per key: the first occurrence is said at once; later ones are counted and said
    at most once per interval as ``<text> (N times in the last S s, M in all)``.  While
    a warning keeps repeating its interval doubles, from the caller's period up to
    ``max_interval_s``, so a condition that lasts the whole run costs a handful of
    lines, not one a second; after a quiet interval it starts again from the period.
    """

    def __init__(self, max_interval_s: float = 30.0):
        self.max_interval_s = float(max_interval_s)
        self._state: dict[str, list] = {}  # key -> [last line s, interval s, unsaid, total, last event s, text]

    def note(self, key: str, text: str, now: float, period_s: float = 1.0) -> str | None:
        st = self._state.get(key)
        if st is None:
            self._state[key] = [now, float(period_s), 0, 1, now, text]
            return text
        quiet = now - st[4] > st[1]  # no repeat for a whole interval: a new episode
        st[2] += 1
        st[3] += 1
        st[4] = now
        st[5] = text
        if now - st[0] < st[1]:
            return None
        line = f"{text} ({st[2]} times in the last {now - st[0]:.3g} s, {st[3]} in all)"
        st[0] = now
        st[1] = float(period_s) if quiet else min(st[1] * 2.0, max(self.max_interval_s, float(period_s)))
        st[2] = 0
        return line

    def pending(self, now: float) -> list[str]:
        """Lines for the repeats counted but not yet said (and forgets them)."""
        lines = []
        for st in self._state.values():
            if st[2]:
                lines.append(f"{st[5]} ({st[2]} times in the last {now - st[0]:.3g} s, {st[3]} in all)")
                st[0], st[2] = now, 0
        return lines


# --------------------------------------------------------------------------- base node

class NodeMixin:
    """Shared behaviour; the node classes inherit from ``(NodeMixin, rclpy.node.Node)``."""

    NODE_NAME = "cartpole"

    def setup_common(self, specs: list[Param]) -> dict:
        """Declare ``specs`` (+ executor, design record), wire the set-callbacks and diagnostics."""
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.clock import Clock, ClockType

        from cartpole_ros.ros import topics

        defaults, reason = shipped_defaults(self.NODE_NAME)
        env_exec = os.environ.get(EXECUTOR_ENV, "events").strip() or "events"
        specs = list(specs) + [
            Param("executor", "string",
                  f"executor: 'events' (rclpy.experimental.EventsExecutor) or 'single' (SingleThreadedExecutor); "
                  f"default from ${EXECUTOR_ENV}", read_only=True, default=env_exec,
                  check=lambda v: None if v in EXECUTORS else f"must be one of {', '.join(EXECUTORS)}, got {v!r}"),
        ] + realtime_params() + design_record_params(defaults)
        self._specs = {s.name: s for s in specs}
        values = declare(self, specs, defaults, reason)
        self.params = values
        problem = self.cross_check(values, set(values))
        if problem:
            raise CartpoleError(problem)
        self._warn_unknown_overrides(defaults)
        self.add_pre_set_parameters_callback(self._empty_arrays_as_declared)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._post_set_parameters)
        self._throttle: dict[str, float] = {}
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, topics.qos_profile())
        self._diag_timer = self.create_timer(DIAGNOSTICS_PERIOD_S, self._publish_diagnostics, clock=self._steady)
        self._started_mono = time.monotonic()
        self.realtime = None  # set by run() in the node's own process (nodes/realtime.py)
        self._gc_timer = self.create_timer(0.1, self._gc_tick, clock=self._steady)
        return values

    def _gc_tick(self) -> None:
        if self.realtime is not None:
            self.realtime.collect()

    # -- parameters ---------------------------------------------------------
    def cross_check(self, values: dict, changed: set) -> str | None:  # noqa: ARG002 - for subclasses
        """Rules across parameters (stability of K/L); reason or None."""
        return None

    def apply_parameters(self, changed: set) -> None:
        """Take accepted new values into use (they are already in ``self.params``)."""

    def _empty_arrays_as_declared(self, parameters):
        """An empty array of any type, for a ``double[]`` parameter, as an empty double array.

        ``ros2 param dump`` writes ``reference_schedule: []``; ``ros2 param load`` reads that back
        as an empty BOOL_ARRAY (YAML's ``[]`` has no element type), which rclpy's type check would
        refuse ("expected 'Type.DOUBLE_ARRAY' got 'Type.BOOL_ARRAY'"): the dump must round-trip.
        A non-empty array of another type is left alone, to be refused by name."""
        from rclpy.parameter import Parameter as RclParameter

        empty_types = (RclParameter.Type.BOOL_ARRAY, RclParameter.Type.INTEGER_ARRAY,
                       RclParameter.Type.STRING_ARRAY, RclParameter.Type.BYTE_ARRAY)
        out = []
        for p in parameters:
            spec = self._specs.get(p.name)
            if (spec is not None and spec.type == "double[]" and not spec.dynamic and p.type_ in empty_types
                    and len(p.value) == 0):
                p = RclParameter(p.name, RclParameter.Type.DOUBLE_ARRAY, [])
            out.append(p)
        return out

    def _on_set_parameters(self, parameters):
        from rcl_interfaces.msg import SetParametersResult

        values = dict(self.params)
        changed = set()
        for p in parameters:
            spec = self._specs.get(p.name)
            if spec is None:
                continue  # use_sim_time and friends: rclpy's business
            value = param_value(spec, p.value)
            if value is None and spec.optional:
                values[p.name] = None
                changed.add(p.name)
                continue
            reason = check_value(spec, value)
            if reason:
                return SetParametersResult(successful=False, reason=f"{p.name} {reason}")
            values[p.name] = value
            changed.add(p.name)
        if changed:
            reason = self.cross_check(values, changed)
            if reason:
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _post_set_parameters(self, parameters):
        changed = set()
        for p in parameters:
            if p.name in self._specs:
                self.params[p.name] = param_value(self._specs[p.name], p.value)
                changed.add(p.name)
        if changed:
            self.apply_parameters(changed)
            self.get_logger().info("parameters set: " + ", ".join(f"{n} = {self.params[n]}" for n in sorted(changed)))

    def lockstep_needs_sim_time(self) -> None:
        """Observer/controller: lockstep implies use_sim_time (the plant's /clock)."""
        if self.params.get("lockstep") and not self.get_parameter("use_sim_time").value:
            from rclpy.parameter import Parameter

            self.set_parameters([Parameter("use_sim_time", Parameter.Type.BOOL, True)])
            self.get_logger().info("lockstep: use_sim_time set to true (time comes from the plant's /clock)")

    def _warn_unknown_overrides(self, defaults: dict) -> None:
        from cartpole_ros.ros.internals import parameter_overrides

        overrides = parameter_overrides(self)
        known = set(self._specs) | set(defaults) | {"use_sim_time", "start_type_description_service"}
        unknown = sorted(n for n in overrides if n not in known and not n.startswith(("qos_overrides.", "rig.", "design.")))
        # Names of the shared '/**' section and of the other nodes are not typos.
        if unknown:
            others = all_node_parameter_names()
            unknown = [n for n in unknown if n not in others]
        if unknown:
            self.get_logger().warning(f"ignoring unknown parameter(s): {', '.join(unknown)}")

    def loop_publisher(self, msg_type, topic: str):
        """A publisher with the contract's QoS whose history, depth and reliability can be
        overridden the standard way: ``-p qos_overrides./cartpole/true_state.publisher.depth:=6000``
        (e.g. for a recorder that must not lose a lockstep sample when it falls behind).

        ``topic`` is one of the :mod:`~cartpole_ros.ros.topics` constants; the publisher takes its
        relative form, resolved in the node's namespace (``-r __ns:=/rig2`` ->
        /rig2/cartpole/...).  Only this node should publish it: a second publisher on the same
        resolved name (a second rig's node on this domain and namespace, a stray tool) is an
        ERROR on /diagnostics naming both nodes (:meth:`_other_publishers`)."""
        from rclpy.event_handler import PublisherEventCallbacks
        from rclpy.qos_overriding_options import QoSOverridingOptions

        from cartpole_ros.ros import topics

        # A subscriber matched or gone: /diagnostics says so now, not at the next 1 Hz status --
        # the launcher starts a recorded run once every publisher reports the recorder matched
        # (that wait was ~1 s of every recorded start).
        pub = self.create_publisher(msg_type, topics.relative(topic), topics.qos_profile(),
                                    qos_overriding_options=QoSOverridingOptions.with_default_policies(),
                                    event_callbacks=PublisherEventCallbacks(matched=self._on_loop_matched))
        self.__dict__.setdefault("_loop_pubs", []).append((pub.topic_name, pub))
        return pub

    def full_name(self, topic: str) -> str:
        """``topic`` (a topics constant) as resolved for this node (namespace, remaps)."""
        from cartpole_ros.ros import topics

        try:
            return self.resolve_topic_name(topics.relative(topic))
        except Exception:  # noqa: BLE001 - only for messages
            return topic

    def loop_subscription(self, msg_type, topic: str, callback):
        """A subscription with the contract's QoS on ``topic``'s relative form (the node's namespace)."""
        from cartpole_ros.ros import topics

        return self.create_subscription(msg_type, topics.relative(topic), callback, topics.qos_profile())

    def _other_publishers(self) -> list[tuple[str, list[str]]]:
        """[(topic, [other publishing nodes])] for the loop topics this node publishes."""
        from cartpole_ros.ros.graph_check import other_publishers

        me = (self.get_namespace(), self.get_name())
        out = []
        for topic, _pub in self.__dict__.get("_loop_pubs", []):
            try:
                others = other_publishers(self.get_publishers_info_by_topic(topic), me)
            except Exception:  # noqa: BLE001 - a graph query must never take the loop down
                continue
            if others:
                out.append((topic, others))
        return out

    # -- logging ------------------------------------------------------------
    def throttled(self, key: str, period_s: float = 1.0) -> bool:
        """True at most once per ``period_s`` (wall) for ``key``."""
        now = time.monotonic()
        last = self._throttle.get(key)
        if last is not None and now - last < period_s:
            return False
        self._throttle[key] = now
        return True

    def warn_throttled(self, key: str, text: str, period_s: float = 1.0) -> None:
        """A warning that may repeat: see :class:`RepeatedWarnings` (first at once, then counted)."""
        repeated = self.__dict__.get("_repeated")
        if repeated is None:
            repeated = self.__dict__["_repeated"] = RepeatedWarnings()
        line = repeated.note(key, text, time.monotonic(), period_s)
        if line is not None:
            self.get_logger().warning(line)

    def flush_warnings(self) -> None:
        """At the end: the repeats not yet said (one line per kind)."""
        repeated = self.__dict__.get("_repeated")
        for line in (repeated.pending(time.monotonic()) if repeated is not None else ()):
            self.get_logger().warning(line)

    def on_shutdown(self) -> None:
        """Called once the spinning has stopped, before the summary, with the context still valid:
        a rig node applies 0 V here (and says so)."""

    def unacknowledged_loop_topics(self, deadline: float) -> list[str]:
        """Wait (until ``time.monotonic()`` reaches ``deadline``) for every reliable reader -- a recorder
        above all -- to acknowledge everything this node's loop publishers sent; the topics still
        unacknowledged then.  Without it the tail a reader had not received yet (a recorder behind a
        flat-out lockstep loop, packets to repair) died with the node's writers: bags lost samples."""
        from rclpy.duration import Duration

        left = []
        for topic, pub in self.__dict__.get("_loop_pubs", []):
            remaining = max(0.0, deadline - time.monotonic())
            try:
                if not pub.wait_for_all_acked(Duration(nanoseconds=int(remaining * 1e9))):
                    left.append(topic)
            except Exception:  # noqa: BLE001 - a gone context/publisher: nothing left to deliver
                pass
        return left

    def refuse(self, kind: str, detail: str) -> None:
        """Count a refused input of ``kind`` (``self.refusals``: a :class:`cartpole_ros.core.stamps.Refusals`)
        and log it throttled: one line per kind per second with the count, never one per message."""
        line = self.refusals.refuse(kind, detail, time.monotonic())
        if line:
            self.get_logger().warning(line)

    def refusal_lines_owed(self) -> list[str]:
        refusals = self.__dict__.get("refusals")
        return refusals.flush(time.monotonic()) if refusals is not None else []

    # -- diagnostics --------------------------------------------------------
    def diagnostic_status(self) -> tuple[int, str, list[tuple[str, object]]]:
        """(level 0 OK / 1 WARN / 2 ERROR, message, [(key, value), ...]) for this window."""
        return 0, "OK", []

    def diagnostics_stamp_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _on_loop_matched(self, _info) -> None:
        if getattr(self, "_diag_pub", None) is not None:
            self._publish_diagnostics(refresh=True)

    def _publish_diagnostics(self, refresh: bool = False) -> None:
        """The node's status on /diagnostics: every second, and (``refresh``) when a loop publisher's
        subscribers change -- then the last status again with the new subscriber counts (the
        one-second windows are not cut short)."""
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

        from cartpole_ros.ros import topics

        last = self.__dict__.get("_last_status")
        if refresh and last is not None:
            level, message, values = last
        else:
            level, message, values = self.diagnostic_status()
            self._last_status = (level, message, values)
        # Matched subscribers of each loop publisher (a recorder / test can wait for its own match).
        values = list(values) + [(f"subscribers {t}", pub.get_subscription_count())
                                 for t, pub in self.__dict__.get("_loop_pubs", [])]
        if self.realtime is not None:
            values += self.realtime.diagnostics()
        values.append(("dds_transport", os.environ.get("CARTPOLE_DDS_TRANSPORT_APPLIED", "rmw default")))
        # One graph per rig: a second publisher on a topic only this node should publish.
        me = f"{self.get_namespace().rstrip('/')}/{self.get_name()}"
        for topic, others in self._other_publishers():
            line = f"second publisher on {topic}: {me} and {', '.join(others)} (one graph per rig and namespace)"
            values.append((f"other publishers {topic}", ", ".join(others)))
            if level < 2:
                level, message = 2, line
            else:
                message = f"{message}; {line}"
            if self.throttled(f"dup-pub {topic}", 10.0):
                self.get_logger().error(line)
        for line in ([] if refresh else self.refusal_lines_owed()):
            self.get_logger().warning(line)
        msg = DiagnosticArray()
        msg.header.stamp = topics.time_msg(self.diagnostics_stamp_ns())
        status = DiagnosticStatus()
        status.level = bytes([level])
        # "cartpole_ros: plant_node" in the default namespace, "cartpole_ros: rig2/plant_node" in /rig2.
        ns = self.get_namespace().strip("/")
        status.name = f"cartpole_ros: {ns + '/' if ns else ''}{self.get_name()}"
        status.message = message
        status.hardware_id = self.hardware_id()
        status.values = [KeyValue(key=k, value=_fmt(v)) for k, v in values]
        msg.status = [status]
        self._diag_pub.publish(msg)

    def hardware_id(self) -> str:
        return ""

    def summary_lines(self) -> list[str]:
        return []

    def print_summary(self) -> None:
        try:
            lines = self.summary_lines()
        except Exception as exc:  # noqa: BLE001 - a summary must never turn a clean exit into a crash
            lines = [f"(no summary: {type(exc).__name__}: {exc})"]
        for line in lines:
            print(f"{self.NODE_NAME} summary: {line}", flush=True)

    # -- spinning -----------------------------------------------------------
    def spin(self) -> None:
        spin_nodes([self])



def _fmt(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.6g}"
    return str(v)


def all_node_parameter_names() -> set[str]:
    """Every parameter one of the three nodes declares (a name of the shared '/**' section or of
    another node is not a typo), from the nodes' own declarations (nodes/<node>_params.py, which import
    no node module): no second list to keep in step (the hand-kept one had lost ``future_tolerance_s``)."""
    from cartpole_ros.ros.nodes.controller_params import controller_params
    from cartpole_ros.ros.nodes.observer_params import observer_params
    from cartpole_ros.ros.nodes.plant_params import plant_params

    specs = [*plant_params(), *observer_params(), *controller_params(), *realtime_params()]
    return {spec.name for spec in specs} | {"executor"}
