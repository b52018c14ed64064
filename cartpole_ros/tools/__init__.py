"""Tools built on the graph: benchmarks, Monte-Carlo, the live view, the paper's figures, conformance.

- ``bench/``: ``cartpole bench`` (floor, graph, lockstep, profile, report)
- ``montecarlo/``: ``cartpole montecarlo`` / ``sweep`` on Dask
- ``view/``: Foxglove bridge, scene, layout, animation
- ``conformance/``: the checks any rig driver must pass (``checks``) and the ROS probe (``probe``)
- ``paper``, ``report``: the paper's experiments and the design report
"""
