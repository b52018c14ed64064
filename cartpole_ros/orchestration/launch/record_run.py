"""``--record`` in a launch: the recorder's lossless start, and the bag checked at the end.

A mixin of :class:`~cartpole_ros.orchestration.launch.supervisor.Launcher`: its methods use the
launcher's state (``record``, ``client``, ``children``, ``_record_ready``, ``_record_finished``,
``bag_counts``, ``incomplete``).  What the recorder is asked and why the start is lossless:
:mod:`cartpole_ros.orchestration.launch.recording`; when it runs in the start order:
:mod:`cartpole_ros.orchestration.launch.startup`.
"""

from __future__ import annotations

import time

from cartpole_ros.orchestration.launch import recording
from cartpole_ros.orchestration.launch.options import LaunchError, node_name
from cartpole_ros.orchestration.launch.processes import status_text
from cartpole_ros.orchestration.launch.startup import StopRequested


class RecordRun:
    """The recorder's part of a launch (started by the start order, finished by stop())."""

    def _start_recording(self) -> None:
        """Recorder + paused plant started: wait for both sides to match, write params.yaml, release."""
        spec = self.record
        assert spec is not None and self.client is not None and self._record_ready is not None
        deadline = time.monotonic() + spec.ready_timeout
        recording.wait_until_ready(self._record_ready, deadline, self._record_check)
        self.write_params(spec.output / "params.yaml")
        if not self._holds_plant():  # a driver publishes from its start: the bag starts now
            self.log(f"recorder subscribed and matched on the {self.process_name('plant')} driver's topics "
                     "(a driver is not held: its samples before this were not recorded); starting the "
                     f"observer and controller; params written to {spec.output / 'params.yaml'}")
            return
        # /diagnostics names the node: "plant_node", "rig2/plant_node" in a namespace (nodes/common.py)
        prefix = f"{self.options.namespace.strip('/')}/" if self.options.namespace else ""
        want = {prefix + node_name(s): self._loop_topics(s) for s in self.nodes}
        self.client.watch_writers(want)
        while not self.client.writers_matched():
            self._record_check(deadline, "the loop publishers did not report every subscriber matched "
                               f"({self.client.writer_report()})")
            time.sleep(0.02)
        self.client.set_plant_parameter("paused", False)
        while not self.client.parameter_done():
            self._record_check(deadline, "the plant did not answer paused:=false")
            time.sleep(0.02)
        ok, reason = self.client.parameter_result()
        if not ok:
            raise LaunchError(f"--record: could not release the plant: {reason}")
        n = sum(len(t) for t in want.values())
        self.log(f"recorder subscribed and matched on {n} loop topics, every publisher matched it: "
                 f"plant released; params written to {spec.output / 'params.yaml'}")

    def _wait_writers_matched(self, short: str) -> None:
        """Wait until node ``short``'s loop publishers report every subscriber (the recorder's) matched."""
        assert self.client is not None and self.record is not None
        prefix = f"{self.options.namespace.strip('/')}/" if self.options.namespace else ""
        self.client.watch_writers({prefix + node_name(short): self._loop_topics(short)})
        deadline = time.monotonic() + self.record.ready_timeout
        while not self.client.writers_matched():
            self._record_check(deadline, f"the {short}'s publishers did not report the recorder matched "
                               f"({self.client.writer_report()})")
            time.sleep(0.02)

    def _record_check(self, deadline: float, what: str) -> None:
        dead = next((c for c in self.children if not c.stopping and c.exited()), None)
        if dead is not None:
            raise LaunchError(f"--record: {dead.name} exited with status {status_text(dead.returncode)} "
                              "before the plant was released")
        if self._stop_requested is not None:
            raise StopRequested()
        if self.client is not None and self.client.error:
            raise LaunchError(f"--record: graph client failed: {self.client.error}")
        if time.monotonic() > deadline:
            raise LaunchError(f"--record: after {self.record.ready_timeout:g} s {what}")

    def _finish_recording(self) -> None:
        """After the recorder stopped: check the bag was closed; per-topic counts from metadata.yaml."""
        spec = self.record
        if spec is None or self._record_finished or not any(c.role == "recorder" for c in self.children):
            return
        self._record_finished = True
        if self._record_ready is not None:
            self._record_ready.unlink(missing_ok=True)
        if not spec.output.exists():
            self.log(f"no bag was written ({spec.output} does not exist)")
            return
        try:
            if not (spec.output / "metadata.yaml").exists():
                raise LaunchError("no metadata.yaml: the recorder did not close it")
            counts = recording.bag_counts(spec.output)
        except LaunchError as exc:
            self.log(f"bag {spec.output} was not closed cleanly ({exc}); "
                     f"`cartpole record --recover {spec.output}` makes what was flushed a readable bag")
            if not self.incomplete:
                self.incomplete.append("the bag was not closed cleanly")
            return
        self.bag_counts = counts
        self.log(f"bag {spec.output} closed ({spec.storage}): {sum(counts.values())} messages: "
                 + ", ".join(f"{t} {n}" for t, n in counts.items()))
