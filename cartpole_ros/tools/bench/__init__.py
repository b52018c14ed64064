"""Timing benchmarks (issue 5; ``cartpole bench``).

``floor``        three bare rclpy relay processes (their code: ``floor_roles``): the lowest latency
                 the plant -> observer -> controller -> plant ring can have here.
``graph``        the real node graph in real time, timed at the plant; ``lockstep``: its lockstep speed.
``common``       what those drivers and their children share: the window's figures, argument checks,
                 the children's event lines, stopping the children.
``machine``      the rest of the machine: its load sampled during a run, waiting until it is idle.
``load``         ``--load N`` CPU-bound processes; ``profile``: µs per stage; ``core``: the in-process core.
``report``       ``--report``: every target measured, quiet and loaded, as markdown; ``churn``: CLI clients.
"""
