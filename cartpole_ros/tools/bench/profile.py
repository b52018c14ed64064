"""Where a loop cycle's time goes: µs per stage per sample, measured inside the real nodes (issue 13).

The three real node classes run through thin subclasses (:func:`profiled`) that change nothing
on the hot path but note ``time.perf_counter_ns()`` (CLOCK_MONOTONIC: one clock for every
process of the machine) at the loop's hand-over points, keyed by the sample's stamp:

* ``plant_cmd_in``    the plant's command callback starts (command k-1 arrived);
* ``js_pub0/js_pub1`` before / after the plant's ``publish`` of /cartpole/joint_states (sample k);
* ``plant_done``      after the plant's last publish of sample k (true_state, applied_voltage, /clock);
* ``obs_in``          the observer's measurement callback starts;
* ``est_pub0/1``      around the observer's ``publish`` of /cartpole/state_estimate;
* ``ctl_in``          the controller's estimate callback starts;
* ``cmd_pub0/1``      around the controller's ``publish`` of /cartpole/voltage_cmd.

* ``clock_pub0/1``    around the plant's ``publish`` of /clock (lockstep).

Stages of sample k on the loop's path (lockstep: one after the other, their sum is the cycle).
Each runs from one process's hand-over to the next one's callback, so none can be negative:
a subscriber's callback may start *before* the publisher's ``publish`` call has returned (the
other process runs on the other core as soon as the data is in shared memory), so the time of
a ``publish`` call is given beside the path, not on it.

====================  =================================================================
``plant_step``        plant_cmd_in(k-1) -> js_pub0(k): command checks, one period of RK4, the
                      /clock publish (lockstep, published first by default), latch
``deliver_js``        js_pub0 -> obs_in: serialise, hand to DDS, wake the observer's executor
``observer``          obs_in -> est_pub0: checks + the observer update (maths ~1 µs)
``deliver_est``       est_pub0 -> ctl_in
``controller``        ctl_in -> cmd_pub0
``deliver_cmd``       cmd_pub0 -> plant_cmd_in(k)
====================  =================================================================

and, beside the path: ``publish_js``, ``publish_est``, ``publish_cmd``, ``publish_clock``
(the duration of each ``publish`` call in the publishing process) and ``plant_rest``
(js_pub1 -> plant_done: the plant's other publishes of the sample, made while the observer
works).  Each stage is given as median and mean
µs over the samples after the warm-up.  The notes themselves cost ~0.3 µs each (two
perf_counter_ns calls and a list append per hand-over point); a profiled run is a separate
run from the speed runs, so the speed figures carry none of it.

The notes are written as JSON to ``$CARTPOLE_BENCH_PROFILE_DIR/<role>.json`` when the node
stops (``print_summary`` of the node, which every node runs at its end).
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

from cartpole_ros.core.statistics import percentile

PROFILE_DIR_ENV = "CARTPOLE_BENCH_PROFILE_DIR"
STAGES = ("plant_step", "deliver_js", "observer", "deliver_est", "controller", "deliver_cmd")
BESIDE = ("publish_clock", "publish_js", "publish_est", "publish_cmd", "plant_rest")
_STAGE_POINTS = {
    "deliver_js": ("js_pub0", "obs_in"), "observer": ("obs_in", "est_pub0"),
    "deliver_est": ("est_pub0", "ctl_in"), "controller": ("ctl_in", "cmd_pub0"),
    "deliver_cmd": ("cmd_pub0", "plant_cmd_in"),
    "publish_clock": ("clock_pub0", "clock_pub1"), "publish_js": ("js_pub0", "js_pub1"),
    "publish_est": ("est_pub0", "est_pub1"), "publish_cmd": ("cmd_pub0", "cmd_pub1"),
    "plant_rest": ("js_pub1", "plant_done"),
}


def _stamp(msg) -> int:
    st = msg.header.stamp
    return st.sec * 1_000_000_000 + st.nanosec


class _Notes:
    """(point, stamp) -> first perf_counter_ns; a re-sent sample keeps its first time."""

    def __init__(self, role: str):
        self.role = role
        self.points: dict[str, dict[int, int]] = {}

    def note(self, point: str, stamp: int, t_ns: int) -> None:
        self.points.setdefault(point, {}).setdefault(stamp, t_ns)

    def dump(self) -> None:
        directory = os.environ.get(PROFILE_DIR_ENV)
        if not directory or getattr(self, "_dumped", False):
            return
        self._dumped = True
        path = Path(directory) / f"{self.role}.json"
        path.write_text(json.dumps({p: {str(k): v for k, v in d.items()} for p, d in self.points.items()}))


class _TimedPublisher:
    """A publisher whose ``publish`` notes the time before and after (stamp of the message)."""

    def __init__(self, inner, notes: _Notes, before: str | None, after: str, also_after: str | None = None):
        self._inner, self._notes, self._before, self._after = inner, notes, before, after
        self._also_after = also_after

    def publish(self, msg) -> None:
        t0 = time.perf_counter_ns()
        self._inner.publish(msg)
        t1 = time.perf_counter_ns()
        stamp = _stamp(msg) if hasattr(msg, "header") else None
        if stamp is None:  # rosgraph_msgs/Clock
            stamp = msg.clock.sec * 1_000_000_000 + msg.clock.nanosec
        if self._before:
            self._notes.note(self._before, stamp, t0)
        self._notes.note(self._after, stamp, t1)
        if self._also_after:
            self._notes.note(self._also_after, stamp, t1)

    def __getattr__(self, name):
        return getattr(self._inner, name)


def profiled(cls, role: str):
    """A subclass of the node class ``cls`` (role plant, observer or controller) that notes the
    hand-over points (module doc); everything else is the node's own code."""

    class Profiled(cls):
        def __init__(self, *args, **kwargs):
            self._p_notes = _Notes(role)
            super().__init__(*args, **kwargs)
            n = self._p_notes
            if role == "plant":
                self._js_pub = _TimedPublisher(self._js_pub, n, "js_pub0", "js_pub1")
                last = "_clock_pub" if getattr(self, "lockstep", False) and not self._ls_clock_first else "_av_pub"
                for attr in ("_ts_pub", "_av_pub"):
                    pub = getattr(self, attr, None)
                    if pub is not None:
                        setattr(self, attr, _TimedPublisher(pub, n, None, "plant_done" if attr == last else attr))
                if getattr(self, "_clock_pub", None) is not None:
                    self._clock_pub = _TimedPublisher(self._clock_pub, n, "clock_pub0", "clock_pub1",
                                                      also_after="plant_done" if last == "_clock_pub" else None)
            elif role == "observer":
                self._est_pub = _TimedPublisher(self._est_pub, n, "est_pub0", "est_pub1")
            else:
                self._cmd_pub = _TimedPublisher(self._cmd_pub, n, "cmd_pub0", "cmd_pub1")

        if role == "plant":
            def _on_command_lockstep(self, msg):
                self._p_notes.note("plant_cmd_in", _stamp(msg), time.perf_counter_ns())
                return super()._on_command_lockstep(msg)

            def _on_command(self, msg):
                self._p_notes.note("plant_cmd_in", _stamp(msg), time.perf_counter_ns())
                return super()._on_command(msg)
        elif role == "observer":
            def _on_measurement(self, msg):
                self._p_notes.note("obs_in", _stamp(msg), time.perf_counter_ns())
                return super()._on_measurement(msg)
        else:
            def _on_estimate(self, msg):
                self._p_notes.note("ctl_in", _stamp(msg), time.perf_counter_ns())
                return super()._on_estimate(msg)

        def print_summary(self):
            try:
                self._p_notes.dump()
            finally:
                return super().print_summary()

    Profiled.__name__ = Profiled.__qualname__ = f"Profiled{cls.__name__}"
    return Profiled


def node_classes() -> dict:
    from cartpole_ros.ros.nodes.controller_node import ControllerNode
    from cartpole_ros.ros.nodes.observer_node import ObserverNode
    from cartpole_ros.ros.nodes.plant_node import PlantNode

    return {"plant": PlantNode, "observer": ObserverNode, "controller": ControllerNode}


def load_points(directory: str | os.PathLike) -> dict[str, dict[int, int]]:
    points: dict[str, dict[int, int]] = {}
    for role in ("plant", "observer", "controller"):
        path = Path(directory) / f"{role}.json"
        if path.is_file():
            for p, d in json.loads(path.read_text()).items():
                points[p] = {int(k): int(v) for k, v in d.items()}
    return points


def stages(points: dict[str, dict[int, int]], period_ns: int, skip: int = 50) -> dict[str, dict[str, float]]:
    """Per stage: p50 and mean µs over the samples (the first ``skip`` left out: start-up)."""
    stamps = sorted(points.get("js_pub0", {}))[skip:]
    out: dict[str, list[float]] = {s: [] for s in (*STAGES, *BESIDE, "cycle")}
    cmd_in = points.get("plant_cmd_in", {})
    for k in stamps:
        prev = cmd_in.get(k - period_ns)
        t0 = points["js_pub0"].get(k)
        if prev is not None and t0 is not None:
            out["plant_step"].append((t0 - prev) / 1e3)
        for stage, (a, b) in _STAGE_POINTS.items():
            ta, tb = points.get(a, {}).get(k), points.get(b, {}).get(k)
            if ta is not None and tb is not None:
                out[stage].append((tb - ta) / 1e3)
        end = cmd_in.get(k)
        if prev is not None and end is not None:
            out["cycle"].append((end - prev) / 1e3)
    return {s: {"p50_us": percentile(v, 50), "mean_us": sum(v) / len(v), "n": len(v)}
            for s, v in out.items() if v}


def format_table(before: dict | None, after: dict) -> str:
    """A markdown table of the stages (µs, median / mean), optionally beside a 'before' profile."""
    rows = ["| stage | " + ("before: p50 / mean µs | after: " if before else "") + "p50 / mean µs |",
            "|---|" + ("---|" if before else "") + "---|"]
    for s in (*STAGES, "cycle", *BESIDE):
        if s not in after and not (before and s in before):
            continue
        cells = []
        for prof in ([before] if before else []) + [after]:
            v = prof.get(s) if prof else None
            cells.append(f"{v['p50_us']:.1f} / {v['mean_us']:.1f}" if v else "-")
        rows.append(f"| `{s}` | " + " | ".join(cells) + " |")
    return "\n".join(rows)


__all__ = ["profiled", "stages", "load_points", "format_table", "STAGES", "PROFILE_DIR_ENV", "node_classes"]
