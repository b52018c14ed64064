"""The graph client: a small rclpy node inside the launcher process (its own context and thread).

It publishes the reference steps, gives the launcher the graph's time (for
``--duration`` in lockstep and with steps), collects what the summary needs,
follows the loop publishers' matched-subscriber counts on /diagnostics (for
``--record``) and sets the plant's ``paused`` parameter.  It is created only when
one of these is needed, so a plain ``cartpole launch`` imports no rclpy.
"""

from __future__ import annotations

import os
import threading
import time
from typing import Callable, Mapping, Sequence

from cartpole_ros.ros import topics
from cartpole_ros.core.errors import CartpoleError
from cartpole_ros.orchestration.launch.options import ReferenceStep
from cartpole_ros.orchestration.launch.summary import summarize

HELD_MIN_S = 0.0015  # the plant is held when its state stays the same this long (> a 0.2 ms physics step)


class GraphClient:
    """A small rclpy node in the launcher process (its own context, own thread).

    * time base ``t = stamp - t0``: in lockstep the stamps are simulated time from 0
      (t0 = 0); in real time t0 is when the loop closed -- the plant holds its
      initial state until the first command, so t0 is the stamp of the last held
      sample seen on /cartpole/true_state (or, if the client joined after that, the
      stamp of the first command it saw);
    * publishes each ReferenceStep on /cartpole/reference once its time has come
      (after the controller's subscription is matched, never into the void);
    * records x and θ from /cartpole/true_state (joint_states when there is no
      simulator), u from /cartpole/voltage_cmd and the loop latency (receive time -
      stamp of the sample the command answers; real time only, in the launcher
      process, so it includes one more hop than the plant's own figure).
    """

    def __init__(self, env: Mapping[str, str], steps: Sequence[ReferenceStep] = (), log=print,
                 lockstep: bool = False, reference: float = 0.0, node_name_: str = "cartpole_launcher",
                 diagnostics: bool = False, resolve: Callable[[str], str] = lambda t: t,
                 plant_node: str = "/plant_node", reference_listener: str | None = None):
        self.env = env
        # fully qualified name of the node that must hear the steps (the controller started here);
        # None: any subscriber but this client's own
        self.reference_listener = reference_listener
        self.resolve = resolve  # contract topic name -> the name in this run's namespace
        self.plant_node = plant_node  # fully qualified name of the node whose `paused` is set
        self.diagnostics = diagnostics  # follow /diagnostics: the nodes' matched-subscriber counts
        self._writer_counts: dict[str, dict[str, int]] = {}  # node -> topic -> matched subscribers
        self._writers_wanted: dict[str, tuple[str, ...]] | None = None
        self._writers_ok = False
        self._writer_report = "no /diagnostics yet"
        self._param_request: tuple[str, str, object] | None = None
        self._param_result: tuple[bool, str] | None = None
        self.steps = sorted(steps, key=lambda s: s.at)
        self.log = log
        self.lockstep = lockstep
        self.name = node_name_
        self.error: str | None = None
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._thread: threading.Thread | None = None
        self.t0: float | None = 0.0 if lockstep else None
        self.t0_source = "simulated time" if lockstep else None
        self._held: tuple | None = None  # first true state seen and its last stamp, while unchanged
        self._held_stamp: float | None = None
        self._held_n = 0
        self.last_stamp: float | None = None
        self.clock_t: float | None = None
        self.last_cmd_stamp: float | None = None  # the newest sample a command answered (its stamp)
        self.published: list[tuple[float, float]] = []  # (t, value) actually sent
        self.reference = float(reference)
        # raw series: (stamp s, a, b)
        self.true: list[tuple[float, float, float]] = []  # x, theta
        self.meas: list[tuple[float, float, float]] = []
        self.cmd: list[tuple[float, float, float]] = []  # u, receive time - stamp
        self.counts = {"joint_states": 0, "voltage_cmd": 0, "true_state": 0, "reference": 0, "clock": 0}
        self.command_publishers = 0  # voltage_cmd publishers this client has discovered
        self._node = None
        self._ctx = None
        self._svc = None  # (node, executor) for service calls from the launcher's thread
        self._prev_state: tuple | None = None
        self._prev_state_stamp = 0.0  # stamp (s) the state last changed
        self.moving_since: float | None = None  # stamp the plant's state began to change (None: held)
        self.last_held: float | None = None  # stamp of the last sample equal to the one before (held)

    # -- lifecycle -----------------------------------------------------------
    def start(self, timeout: float = 30.0) -> None:
        self._thread = threading.Thread(target=self._main, name="graph-client", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout) and self.error is None:
            self.error = "graph client did not start"
        if self.error:
            raise CartpoleError(self.error)

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    def _main(self) -> None:
        try:
            self._spin()
        except Exception as exc:  # noqa: BLE001 - reported through self.error, the launcher stops
            self.error = f"{type(exc).__name__}: {exc}"
            self._ready.set()

    def _spin(self) -> None:
        # The client lives in the launcher's process: the nodes' domain (an init
        # argument) and discovery range (read from the environment by the RMW).
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = self.env.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        domain = self.env.get("ROS_DOMAIN_ID", "").strip()
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64

        ctx = rclpy.Context()
        rclpy.init(args=[], context=ctx, domain_id=int(domain) if domain else None,
                   signal_handler_options=SignalHandlerOptions.NO)
        node = None
        try:
            node = rclpy.create_node(self.name, context=ctx)
            self._node, self._ctx = node, ctx
            qos = topics.qos_profile()
            self._ref_pub = node.create_publisher(Float64, self.resolve(topics.REFERENCE), qos)
            self._Float64 = Float64
            # joint_states only until true_state shows up (a simulator): half the messages
            meas_sub = node.create_subscription(JointState, self.resolve(topics.JOINT_STATES), self._on_meas, qos)
            node.create_subscription(JointState, self.resolve(topics.TRUE_STATE), self._on_true, qos)
            node.create_subscription(JointState, self.resolve(topics.VOLTAGE_CMD), self._on_cmd, qos)
            node.create_subscription(Float64, self.resolve(topics.REFERENCE), self._on_ref, qos)
            if self.lockstep:
                node.create_subscription(Clock, self.resolve(topics.CLOCK), self._on_clock, qos)
            if self.diagnostics:
                from diagnostic_msgs.msg import DiagnosticArray

                node.create_subscription(DiagnosticArray, self.resolve(topics.DIAGNOSTICS), self._on_diagnostics, qos)
            param_client = None
            if self.diagnostics:  # created before the executor takes the node: it serves the response
                from rcl_interfaces.srv import SetParameters

                param_client = node.create_client(SetParameters, f"{self.plant_node}/set_parameters")
            param_future = None
            next_writer_check = 0.0
            try:  # ~3x cheaper per message than SingleThreadedExecutor; always with a timeout
                from rclpy.experimental import EventsExecutor

                executor = EventsExecutor(context=ctx)
            except ImportError:  # pragma: no cover - older rclpy
                executor = SingleThreadedExecutor(context=ctx)
            executor.add_node(node)
            self._ready.set()
            while not self._stop.is_set():
                executor.spin_once(timeout_sec=0.01 if self._writers_wanted is not None else 0.05)
                if self._writers_wanted is not None and not self._writers_ok and time.monotonic() >= next_writer_check:
                    next_writer_check = time.monotonic() + 0.05
                    self._check_writers(node)
                if self._param_request is not None and self._param_result is None:
                    if param_client is None:
                        self._param_result = (False, "no parameter client (graph client made without diagnostics)")
                    elif param_future is None and param_client.service_is_ready():
                        param_future = param_client.call_async(self._param_message())
                    if param_future is not None and param_future.done():
                        self._param_result = self._param_outcome(param_future)
                self._maybe_publish(node)
                if not self.command_publishers:
                    self.command_publishers = node.count_publishers(self.resolve(topics.VOLTAGE_CMD))
                if meas_sub is not None and self.true:
                    node.destroy_subscription(meas_sub)
                    meas_sub = None
        finally:
            self._node = None
            if self._svc is not None:
                try:
                    self._svc[1].shutdown(timeout_sec=0.5)
                    self._svc[0].destroy_node()
                except Exception:  # noqa: BLE001 - the end
                    pass
            if node is not None:
                node.destroy_node()
            ctx.try_shutdown()

    # -- graph queries and service calls (from the launcher's thread) ------------
    def publishers(self, topic: str) -> list[tuple[str, bytes]]:
        """[(node's full name, endpoint gid)] of the publishers of ``topic`` (resolved) seen now."""
        node = self._node
        if node is None:
            return []
        try:
            infos = node.get_publishers_info_by_topic(self.resolve(topic))
        except Exception:  # noqa: BLE001 - a graph query must not stop the launcher
            return []
        out = []
        for info in infos:
            ns = info.node_namespace.rstrip("/")
            out.append((f"{ns}/{info.node_name}", bytes(info.endpoint_gid)))
        return out

    def prepare_triggers(self, services) -> None:
        """Make the std_srvs/Trigger clients now (launcher's thread), long before they are needed: a
        request sent before the server has matched the client's response reader gets no answer."""
        from rclpy.executors import SingleThreadedExecutor
        from std_srvs.srv import Trigger

        if self._ctx is None:
            return
        if self._svc is None:
            import rclpy

            svc_node = rclpy.create_node(f"{self.name}_services", context=self._ctx, start_parameter_services=False)
            executor = SingleThreadedExecutor(context=self._ctx)
            executor.add_node(svc_node)
            self._svc = (svc_node, executor, {})
        svc_node, _executor, clients = self._svc
        for service in services:
            if service not in clients:
                clients[service] = svc_node.create_client(Trigger, service)

    def call_trigger(self, service: str, timeout: float = 3.0, attempt_s: float = 1.0) -> tuple[bool, str]:
        """Call a std_srvs/Trigger service (full name); (success, message or why not).  Unanswered
        requests are sent again every ``attempt_s`` (a reset twice is a reset)."""
        if self._ctx is None:
            return False, "no graph client"
        from std_srvs.srv import Trigger

        self.prepare_triggers([service])
        _svc_node, executor, clients = self._svc
        client = clients[service]
        deadline = time.monotonic() + timeout
        while not client.service_is_ready():
            if time.monotonic() > deadline:
                return False, f"{service} not available after {timeout:g} s"
            executor.spin_once(timeout_sec=0.02)
        while True:
            future = client.call_async(Trigger.Request())
            executor.spin_until_future_complete(
                future, timeout_sec=max(0.05, min(attempt_s, deadline - time.monotonic())))
            if future.done():
                break
            client.remove_pending_request(future)
            if time.monotonic() >= deadline:
                return False, f"{service}: no answer within {timeout:g} s"
        try:
            res = future.result()
        except Exception as exc:  # noqa: BLE001 - reported
            return False, f"{service}: {type(exc).__name__}: {exc}"
        return bool(res.success), res.message

    # -- recording support (executor thread) -----------------------------------
    def watch_writers(self, wanted: Mapping[str, Sequence[str]]) -> None:
        """Follow the matched-subscriber counts of these loop publishers ({node: topics})."""
        self._writers_ok = False
        self._writers_wanted = {k: tuple(v) for k, v in wanted.items()}

    def writers_matched(self) -> bool:
        """Every watched publisher reported (on /diagnostics) at least as many matched
        subscribers as this client sees subscriptions of its topic in the graph."""
        return self._writers_ok

    def writer_report(self) -> str:
        return self._writer_report

    def _on_diagnostics(self, msg) -> None:
        for status in msg.status:
            name = status.name.removeprefix("cartpole_ros: ")
            counts = {}
            for kv in status.values:
                if kv.key.startswith("subscribers "):
                    try:
                        counts[kv.key.removeprefix("subscribers ")] = int(float(kv.value))
                    except ValueError:
                        pass
            if counts:
                self._writer_counts[name] = counts

    def _check_writers(self, node) -> None:
        missing = []
        for name, topics_ in (self._writers_wanted or {}).items():
            reported = self._writer_counts.get(name)
            for topic in topics_:
                visible = node.count_subscribers(topic)
                have = None if reported is None else reported.get(topic)
                if have is None or visible == 0 or have < visible:
                    missing.append(f"{name} {topic}: {'?' if have is None else have} of {visible}")
        self._writers_ok = not missing
        self._writer_report = "; ".join(missing) if missing else "all matched"

    def set_plant_parameter(self, name: str, value) -> None:
        """Ask the plant (``plant_node`` given at construction: the client is made before the
        executor spins) to set one parameter (SetParameters service); see parameter_done()."""
        self._param_result = None
        self._param_request = (self.plant_node, name, value)

    def parameter_done(self) -> bool:
        return self._param_result is not None

    def parameter_result(self) -> tuple[bool, str]:
        return self._param_result or (False, "no answer")

    def _param_message(self):
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        _, name, value = self._param_request
        req = SetParameters.Request()
        req.parameters = [Parameter(name, value=value).to_parameter_msg()]
        return req

    @staticmethod
    def _param_outcome(future) -> tuple[bool, str]:
        try:
            res = future.result()
        except Exception as exc:  # noqa: BLE001 - reported to the launcher
            return False, f"{type(exc).__name__}: {exc}"
        if res is None or not res.results:
            return False, "empty answer"
        r = res.results[0]
        return bool(r.successful), r.reason

    # -- callbacks (executor thread) -----------------------------------------
    @staticmethod
    def _stamp(msg) -> float:
        return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec

    def _seen(self, stamp: float) -> None:
        if self.last_stamp is None or stamp > self.last_stamp:
            self.last_stamp = stamp

    def _on_meas(self, msg) -> None:
        self.counts["joint_states"] += 1
        stamp = self._stamp(msg)
        self._seen(stamp)
        if len(msg.position) >= 2:
            self.meas.append((stamp, msg.position[0], msg.position[1]))

    def _on_true(self, msg) -> None:
        self.counts["true_state"] += 1
        stamp = self._stamp(msg)
        self._seen(stamp)
        if len(msg.position) < 2:
            return
        self.true.append((stamp, msg.position[0], msg.position[1]))
        state = (*msg.position, *msg.velocity)
        if state != self._prev_state:
            if self.moving_since is None:
                self.moving_since = stamp
            self._prev_state, self._prev_state_stamp = state, stamp
        elif stamp - self._prev_state_stamp >= HELD_MIN_S:
            # Held: the same state for more than a physics step.  A plant catching up after a
            # missed deadline publishes two samples ~0.1 ms apart with equal states: no hold.
            self.moving_since = None
            self.last_held = stamp
        if self.t0 is None or self.t0_source == "first command seen":
            state = (*msg.position, *msg.velocity)
            if self._held is None:
                self._held = state
            if state == self._held:
                self._held_stamp = stamp
                self._held_n += 1
            elif self._held_n >= 2:  # it was held and has just been released
                self.t0 = self._held_stamp
                self.t0_source = "release of the held initial state"
                self._held_n = 0
            else:
                self._held_n = -1  # never seen held: keep the fallback

    def _on_cmd(self, msg) -> None:
        now = time.time()
        self.counts["voltage_cmd"] += 1
        stamp = self._stamp(msg)
        if msg.effort:
            self.cmd.append((stamp, msg.effort[0], now - stamp))
        if self.last_cmd_stamp is None or stamp > self.last_cmd_stamp:
            self.last_cmd_stamp = stamp
        if self.t0 is None:
            self.t0 = stamp
            self.t0_source = "first command seen"

    def _on_ref(self, msg) -> None:
        # Whoever publishes it (this client or another program): the controller follows it.
        self.counts["reference"] += 1
        self.reference = float(msg.data)

    def _on_clock(self, msg) -> None:
        self.counts["clock"] += 1
        self.clock_t = msg.clock.sec + 1e-9 * msg.clock.nanosec

    def now(self) -> float | None:
        """The graph's time t of the newest sample seen (None before the loop closed)."""
        if self.t0 is None or self.last_stamp is None:
            return None
        return self.last_stamp - self.t0

    def reference_heard(self, node) -> bool:
        """Every subscription the graph shows on the reference topic is matched with this client's
        publisher, the expected listener's among them (any other node's when none is named).

        The matched count alone says nothing: it includes this client's own subscription (the
        publisher matches it within the participant), so ``count == 0`` never held and a step due
        before the controller's subscription had matched was published to no one and lost
        (volatile QoS) -- seen as a cart that never moved to the step under load."""
        topic = self.resolve(topics.REFERENCE)
        own = (node.get_namespace().rstrip("/") + "/" + node.get_name())
        names = [(i.node_namespace.rstrip("/") + "/" + i.node_name) for i in node.get_subscriptions_info_by_topic(topic)]
        others = [n for n in names if n != own]
        if self.reference_listener is not None and self.reference_listener not in others:
            return False
        if not others:
            return False
        return self._ref_pub.get_subscription_count() >= len(names)

    def _maybe_publish(self, node) -> None:
        t = self.now()
        while self.steps and t is not None and t >= self.steps[0].at:
            if not self.reference_heard(node):
                return  # not heard yet: keep it until the listener is matched
            step = self.steps.pop(0)
            self._ref_pub.publish(self._Float64(data=float(step.value)))
            self.published.append((t, step.value))
            self.log(f"t = {t:.3f} s: published reference {step.value:g} m on {self.resolve(topics.REFERENCE)}")

    # -- results -------------------------------------------------------------
    def last_sample_answered(self) -> bool:
        """Lockstep: a command answers the newest sample seen on /clock (same stamp)."""
        return (self.clock_t is not None and self.last_cmd_stamp is not None
                and self.last_cmd_stamp >= self.clock_t - 1e-6)

    def sim_elapsed(self) -> float:
        """Simulated seconds (lockstep: /clock starts at 0 with the first sample)."""
        if self.clock_t is not None:
            return self.clock_t
        return self.now() or 0.0

    def summary(self) -> dict:
        """Final error, max |θ|, max |u|, loop latency median / p99 (ms), over t >= 0."""
        return summarize(self.true, self.meas, self.cmd, self.t0, self.t0_source, self.reference,
                         self.counts, self.published, self.lockstep)
