"""``main()`` of a node process: the command line, rclpy's start, real-time setup, spin, last words.

``run(factory, name)`` is the whole main of a node module (``plant_node``,
``observer_node``, ``controller_node``, ``container``): 0 on SIGINT/SIGTERM,
2 with one line on a user error, never a traceback.
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from contextlib import contextmanager

import yaml

from cartpole_ros.core.errors import CartpoleError
from cartpole_ros.ros.nodes.lifetime import STANDBY_ENV, TEARDOWN_S, ShutdownGuard, bound_teardown, flush_all, \
    wait_for_go
from cartpole_ros.ros.nodes.params import first_line
from cartpole_ros.ros.nodes.spin import spin_nodes
from cartpole_ros.ros.nodes.usage import usage


def precheck_args(args: list[str]) -> str | None:
    """YAML syntax of ``--params-file`` files and ``-p name:=value`` values, before rcl sees them.

    rcl's own parse errors are several lines of C-level detail; this gives one line.
    """
    it = iter(range(len(args)))
    for i in it:
        tok = args[i]
        nxt = args[i + 1] if i + 1 < len(args) else None
        if tok == "--params-file" and nxt is not None:
            try:
                with open(nxt) as fh:
                    doc = yaml.safe_load(fh)
            except OSError as exc:
                return f"cannot read params file {nxt}: {exc.strerror or exc}"
            except yaml.YAMLError as exc:
                mark = getattr(exc, "problem_mark", None)
                where = f" (line {mark.line + 1})" if mark is not None else ""
                problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
                return f"params file {nxt}: malformed YAML{where}: {problem}"
            if not isinstance(doc, dict):
                return f"params file {nxt}: not a ROS 2 parameter file (expected a mapping of node names)"
        elif tok in ("-p", "--param") and nxt is not None:
            name, sep, value = nxt.partition(":=")
            if not sep:
                return f"parameter override {nxt!r}: expected name:=value"
            try:
                yaml.safe_load(value)
            except yaml.YAMLError:
                return f"parameter '{name}': malformed value {value!r}"
    return None


@contextmanager
def _stderr_captured():
    """Hold fd 2 in a temp file (rcl prints its own multi-line errors there); yields a getter."""
    saved = os.dup(2)
    tmp = tempfile.TemporaryFile(mode="w+b")
    os.dup2(tmp.fileno(), 2)
    box = {"text": ""}
    try:
        yield box
    finally:
        sys.stderr.flush()
        os.dup2(saved, 2)
        os.close(saved)
        tmp.seek(0)
        box["text"] = tmp.read().decode(errors="replace")
        tmp.close()


def _on_sim_time(node) -> bool:
    """True for a lockstep plant and for nodes on /clock (use_sim_time)."""
    if node.params.get("lockstep"):
        return True
    try:
        return bool(node.get_parameter("use_sim_time").value)
    except Exception:  # a node without the parameter: real time
        return False


def start_realtime(nodes) -> None:
    """SCHED_FIFO + mlockall + GC policy for this process (its own: never a test's), one line per node."""
    from cartpole_ros.ros.nodes import realtime

    first = nodes[0].params
    priority = int(first.get("rt_priority", 0))
    # Lockstep runs on simulated time as fast as the CPU allows: at SCHED_FIFO its nodes take the CPU
    # from every normal-priority process beside them (recorder, clients), and lockstep has no deadlines.
    if any(_on_sim_time(node) for node in nodes):
        priority = 0
    rt = realtime.setup(priority, bool(first.get("lock_memory", False)))
    for node in nodes:
        node.realtime = rt
        node.get_logger().info(rt.outcome.line)


def split_args(argv: list[str]) -> tuple[list[str], bool]:
    """(plain arguments other than -h/--help, help asked) of a node's command line
    (``argv[0]`` excluded; what follows ``--ros-args`` up to ``--`` is ROS's).

    Not ``rclpy.utilities.remove_ros_args``: that one has rcl parse the ROS arguments in full
    first, so ``--help`` beside a params file that does not open, an unknown ``--ros-args`` flag
    or ``--ros-args -h`` raises (RCLInvalidROSArgsError, UnknownROSArgsError) instead of printing
    the usage or giving run()'s one-line error, and it loads rclpy's C extension for ``--help``."""
    plain_args, help_asked, in_ros = [], False, False
    for tok in argv[1:]:
        if tok == "--ros-args":
            in_ros = True
        elif in_ros and tok == "--":
            in_ros = False
        elif in_ros:
            continue
        elif tok in ("-h", "--help"):
            help_asked = True
        else:
            plain_args.append(tok)
    return plain_args, help_asked


# --------------------------------------------------------------------------- main

def run(node_factory, node_name: str, args=None) -> int:
    """``main()`` of a node: 0 on SIGINT/SIGTERM, 2 with one line on a user error.

    ``node_factory`` may also be a list of factories: those nodes then share one
    process and one executor (see :mod:`cartpole_ros.ros.nodes.container`).
    ``--help``/``-h`` prints the usage and exits 0 without creating a node.
    """
    factories = list(node_factory) if isinstance(node_factory, (list, tuple)) else [node_factory]
    argv = list(sys.argv if args is None else args)
    plain_args, help_asked = split_args(argv)
    if help_asked:
        print(usage(factories, node_name), flush=True)
        return 0
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions

    if plain_args:
        print(f"{node_name}: error: unrecognized argument(s): {' '.join(plain_args)} "
              "(parameters go after --ros-args: -p NAME:=VALUE, --params-file FILE; see --help)",
              file=sys.stderr, flush=True)
        return 2
    problem = precheck_args(argv)
    if problem:
        print(f"{node_name}: error: {problem}", file=sys.stderr, flush=True)
        return 2
    from cartpole_ros.ros import dds_transport

    try:
        dds_transport.apply(os.environ)  # before rclpy.init: UDP loopback, not rmw's SHM (docs/reliability.md)
    except CartpoleError as exc:
        print(f"{node_name}: error: {exc}", file=sys.stderr, flush=True)
        return 2
    guard = ShutdownGuard(node_name)
    guard.install()
    try:
        with _stderr_captured() as captured:
            try:
                rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
                init_error = None
            except Exception as exc:  # noqa: BLE001 - RCLError: bad --ros-args
                init_error = first_line(exc)
        if init_error is not None:
            detail = init_error.replace("failed to initialize rcl: ", "")
            print(f"{node_name}: error: {detail}", file=sys.stderr, flush=True)
            return 2
        if captured["text"]:
            sys.stderr.write(captured["text"])
            sys.stderr.flush()
        # A standby (--respawn's warm spare) has imported everything and joined DDS (its participant
        # is discovered already); it makes its node -- endpoints, parameters -- only on "go".
        if os.environ.get(STANDBY_ENV) == "1" and not wait_for_go(guard):
            rclpy.try_shutdown()
            return 0  # stopped while standing by: no node was made
        nodes = []
        try:
            for factory in factories:
                if guard.requested:
                    return 0
                try:
                    nodes.append(factory())
                except CartpoleError as exc:
                    name = getattr(factory, "NODE_NAME", node_name)
                    print(f"{name}: error: {exc}", file=sys.stderr, flush=True)
                    return 2
            start_realtime(nodes)
            try:
                spin_nodes(nodes, guard)
            finally:
                shut_down(nodes, guard)
        finally:
            guard.done()
            bound_teardown(TEARDOWN_S)  # DDS teardown may wait on acknowledgements from peers that died
            rclpy.try_shutdown()  # the context first: nothing can publish any more
            for node in nodes:
                try:
                    node.destroy_node()
                except Exception:  # noqa: BLE001
                    pass
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    return 0


# At most this long at the stop for every reader to acknowledge the loop publishers' last messages
# (NodeMixin.unacknowledged_loop_topics); inside the launcher's grace period (5 s) before SIGTERM.
DELIVERY_S = 2.0
DELIVERY_SLICE_S = 0.05


def shut_down(nodes, guard: ShutdownGuard) -> None:
    """The last words of each node, with the context still valid: 0 V first, then the summary."""
    guard.check_parent()  # launcher gone: the last words go to the run's log file, not a dead pipe
    for node in nodes:
        try:
            node.on_shutdown()
        except Exception:  # noqa: BLE001 - the end must stay an end (a dead pipe, a gone context)
            pass
    if not guard.orphaned:
        deadline = time.monotonic() + DELIVERY_S
        for node in nodes:
            # In slices, the launcher's death checked between them: an orphan leaves within 0.5 s
            # (its launcher's readers, dead, would never acknowledge: the whole 2 s otherwise).
            while True:
                left = node.unacknowledged_loop_topics(min(deadline, time.monotonic() + DELIVERY_SLICE_S))
                if not left or time.monotonic() >= deadline or guard.check_parent():
                    break
            if left and not guard.orphaned:
                print(f"{node.get_name()}: {', '.join(left)} not acknowledged by every reader after "
                      f"{DELIVERY_S:g} s: a reader (recorder) may miss the last messages", file=sys.stderr, flush=True)
    for node in nodes:
        for step in (node.flush_warnings, node.print_summary):
            try:
                step()
            except Exception:  # noqa: BLE001 - the end must stay an end (a dead pipe, a gone context)
                pass
    if guard.orphaned:  # nobody to tell: leave now rather than tear DDS down politely
        flush_all()
        os._exit(0)
