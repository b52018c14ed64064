"""`ros2 param dump` then `ros2 param load` round-trips every settable parameter of each node.

The client does what ros2param (Jazzy) does, through the same rclpy calls: dump = ListParameters
+ GetParameters, written as ``{/node: {ros__parameters: ...}}`` with dotted names nested; load =
``AsyncParameterClient.load_parameter_file`` (one SetParameters request; each value typed by
rclpy's ``parameter_dict_from_yaml_file``, which reads ``[]`` as an empty BOOL_ARRAY).  Judged:
every parameter whose descriptor is not read-only is set successfully, each read-only one is
refused as read-only and nothing else, the values read back equal the dump, and the read-only set
is the one docs/interfaces.md names.
"""

from __future__ import annotations

import re

import pytest
import yaml

from rosgraph import REPO, processes, ros_env, unique_domain_id, wait_until
from test_nodes_support import Graph

pytestmark = pytest.mark.slow

NODES = ("plant_node", "observer_node", "controller_node")


def _dump(client, executor) -> dict:
    """{name: python value} of every parameter, as `ros2 param dump` gets them."""
    from rclpy.parameter import parameter_value_to_python

    future = client.list_parameters()
    executor.spin_until_future_complete(future, timeout_sec=10)
    names = sorted(future.result().result.names)
    future = client.get_parameters(names)
    executor.spin_until_future_complete(future, timeout_sec=10)
    return {n: parameter_value_to_python(v) for n, v in zip(names, future.result().values)}


def _nested(flat: dict) -> dict:
    out: dict = {}
    for name, value in flat.items():
        *parents, leaf = name.split(".")
        d = out
        for p in parents:
            d = d.setdefault(p, {})
        d[leaf] = value
    return out


def _read_only(client, executor, names) -> set:
    future = client.describe_parameters(list(names))
    executor.spin_until_future_complete(future, timeout_sec=10)
    return {d.name for d in future.result().descriptors if d.read_only}


def test_dump_then_load_round_trips_every_settable_parameter(tmp_path):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import parameter_dict_from_yaml_file
    from rclpy.parameter_client import AsyncParameterClient

    domain = unique_domain_id()
    env = ros_env(domain)
    ctx = rclpy.Context()
    rclpy.init(args=[], context=ctx, domain_id=domain)
    node = rclpy.create_node("param_cli", context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(node)
    try:
        with processes() as started:
            graph = Graph(started, tmp_path, domain)
            for name in NODES:
                graph.start(name, env=env)
            for name in NODES:
                client = AsyncParameterClient(node, f"/{name}")
                wait_until(lambda: (executor.spin_once(timeout_sec=0.05), client.services_are_ready())[1], 60,
                           what=f"{name}'s parameter services")
                dumped = _dump(client, executor)
                path = tmp_path / f"{name}.yaml"
                path.write_text(yaml.safe_dump({f"/{name}": {"ros__parameters": _nested(dumped)}}))
                order = [p.name for p in parameter_dict_from_yaml_file(str(path)).values()]
                future = client.load_parameter_file(str(path))
                executor.spin_until_future_complete(future, timeout_sec=30)
                results = dict(zip(order, future.result().results))
                assert set(results) == set(dumped), set(results) ^ set(dumped)
                read_only = _read_only(client, executor, dumped)
                failed = {n: r.reason for n, r in results.items() if not r.successful}
                assert set(failed) == read_only, (name, {n: failed.get(n) for n in set(failed) ^ read_only})
                assert all("read-only" in reason or "read only" in reason for reason in failed.values()), failed
                assert _dump(client, executor) == dumped, name  # nothing changed by the load
                if name == "controller_node":
                    assert "reference_schedule" in results and results["reference_schedule"].successful
                if name == "observer_node":
                    assert results["initial_estimate"].successful
                # the read-only parameters docs/interfaces.md names for this node are read-only here
                documented = _documented_read_only(name)
                assert documented <= read_only, (name, documented - read_only)
    finally:
        executor.shutdown()
        node.destroy_node()
        ctx.try_shutdown()


def _documented_read_only(node: str) -> set:
    """Names in the node's table of docs/interfaces.md whose Read-only column says yes."""
    text = (REPO / "docs" / "interfaces.md").read_text()
    section = text.split(f"### {node}\n", 1)[1].split("\n### ", 1)[0].split("\n## ", 1)[0]
    names = set()
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) >= 6 and cells[4] == "yes":
            for name in re.findall(r"`([A-Za-z_][A-Za-z0-9_.]*)`", cells[0]):
                if not name.endswith("."):
                    names.add(name)
    names.discard("rig")
    return names
