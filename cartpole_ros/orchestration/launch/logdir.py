"""The run's log directory and console: opened at the start, closed (with what was lost said) at the end.

Every process's lines go to ``<name>.log`` in the run's log directory and, prefixed, to the
console (:mod:`cartpole_ros.orchestration.launch.output`).  The directory is a new one under
ROS_LOG_DIR / ROS_HOME/log / ~/.ros/log unless ``log_dir`` names one; ``log_dir=False``: none.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import MutableMapping, TextIO

from cartpole_ros.orchestration.launch.output import Console, RunLogs, run_log_dir


def open_run_logs(output: TextIO, where: str | os.PathLike | bool | None,
                  env: MutableMapping[str, str]) -> tuple[RunLogs, str | None]:
    """The run's logs (console on ``output`` + the log directory ``where``), and the one line that
    says why there is no directory when making it failed (else None).

    With a directory, ``env["ROS_LOG_DIR"]`` is set to it: rcl's own log files of the nodes land
    there too."""
    console = Console(output)
    directory = None
    problem = None
    if where is not False:
        try:
            if where is None or where is True:
                directory = run_log_dir(env)
            else:
                directory = Path(where)
                directory.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            problem = f"no log directory ({exc.strerror or exc}: {getattr(exc, 'filename', '')}); console only"
            directory = None
    if directory is not None:
        env["ROS_LOG_DIR"] = str(directory)
    return RunLogs(console, directory), problem


def close_run_logs(logs: RunLogs) -> None:
    """Close the console (saying how many lines it did not show) and every log file."""
    logs.console.close()
    dropped = logs.console.total_dropped
    if dropped:
        per = ", ".join(f"{n} {k}" for k, n in sorted(logs.console.dropped.items()))
        where = f"; every line is in {logs.directory}" if logs.directory is not None else ""
        logs.line("launch", f"{dropped} lines were not shown on the console (it did not keep up: {per}){where}")
        logs.console.write_now(f"[launch] {dropped} lines were not shown on the console "
                               f"(it did not keep up: {per}){where}")
    for name, why in sorted(logs.file_errors.items()):
        logs.console.write_now(f"[launch] log file of {name} incomplete: {why}")
    logs.close()
