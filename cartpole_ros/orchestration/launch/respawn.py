"""``--respawn`` in a launch: a loop node that died restarted (its warm standby told to go), the loop reset.

A mixin of :class:`~cartpole_ros.orchestration.launch.supervisor.Launcher`: the supervision
loop (:mod:`cartpole_ros.orchestration.launch.supervise`) hands it a dead node and advances it
every round; its state is the launcher's (``_respawns``, ``_respawning``, ``_standby``,
``recoveries``).  What happens, step by step, and the timeouts: :mod:`cartpole_ros.orchestration.launch.recovery`.
"""

from __future__ import annotations

import time
from typing import Sequence

from cartpole_ros.core.errors import CartpoleError
from cartpole_ros.orchestration.launch.params import node_parameter
from cartpole_ros.orchestration.launch.processes import Child, pin_threads, raise_to_fifo
from cartpole_ros.orchestration.launch.recovery import (CLOSE_TIMEOUT_S, OUTPUT_TOPIC, RESET_ORDER, SETTLE_GAP_S,
                                                        SETTLE_RESETS, SETTLE_S, UP_TIMEOUT_S, Respawn)
from cartpole_ros.ros.nodes.realtime import default_priority

RESET_CALL_TIMEOUT_S = 3.0
STANDBY_START_PRIORITY = 1  # SCHED_FIFO of a standby making its node (processes.raise_to_fifo)


class Respawning:
    """Respawn a dead loop node and bring the loop back; keep a warm standby per role."""

    def _may_respawn(self, dead: Child) -> bool:
        return (dead.role in self.options.respawn and self._stop_requested is None
                and self._respawns.get(dead.role, 0) < self.options.respawn_limit
                and self.client is not None and dead.role not in self._respawning)

    def _schedule_respawn(self, dead: Child) -> None:
        dead.stopping = True  # handled: poll() does not report it again
        n = self._respawns[dead.role] = self._respawns.get(dead.role, 0) + 1
        delay = self.options.respawn_delay
        old = {gid for _name, gid in self.client.publishers(OUTPUT_TOPIC[dead.role])}
        r = self._respawning[dead.role] = Respawn(dead.role, dead.name, time.time(), time.monotonic() + delay, old)
        self.log(f"{self.failed}; respawning it in {delay:g} s ({n} of {self.options.respawn_limit})")
        self.failed = None
        if delay <= 0:
            self._respawn_tick()  # the standby told to go first: making its node is the long part
        # The others reset now, while the new node is being made: the plant holds its initial
        # state (0 V) instead of letting the pendulum fall, and what the new node receives once it
        # is in the graph describes the held state.
        r.reset_wall = time.time()
        self._reset_loop([role for role in RESET_ORDER if role != dead.role])
        r.reset_done_wall = time.time()

    def _respawn_tick(self) -> str | None:
        """Advance the respawns in progress; a reason when one cannot be completed."""
        now = time.monotonic()
        for role, r in list(self._respawning.items()):
            if r.phase == "waiting" and now >= r.due:
                child = self._activate_standby(role) or self._spawn_node(role)
                child.generation = self._respawns[role]
                r.started, r.phase = now, "starting"
            elif r.phase == "starting":
                if r.new_publisher(self.client.publishers(OUTPUT_TOPIC[role])):
                    r.phase, r.in_graph_wall = "started", time.time()
                    child = next((c for c in reversed(self.children) if c.role == role), None)
                    if child is not None and self.options.cpus:
                        pin_threads(child.pid, self.options.cpus)  # beside the loop, as at the start
                elif now - r.started > UP_TIMEOUT_S:
                    return f"respawned {r.name} not in the graph after {UP_TIMEOUT_S:g} s"
            if r.phase == "started" and r.reset_done_wall is not None:
                r.phase = "up"  # the others were reset at the death: the new node closes the loop by itself
                moving, held = self.client.moving_since, self.client.last_held
                if role == "controller" and not (moving is not None and held is not None and moving > held):
                    # A new controller that received the falling pendulum's estimates (made and
                    # matched faster than the reset) latched a trip fault: cleared, it re-arms.
                    self._reset_loop(["controller"])
        for role, r in list(self._respawning.items()):
            if r.phase != "up":
                continue
            moving, held = self.client.moving_since, self.client.last_held
            commands = self.client.counts["voltage_cmd"]
            if commands != r.commands_seen:
                r.commands_seen, r.command_wall = commands, time.time()
            # held by the plant's reset (after the sequence began), then released by a command
            released = moving is not None and held is not None and held >= r.reset_wall and moving > held
            if released and r.released_wall is None:
                r.released_wall = moving
            if r.released_wall is not None and time.time() - r.command_wall > SETTLE_GAP_S:
                # The loop broke again before it settled (a new node's first estimates late: the
                # controller latched a stale-estimate fault): reset again, the plant holds again.
                r.released_wall, r.resets = None, r.resets + 1
                if r.resets > SETTLE_RESETS:
                    return f"the loop did not stay closed after {r.name} was respawned ({SETTLE_RESETS} resets)"
                self.log(f"no command for {SETTLE_GAP_S:g} s while the loop was settling after {r.name} came "
                         f"back: resetting it again ({r.resets} of {SETTLE_RESETS})")
                r.reset_wall = time.time()
                self._reset_loop(RESET_ORDER)
                r.reset_done_wall = time.time()
                continue
            if r.released_wall is not None and time.time() - r.released_wall >= SETTLE_S:
                took = r.released_wall - r.died_wall
                self.recoveries.append({"node": r.name, "died_wall": r.died_wall, "loop_closed_after_s": took,
                                        "in_graph_after_s": r.in_graph_wall - r.died_wall,
                                        "reset_done_after_s": r.reset_done_wall - r.died_wall})
                again = f", after {r.resets} more reset(s)" if r.resets else ""
                self.log(f"loop closed again {took:.2f} s after {r.name} died (loop reset and held after "
                         f"{r.reset_done_wall - r.died_wall:.2f} s, new {r.name} in the graph after "
                         f"{r.in_graph_wall - r.died_wall:.2f} s; the plant released by its first valid command"
                         f"{again}; commanding since for {SETTLE_S:g} s)")
                del self._respawning[role]
                if self._respawns.get(role, 0) < self.options.respawn_limit:
                    self._spawn_standby(role)  # now, not while the loop was coming back
            elif time.time() - r.reset_wall > CLOSE_TIMEOUT_S:
                return f"the loop did not close again within {CLOSE_TIMEOUT_S:g} s of the reset after {r.name}"
        return None

    def _reset_loop(self, order: Sequence[str]) -> None:
        """The reset sequence (recovery module): each loop node's ~/reset, in order."""
        done = []
        for role in order:
            if role not in self.nodes:
                continue
            fqn = self.node_fqn(role)
            if role == "plant" and self.options.plant.kind == "exec":
                names = [n for n, _gid in self.client.publishers(OUTPUT_TOPIC["plant"])]
                fqn = names[-1] if names else fqn
            t = time.monotonic()
            ok, message = self.client.call_trigger(f"{fqn}/reset", timeout=RESET_CALL_TIMEOUT_S)
            if ok:
                done.append(f"{fqn.rsplit('/', 1)[-1]} ({time.monotonic() - t:.2f} s)")
            else:
                self.log(f"reset of {fqn} failed: {message}; going on")
        self.log("loop reset: " + (", ".join(done) if done else "nothing answered"))

    def _spawn_standby(self, role: str) -> None:
        """A warm spare for ``role`` (imported, no node yet): a respawn then skips the cold start."""
        if role in self.options.commands or (role == "plant" and self.options.plant.kind == "exec"):
            return  # only our own nodes know how to stand by
        old = self._standby.get(role)
        if old is not None and not old.exited():
            return
        self._spawn(self.process_name(role), role, self.node_argv(role), True, standby=True)

    def _activate_standby(self, role: str) -> Child | None:
        """Tell the standby of ``role`` to go; it becomes the role's process."""
        child = self._standby.pop(role, None)
        if child is None or child.exited():
            return None
        if self._startup_priority(role):
            problem = raise_to_fifo(child.pid, STANDBY_START_PRIORITY)
            if problem:  # e.g. no CAP_SYS_NICE: the node starts at normal priority
                self.log(f"standby {child.name}: SCHED_FIFO {STANDBY_START_PRIORITY} for its start not "
                         f"permitted ({problem}): it starts at normal priority")
        try:
            child.proc.stdin.write(b"go\n")
            child.proc.stdin.flush()
            child.proc.stdin.close()
        except OSError:
            return None
        child.started_at = time.monotonic()
        self.children.append(child)
        self.log(f"standby {child.name} (pid {child.pid}) takes over")
        return child

    def _startup_priority(self, role: str) -> bool:
        """Whether a standby of ``role`` may start at SCHED_FIFO (raise_to_fifo): only when the node
        will put itself at real-time priority anyway (real time, rt_priority > 0)."""
        if self.lockstep:
            return False
        value = self.overrides(role).get("rt_priority", node_parameter(self.params, role, "rt_priority"))
        try:
            priority = int(value) if value is not None else default_priority(self.env)
        except (TypeError, ValueError, CartpoleError):
            return False
        return priority > STANDBY_START_PRIORITY
