"""The parameter file of a launch: checked before any process starts, written beside a recording.

:func:`check_params_file` refuses a missing or malformed file (one line naming the
file and the section or parameter at fault).  :func:`run_params_document` is the
file plus each node's ``-p`` overrides, which ``--record`` writes to
``DIR/params.yaml`` (where ``cartpole analyze / plot / reestimate`` look for it).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Mapping, Sequence

import yaml

from cartpole_ros.orchestration.launch.options import NODES, LaunchError, node_name, parse_nodes
from cartpole_ros.core.paths import read_yaml


def default_params_path() -> Path:
    from cartpole_ros.core.paths import config_path

    return config_path("gains.yaml")


def load_params(path: str | os.PathLike) -> dict:
    """The YAML document of a parameter file (LaunchError naming the file on a problem)."""
    p = Path(path)
    if not p.is_file():
        raise LaunchError(f"{p}: parameter file not found")
    doc = read_yaml(p, "parameter file", LaunchError)
    if not isinstance(doc, dict) or not doc:
        raise LaunchError(f"{p}: not a ROS 2 parameter file (expected a mapping of node names)")
    return doc


def check_params_file(path: str | os.PathLike, nodes: Sequence[str] = NODES) -> Path:
    """Refuse a missing or malformed parameter file before any process starts.

    Checks that the file is YAML, a mapping of node names to ``ros__parameters``
    mappings, and has a section (its own or ``/**``) for every node started.  When
    the file holds the controller and observer sections the gains are loaded and
    checked like the nodes do (lengths, finiteness, closed-loop stability).
    """
    p = Path(path)
    doc = load_params(p)
    for key, block in doc.items():
        if not isinstance(block, dict) or not isinstance(block.get("ros__parameters"), dict):
            raise LaunchError(f"{p}: section {key!r} must hold a 'ros__parameters:' mapping")
    for short in nodes:
        name = node_name(short)
        if name not in doc and f"/{name}" not in doc and "/**" not in doc:
            raise LaunchError(f"{p}: no parameters for {name} (no '{name}:' or '/**:' section)")
    if {"observer_node", "controller_node", "/**"} <= set(doc):
        from cartpole_ros.core.gains import load_gains

        load_gains(p)  # raises CartpoleError naming the file and the parameter
    return p.resolve()


def node_parameter(path: str | os.PathLike | None, node: str, key: str):
    """One parameter of ``node`` in the file (its own section, else ``/**``), or None."""
    if path is None:
        return None
    try:
        doc = yaml.safe_load(Path(path).read_text()) or {}
    except (OSError, yaml.YAMLError):
        return None
    for section in (node_name(node), f"/{node_name(node)}", "/**"):
        block = doc.get(section)
        if isinstance(block, dict) and isinstance(block.get("ros__parameters"), dict):
            if key in block["ros__parameters"]:
                return block["ros__parameters"][key]
    return None


def run_params_document(path: str | os.PathLike | None, overrides: Mapping[str, Mapping[str, object]]) -> dict:
    """The file plus each node's overrides ({short: {dotted.name: value}}) in its section."""
    doc = yaml.safe_load(Path(path).read_text()) if path is not None else {}
    for short, values in overrides.items():
        section = doc.setdefault(node_name(short), {}).setdefault("ros__parameters", {})
        for key, value in values.items():
            *parents, leaf = key.split(".")
            target = section
            for part in parents:
                target = target.setdefault(part, {})
            target[leaf] = list(value) if isinstance(value, tuple) else value
    return doc


def write_run_params(out: Path, path: str | os.PathLike | None, overrides: Mapping[str, Mapping[str, object]],
                     remaps: Mapping[str, Mapping[str, str]]) -> Path:
    """``DIR/params.yaml`` of a recorded run: the file, the overrides, a header saying where from."""
    over = {node_name(s): dict(v) for s, v in overrides.items() if v}
    remaps_ = {node_name(k): dict(v) for k, v in remaps.items() if v}
    header = (f"# The parameters of this recorded run, written by `cartpole launch --record`:\n"
              f"# {path and Path(path).name}\n"  # the name only: no machine path in a bag
              + (f"# plus the -p overrides (in each node's section): {over}\n" if over else "")
              + (f"# topic remaps (not parameters; not applied by this file): {remaps_}\n" if remaps_ else "")
              + "# (cartpole analyze / plot / reestimate read this file beside the bag)\n")
    # Node sections first, /** last, as in config/gains.yaml (see gains.py).
    doc = run_params_document(path, overrides)
    ordered = {k: doc[k] for k in doc if k != "/**"}
    if "/**" in doc:
        ordered["/**"] = doc["/**"]
    out.write_text(header + yaml.safe_dump(ordered, sort_keys=False, width=120))
    return out


def parse_param_overrides(items) -> dict:
    """['plant:initial_state:=[0,0.05,0,0]'] -> {'plant': {'initial_state': [0, 0.05, 0, 0]}}."""
    out: dict = {}
    for item in items:
        node, sep, rest = item.partition(":")
        name, sep2, value = rest.partition(":=")
        if not (sep and sep2 and name):
            raise LaunchError(f"-p {item!r}: expected NODE:NAME:=VALUE, e.g. plant:noise_seed:=3")
        (short,) = parse_nodes(node)
        try:
            parsed = yaml.safe_load(value)
        except yaml.YAMLError:
            parsed = value
        out.setdefault(short, {})[name] = parsed
    return out


def parse_remaps(items) -> dict:
    """['controller:/a:=/b'] -> {'controller': {'/a': '/b'}}."""
    out: dict = {}
    for item in items:
        node, sep, rest = item.partition(":")
        src, sep2, dst = rest.partition(":=")
        if not (sep and sep2 and src and dst):
            raise LaunchError(f"--remap {item!r}: expected NODE:FROM:=TO, e.g. "
                                "controller:/cartpole/state_estimate:=/cartpole/true_state")
        (short,) = parse_nodes(node)
        out.setdefault(short, {})[src] = dst
    return out
