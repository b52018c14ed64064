"""plant_node's services: ``~/reset`` and the disturbances ``~/push_cart``, ``~/kick_pendulum``.

``~/reset`` (std_srvs/Trigger) puts the rig back to ``initial_state``, forgets every sample and
command stamp, and (real time, ``hold_until_first_command``) holds the state again; ``~/push_cart``
gives the cart an impulse of ``push_cart_impulse_ns`` N*s, ``~/kick_pendulum`` adds
``kick_pendulum_rad_s`` to the pendulum rate (a rig with the ``disturbances`` capability).  In real
time they apply at once, under the node's lock, after the watchdog has caught up; in lockstep, while
a sample waits for its command, they are queued for the next advance (nodes/plant_lockstep.py).
Mixed into :class:`cartpole_ros.ros.nodes.plant_node.PlantNode`.
"""

from __future__ import annotations

import time


class PlantServices:
    """The reset and disturbance services (made by ``_setup_services``) and what they do to the rig."""

    def _setup_services(self) -> None:
        from std_srvs.srv import Trigger

        self.create_service(Trigger, "~/reset", self._srv_reset)
        self.create_service(Trigger, "~/push_cart", self._srv_push_cart)
        self.create_service(Trigger, "~/kick_pendulum", self._srv_kick_pendulum)

    def _apply_disturbance(self, kind: str, value: float, now_ns: int) -> None:
        if kind == "push":
            self.rig.push_cart(value, now_ns)
        else:
            self.rig.kick_pendulum(value, now_ns)

    def _do_reset(self) -> None:
        self.rig.reset(tuple(self.params["initial_state"]))
        self.gate.reset()  # forget every sample and command stamp
        self._at_end_stop = 0
        self._cmd_active = False
        self._ever_commanded = False
        self._last_cmd_stamp = -(1 << 62)
        if not self.lockstep and not self._hold:
            self.rig.start_clock(time.time_ns())

    def _now_or_queue(self, kind: str, value: float = 0.0) -> str:
        if self.lockstep and self._ls_awaiting:
            self._queued.append((kind, value))
            return f"at t = {self._t_ns / 1e9:.4f} s (lockstep: before the next period)"
        if self.lockstep:
            now = self._t_ns
            if kind == "reset":
                self._do_reset()
            else:
                self._apply_disturbance(kind, value, now)
            return "now"
        with self._lock:
            now = time.time_ns()
            self._catch_up(now)
            if kind == "reset":
                self._do_reset()
            else:
                self._apply_disturbance(kind, value, now)
        return "now"

    def _srv_reset(self, request, response):  # noqa: ARG002
        when = self._now_or_queue("reset")
        response.success = True
        response.message = f"plant reset to initial_state {list(self.params['initial_state'])} {when}"
        self.get_logger().info(response.message)
        return response

    def _disturb(self, response, kind: str, param: str, what: str):
        """Apply (or queue, in lockstep, for the next step) the disturbance ``kind`` of size ``params[param]``."""
        if not self.rig.capabilities.disturbances:
            response.success = False
            response.message = f"rig {self.rig.capabilities.hardware_id} takes no disturbances (a simulator does)"
            return response
        size = self.params[param]
        when = self._now_or_queue(kind, size)
        response.success = True
        response.message = what.format(size) + f" {when}"
        self.get_logger().info(response.message)
        return response

    def _srv_push_cart(self, request, response):  # noqa: ARG002
        return self._disturb(response, "push", "push_cart_impulse_ns", "cart impulse {:g} N*s applied")

    def _srv_kick_pendulum(self, request, response):  # noqa: ARG002
        return self._disturb(response, "kick", "kick_pendulum_rad_s", "pendulum kicked by {:g} rad/s")
