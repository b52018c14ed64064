"""The start order of a launch: extras, the recorder, the graph client, then the nodes in one of four orders.

A mixin of :class:`~cartpole_ros.orchestration.launch.supervisor.Launcher` (its methods use the
launcher's state: ``options``, ``env``, ``children``, ``client``, ``logs``...).  The orders:

* ``--record`` with a driver that cannot be held (``exec:PATH``): the driver, then (once the
  recorder listens) the controller, then the observer once the controller's ``voltage_cmd``
  publisher reports the recorder matched;
* ``--record`` with plant_node: every node (the plant held, ``paused:=true``), then the release
  (:mod:`cartpole_ros.orchestration.launch.record_run`);
* real time with a graph client and the whole graph here ("gated"): plant and controller, then
  -- once the client receives samples and sees the command publisher -- the observer, so that
  the client sees the loop close and every command;
* otherwise: every node at once.

Processes are started from the thread that calls start() (the kernel's parent-death signal
follows the thread that forked).
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Self

from cartpole_ros.orchestration.launch import cpu_claims, recording
from cartpole_ros.orchestration.launch.config import ExtraProcess
from cartpole_ros.orchestration.launch.options import NODES, LaunchError, auto_cpus, cpus_text
from cartpole_ros.orchestration.launch.params import node_parameter
from cartpole_ros.orchestration.launch.processes import Child, pinned_rig_nodes, spawn
from cartpole_ros.orchestration.launch.recovery import RESET_ORDER

STANDBY_ENV = "CARTPOLE_STANDBY"  # nodes/common.py: stand by until "go" on stdin
STOP_AT_ENV = "CARTPOLE_STOP_AT"  # wall-clock deadline (s since the epoch) the nodes hold by themselves
STOP_AT_SLACK_S = 10.0


class StopRequested(Exception):
    """A stop (signal) arrived while the launcher was still starting processes."""


class Startup:
    """start(): every process of the launch, in its order."""

    def _spawn(self, name: str, role: str, argv: list[str], essential: bool, standby: bool = False) -> Child:
        # A standby is pinned once its node is in the graph (_respawn_tick): making the node on
        # the loop's CPU, behind the loop's real-time threads, took up to 20 s on a loaded machine.
        pinned = self.options.cpus if role in NODES and not standby else None
        env = self.env
        if self._stop_at is not None and role in NODES:
            env = {**env, STOP_AT_ENV: f"{self._stop_at:.3f}"}
        if standby:
            env = {**env, STANDBY_ENV: "1"}
        ours = role in NODES and role not in self.options.commands and not (
            role == "plant" and self.options.plant.kind == "exec")  # our node code unblocks them
        child = spawn(name, role, argv, env, essential=essential, cpus=pinned, stdin_pipe=standby,
                      hold_stop_signals=ours)
        assert self.logs is not None
        child.reader = self.logs.follow(name, child.proc.stdout)
        if standby:
            self._standby[role] = child
            self.log(f"standby {name} (pid {child.pid}) ready to replace it (--respawn)")
        else:
            self.children.append(child)
            self.log(f"started {name} (pid {child.pid})" + (f" on CPU {cpus_text(pinned)}" if pinned else ""))
        return child

    def _spawn_node(self, short: str) -> Child:
        if self._stop_requested is not None and not self._respawning:
            raise StopRequested()  # asked to stop while starting: start no more
        return self._spawn(self.process_name(short), short, self.node_argv(short), True)

    def start(self) -> Self:
        if self.children:
            raise RuntimeError("already started")
        self._started_at = time.monotonic()
        if self._stop_requested is not None:  # a Ctrl-C before the start: nothing to start
            return self
        if self.duration is not None and not self.lockstep:
            slack = STOP_AT_SLACK_S + (self.options.loop_timeout if self._want_client else 0.0)
            self._stop_at = time.time() + self.duration + slack
        self._refuse_second_graph()  # before anything is made: a refused launch leaves nothing behind
        self._open_logs()
        if self.logs is not None and "plant" in self.nodes and "plant" not in self.options.commands:
            from cartpole_ros.orchestration.launch.summary import plant_figures_from_line

            plant_process = self.process_name("plant")
            self.logs.watchers.append(lambda name, text: plant_figures_from_line(text, self.plant_figures)
                                      if name == plant_process else None)
        try:
            self._claim_cpus()
            for extra in self.options.extra:
                if extra.ready_file:
                    Path(extra.ready_file).unlink(missing_ok=True)
                child = self._spawn(extra.name, extra.name, list(extra.argv), extra.essential)
                if extra.ready_file:
                    self._wait_ready(extra, child)
            if self.record is not None:
                self._record_ready = recording.new_ready_file()
                self._spawn("recorder", "recorder", self.recorder_argv(), False)
            if self._want_client:
                from cartpole_ros.orchestration.launch.client import GraphClient

                # the steps wait for the controller started here (a stand-in's name is not known)
                listener = (self.node_fqn("controller") if "controller" in self.nodes
                            and "controller" not in self.options.commands else None)
                self.client = GraphClient(self.env, self.options.reference_steps, log=self.log,
                                          lockstep=self.lockstep, reference=self._initial_reference(),
                                          diagnostics=self.record is not None, resolve=self.resolve,
                                          plant_node=self.node_fqn("plant"), reference_listener=listener)
                self.client.start()
                if self.options.respawn:
                    self.client.prepare_triggers([f"{self.node_fqn(r)}/reset" for r in RESET_ORDER
                                                  if r in self.nodes and not (r == "plant" and
                                                                              self.options.plant.kind == "exec")])
            self._start_nodes()
            for role in self.options.respawn:
                if role in self.nodes and self.options.respawn_limit > 0 and self._stop_requested is None:
                    self._spawn_standby(role)
        except StopRequested:
            pass  # a Ctrl-C while starting: wait() stops what was started, exit status 0
        except BaseException:
            self.stop()
            raise
        self._started_at = time.monotonic()
        return self

    def _claim_cpus(self) -> None:
        """The node CPUs, chosen (``auto``) or given, claimed against launchers starting now (cpu_claims.py)."""
        opts = self.options
        if opts.cpus is None:
            return
        auto = isinstance(opts.cpu_affinity, str) and opts.cpu_affinity.strip().lower() == "auto"
        given = set(opts.cpus)
        rate = opts.loop_rate_hz()

        def choose(occupied: dict[int, int]) -> set[int]:
            return auto_cpus(rate, occupied=occupied) if auto else given

        label = f"namespace {opts.namespace or '/'}, ROS_DOMAIN_ID {self.env.get('ROS_DOMAIN_ID', '0') or '0'}"
        pinned = sum(1 for role in self.nodes if role in NODES)
        cpus, self._cpu_claim, sharing, problem = cpu_claims.claim_cpus(choose, pinned, label, pinned_rig_nodes)
        if problem:
            self.log(problem)
        opts.cpus = cpus
        if sharing:
            allowed = os.sched_getaffinity(0)
            why = ("the only CPU this process may use" if len(allowed) == 1 else
                   "given by --cpu-affinity" if not auto else
                   "above 500 Hz the graph takes every CPU" if len(cpus) > 1 else "every CPU has another graph")
            others = "; ".join(f"launcher pid {g.pid}, {g.label}, CPU {cpus_text(g.cpus)}" for g in sharing)
            self.log(f"CPU {cpus_text(cpus)} shared with {len(sharing)} other graph(s) ({others}): {why}")

    def _start_nodes(self) -> None:
        """The loop nodes, in the order the run needs (the module docstring says which)."""
        if self.record is not None and not self._holds_plant():
            # The driver publishes from its start and closes no loop by itself: the loop is
            # what is held -- observer and controller start once the recorder listens.
            self._spawn_node("plant")
            self._start_recording()
            # The controller commands nothing before it has estimates: start it first and the
            # observer only once the controller's voltage_cmd publisher reports the recorder
            # matched, so every command the driver applies is in the bag (CI lost the first
            # ~0.5 s of commands to the recorder's discovery of the controller).
            for short in sorted((s for s in self.nodes if s != "plant"), key=lambda s: s != "controller"):
                self._spawn_node(short)
                if short == "controller" and "observer" in self.nodes:
                    self._wait_writers_matched(short)
        elif self.record is not None:
            for short in self.nodes:
                self._spawn_node(short)
            self._start_recording()
        elif self._gated():
            # plant + controller -> (client receives samples and sees the controller's
            # voltage_cmd publisher) -> observer: the plant holds its initial state
            # until the first command, which needs an estimate, so the client sees
            # the loop close (t = 0) and every command, however slow discovery is.
            self._spawn_node("plant")
            self._spawn_node("controller")
            self._wait_for(lambda c: (c.counts["true_state"] or c.counts["joint_states"]) and c.command_publishers,
                           "sample from the plant or no voltage_cmd publisher")
            self._spawn_node("observer")
        else:
            for short in self.nodes:
                self._spawn_node(short)

    def _gated(self) -> bool:
        """Real time with a graph client and the whole graph here: start in a gated order."""
        return (self.client is not None and not self.lockstep and set(self.nodes) == set(NODES)
                and not self.options.commands and self.record is None)

    def _wait_for(self, predicate, what: str, timeout: float = 30.0) -> None:
        deadline = time.monotonic() + timeout
        while not predicate(self.client):
            if self.poll() is not None or self._stop_requested is not None or self.client.error:
                return  # wait() reports it
            if time.monotonic() > deadline:
                self.log(f"no {what} after {timeout:g} s: going on")
                return
            time.sleep(0.02)

    def _initial_reference(self) -> float:
        """The controller's ``reference`` parameter (override, else the params file, else 0)."""
        value = self.options.node_params.get("controller", {}).get("reference")
        if value is None:
            value = node_parameter(self.params, "controller", "reference")
        try:
            return float(value) if value is not None else 0.0
        except (TypeError, ValueError):
            return 0.0

    def _wait_ready(self, extra: ExtraProcess, child: Child) -> None:
        deadline = time.monotonic() + extra.ready_timeout
        while not Path(extra.ready_file).exists():
            if child.exited():
                raise LaunchError(f"{extra.name} exited with status {child.returncode} before it was ready")
            if time.monotonic() > deadline:
                raise LaunchError(f"{extra.name} not ready after {extra.ready_timeout:g} s (no {extra.ready_file})")
            time.sleep(0.05)
