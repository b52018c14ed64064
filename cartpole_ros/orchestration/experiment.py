"""A launch as an experiment: which rig and gains, checks before anything starts, the summary.

Used by ``cartpole launch`` (commands/launch.py) through two calls:

* :func:`prepare` (before any process starts): picks the gains file for ``--rig`` /
  ``--params`` / ``--rate`` (:func:`cartpole_ros.core.rigs.select_gains`), refuses a partial
  parameter file and references beyond the rail less the controller's ``reference_margin_m``, and
  in lockstep turns ``--reference-step`` into the controller's ``reference_schedule``
  (simulated time, so two runs of the same command give identical bags);
* :func:`summary_from_bag` (after the run): the summary from the recorded bag -- every
  sample the plant took and every command the controller sent -- not from what a
  subscriber in the launcher happened to receive; judged with the run's own
  ``theta_trip_rad`` and rail.

No rclpy here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from cartpole_ros.core.errors import CartpoleError

# The controller's default reference_margin_m (controller_node): a reference must stay this far
# inside the end stops (the step overshoots a little, the pendulum's lean needs room). The launch
# refuses what the controller would refuse, before anything starts (test_rigs checks they agree).
DEFAULT_REFERENCE_MARGIN_M = 0.2
FIRST_SECOND_S = 1.0


class ExperimentError(CartpoleError):
    """A launch refused before it starts (reference beyond the rail, ...)."""


@dataclass
class Plan:
    """What :func:`prepare` decided (printed as ``banner`` and stored in the summary)."""

    params: Path
    rig_name: str
    rig_file: str
    rig_sha256: str
    gains_how: str
    rail_half_length: float
    voltage_limit: float
    theta_trip_rad: float
    schedule: list[tuple[float, float]] = field(default_factory=list)  # lockstep reference_schedule
    initial_reference: float = 0.0

    @property
    def banner(self) -> str:
        return (f"rig {self.rig_name} ({self.rig_file}, {self.rig_sha256[:19]}); {self.gains_how}")

    def as_dict(self, portable: bool = False) -> dict:
        """``portable``: no absolute paths (what is written beside a bag that may be shared)."""
        import hashlib

        out = {"rig": self.rig_name, "rig_file": self.rig_file, "rig_sha256": self.rig_sha256,
               "params": self.params.name if portable else str(self.params),
               "params_sha256": "sha256:" + hashlib.sha256(self.params.read_bytes()).hexdigest(),
               "rail_half_length_m": self.rail_half_length, "voltage_limit_v": self.voltage_limit,
               "theta_trip_rad": self.theta_trip_rad}
        if not portable:
            out["gains"] = self.gains_how
        return out


def _section(doc: dict, name: str) -> dict:
    block = doc.get(name) or doc.get(f"/{name}") or {}
    params = block.get("ros__parameters") if isinstance(block, dict) else None
    return params if isinstance(params, dict) else {}


def node_value(doc: dict, node: str, key: str, overrides: dict | None = None):
    """A node's parameter as the node sees it: -p override, its own section, then /**."""
    short = node.removesuffix("_node")
    if overrides and key in overrides.get(short, {}):
        return overrides[short][key]
    own = _section(doc, node)
    if key in own:
        return own[key]
    common = _section(doc, "/**")
    if "." in key:  # rig.rail_half_length: nested under /** rig
        head, tail = key.split(".", 1)
        nested = own.get(head) if isinstance(own.get(head), dict) else common.get(head)
        if isinstance(nested, dict) and tail in nested:
            return nested[tail]
    return common.get(key)


def _number(value, what: str, source) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ExperimentError(f"{source}: {what} must be a finite number, got {value!r}")
    return float(value)


def prepare(rig: str | None, params: str | None, rate: float | None, nodes, node_params: dict,
            reference_steps, lockstep: bool) -> Plan:
    """Everything decided and checked before a launch (module docstring). Raises CartpoleError."""
    from cartpole_ros.core.rigs import check_complete, design_record, select_gains

    choice = select_gains(rig, params, rate)
    doc = yaml.safe_load(choice.path.read_text())
    check_complete(choice.path, doc, [n for n in nodes])
    record = design_record(doc)
    rail = _number(node_value(doc, "plant_node", "rig.rail_half_length", node_params), "rig.rail_half_length",
                   choice.path)
    vlim = _number(node_value(doc, "plant_node", "rig.voltage_limit", node_params), "rig.voltage_limit", choice.path)
    trip_value = node_value(doc, "controller_node", "theta_trip_rad", node_params)
    trip = 0.35 if trip_value is None else _number(trip_value, "theta_trip_rad", choice.path)
    ref0 = node_value(doc, "controller_node", "reference", node_params)
    ref0 = 0.0 if ref0 is None else _number(ref0, "controller reference", choice.path)
    margin = node_value(doc, "controller_node", "reference_margin_m", node_params)
    margin = DEFAULT_REFERENCE_MARGIN_M if margin is None else _number(margin, "reference_margin_m", choice.path)
    limit = rail - margin
    checks = [("controller reference", ref0)]
    checks += [(f"--reference-step {s}", float(s.value)) for s in reference_steps]
    schedule = node_value(doc, "controller_node", "reference_schedule", node_params) or []
    if isinstance(schedule, list):
        checks += [(f"reference_schedule r = {v:g} m", float(v)) for v in schedule[1::2]
                   if isinstance(v, (int, float)) and not isinstance(v, bool)]
    for what, value in checks:
        if abs(value) > limit + 1e-12:
            raise ExperimentError(f"{what}: {value:g} m is beyond the rail of rig "
                                  f"{record.get('rig_name') or record.get('rig_file', '?')}: |r| must be <= "
                                  f"{limit:g} m (rail_half_length {rail:g} m less reference_margin_m {margin:g} m)")
    plan = Plan(choice.path, str(record.get("rig_name") or (choice.rig.name if choice.rig else "?")),
                str(record.get("rig_file", "?")), str(record.get("rig_sha256", "?")), choice.how, rail, vlim, trip,
                initial_reference=ref0)
    if lockstep and reference_steps:
        plan.schedule = [(float(s.at), float(s.value)) for s in sorted(reference_steps, key=lambda s: s.at)]
    return plan


def schedule_param(schedule) -> str:
    """``-p`` text of a reference_schedule: ``controller:reference_schedule:=[t0, r0, ...]``."""
    flat = [repr(float(v)) for pair in schedule for v in pair]
    return f"controller:reference_schedule:=[{', '.join(flat)}]"


def summary_from_bag(bag: Path, plan: Plan, lockstep: bool, expected_samples: int | None = None,
                     namespace: str | None = None) -> dict:
    """The run's summary from its recorded bag (module docstring). ``expected_samples``: how many
    samples the run took (lockstep: duration x rate + 1); fewer in the bag is reported, not hidden.
    ``namespace``: the rig's (``--namespace``), whose topics the bag holds."""
    from cartpole_ros.orchestration.bag.series import load_series

    series = load_series(bag, namespace or "/")
    ts = series.true_state if series.true_state.t_stamp.size else None
    vc = series.voltage_cmd
    src = ts if ts is not None else series.joint_states
    o = np.argsort(src.t_stamp, kind="stable")
    t_s = src.t_stamp[o].astype(np.int64)
    x, th = np.asarray(src.x)[o], np.asarray(src.theta)[o]
    ou = np.argsort(vc.t_stamp, kind="stable")
    t_u, u = vc.t_stamp[ou].astype(np.int64), np.asarray(vc.v)[ou]
    # t = 0 where the loop closed: lockstep stamps are simulated time from 0; in real time the
    # first command answers the first sample after the plant's hold.
    t0 = 0 if lockstep else (int(t_u[0]) if t_u.size else (int(t_s[0]) if t_s.size else 0))
    keep = t_s >= t0
    t_s, x, th = t_s[keep], x[keep], th[keep]
    out: dict = {"source": f"recorded bag ({'true_state' if ts is not None else 'joint_states'}, voltage_cmd)",
                 "time_zero": "simulated time" if lockstep else "first command",
                 "samples": {"joint_states": int(series.joint_states.t_stamp.size),
                             "state_estimate": int(series.state_estimate.t_stamp.size),
                             "true_state": int(series.true_state.t_stamp.size),
                             "voltage_cmd": int(vc.t_stamp.size),
                             "reference": int(series.reference.value.size)},
                 "run": plan.as_dict()}
    reference = plan.schedule[-1][1] if plan.schedule else (
        float(series.reference.value[-1]) if series.reference.value.size else plan.initial_reference)
    if t_s.size:
        out["duration_s"] = float((t_s[-1] - t0) / 1e9)
        out["final_x_m"] = float(x[-1])
        out["reference_m"] = float(reference)
        out["final_error_m"] = float(abs(x[-1] - reference))
        out["max_abs_theta_rad"] = float(np.max(np.abs(th)))
        out["max_abs_x_m"] = float(np.max(np.abs(x)))
        out["rail_half_length_m"] = plan.rail_half_length
    if t_u.size:
        out["max_abs_u_v"] = float(np.max(np.abs(u)))
        first = u[(t_u >= t0) & (t_u < t0 + int(FIRST_SECOND_S * 1e9))]
        out["max_abs_u_first_second_v"] = float(np.max(np.abs(first))) if first.size else None
        out["voltage_limit_v"] = plan.voltage_limit
    if plan.schedule:
        out["reference_schedule"] = [{"t_s": t, "value_m": v} for t, v in plan.schedule]
    if expected_samples is not None:
        out["samples_expected"] = int(expected_samples)
        short = {k: n for k, n in out["samples"].items() if k in ("joint_states", "voltage_cmd") and n < expected_samples}
        if short:
            out["warning"] = ("the bag holds fewer messages than the run's samples (" + ", ".join(
                f"{k} {n} of {expected_samples}" for k, n in short.items()) + "): the recorder fell behind; "
                "figures are from what was recorded")
    return out


def add_client_figures(summary: dict, plan: Plan, client) -> dict:
    """Max |x| and the first second's max |u| from the launcher's own subscriber (no bag)."""
    t0 = client.t0 if client is not None and client.t0 is not None else None
    if client is None or t0 is None:
        return summary
    pts = np.array(client.true or client.meas, dtype=float).reshape(-1, 3)
    pts = pts[pts[:, 0] >= t0 - 1e-9]
    if pts.size:
        summary["max_abs_x_m"] = float(np.max(np.abs(pts[:, 1])))
        summary["rail_half_length_m"] = plan.rail_half_length
    cmd = np.array(client.cmd, dtype=float).reshape(-1, 3)
    first = cmd[(cmd[:, 0] >= t0 - 1e-9) & (cmd[:, 0] < t0 + FIRST_SECOND_S)]
    if first.size:
        summary["max_abs_u_first_second_v"] = float(np.max(np.abs(first[:, 1])))
    summary["voltage_limit_v"] = plan.voltage_limit
    summary["run"] = plan.as_dict()
    if plan.schedule:
        summary["reference_schedule"] = [{"t_s": t, "value_m": v} for t, v in plan.schedule]
    return summary


def verdict(summary: dict, plan: Plan) -> str | None:
    """None when the pendulum was held up inside the rail; else why not."""
    if "max_abs_theta_rad" not in summary:
        return "no sample of the pendulum was seen"
    if summary["max_abs_theta_rad"] >= plan.theta_trip_rad:
        return (f"the pendulum was not held up (max |theta| {summary['max_abs_theta_rad']:.3f} rad >= "
                f"theta_trip_rad {plan.theta_trip_rad:g} rad)")
    if summary.get("max_abs_x_m", 0.0) >= plan.rail_half_length:
        return (f"the cart reached the end stop (max |x| {summary['max_abs_x_m']:.3f} m >= rail "
                f"{plan.rail_half_length:g} m)")
    return None


def format_extra(summary: dict) -> list[str]:
    """The summary lines beyond the launcher's own: rig, |x| against the rail, the first second."""
    lines = []
    run = summary.get("run")
    if run:
        lines.append(f"rig {run['rig']} ({run['rig_file']}); params {run['params']}")
    if "max_abs_x_m" in summary:
        lines.append(f"max |x| {summary['max_abs_x_m']:.4f} m (rail +-{summary['rail_half_length_m']:g} m)")
    if summary.get("max_abs_u_first_second_v") is not None:
        lines.append(f"max |u| over the first second {summary['max_abs_u_first_second_v']:.2f} V "
                     f"(limit {summary['voltage_limit_v']:g} V)")
    if summary.get("reference_schedule"):
        lines.append("reference_schedule (simulated time): " + ", ".join(
            f"{r['value_m']:g} m at t = {r['t_s']:g} s" for r in summary["reference_schedule"]))
    if summary.get("source"):
        lines.append(f"figures from: {summary['source']}")
    if summary.get("warning"):
        lines.append(f"WARNING: {summary['warning']}")
    return lines


# --------------------------------------------------------------------------- the launch command's hooks

def prepare_args(args) -> tuple[Plan, Path | None]:
    """:func:`prepare` for parsed ``cartpole launch`` arguments; rewrites them for the launcher.

    ``args.params`` becomes the chosen gains file; in lockstep ``--reference-step`` becomes
    a ``-p controller:reference_schedule:=[...]``; a lockstep ``--summary`` without ``--record``
    records into a temporary bag (returned) so that the summary is computed from every message.
    """
    import tempfile

    from cartpole_ros.orchestration.launch.params import parse_param_overrides
    from cartpole_ros.orchestration.launch import parse_nodes

    nodes = parse_nodes(args.nodes)
    plan = prepare(getattr(args, "rig", None), args.params, getattr(args, "rate", None), nodes,
                   parse_param_overrides(args.param), args.reference_step, args.lockstep)
    args.params = str(plan.params)
    if plan.schedule:
        if "controller" not in nodes:
            raise ExperimentError("--reference-step in lockstep needs the controller started here "
                                  "(it becomes the controller's reference_schedule)")
        args.param = [*args.param, schedule_param(plan.schedule)]
        args.reference_step = []
    tmp_bag = None
    if getattr(args, "summary", False) and args.lockstep and getattr(args, "record", None) is None \
            and "plant" in nodes:
        tmp_bag = Path(tempfile.mkdtemp(prefix="cartpole_summary_")) / "bag"
        args.record = str(tmp_bag)
    return plan, tmp_bag


def finish(args, plan: Plan, launcher, status: int, tmp_bag: Path | None) -> dict:
    """The summary after the run: from the bag when there is one, else the launcher's client."""
    summary: dict = {}
    record = getattr(args, "record", None)
    if record is not None and launcher.bag_counts is not None:
        expected = None
        if args.lockstep and args.duration is not None:
            from cartpole_ros.core.rigs import gains_rate

            rate = gains_rate(yaml.safe_load(plan.params.read_text()) or {})
            expected = int(round(args.duration * rate)) + 1 if rate else None
        try:
            summary = summary_from_bag(Path(record), plan, args.lockstep, expected,
                                       namespace=getattr(args, "namespace", None))
        except CartpoleError as exc:
            summary = {"problem": f"summary: {exc}"}
        if tmp_bag is None:  # beside the bag: which rig and gains, and the figures (no absolute paths)
            import json

            shared = {**summary, "run": plan.as_dict(portable=True)}
            (Path(record) / "summary.json").write_text(json.dumps(shared, indent=1) + "\n")
    elif launcher.summary() is not None:
        summary = add_client_figures(launcher.summary() or {}, plan, launcher.client)
        summary["source"] = "the launcher's subscriber"
    else:
        summary = {"run": plan.as_dict()}
    return summary


def cleanup(tmp_bag: Path | None) -> None:
    if tmp_bag is not None:
        import shutil

        shutil.rmtree(tmp_bag.parent, ignore_errors=True)
