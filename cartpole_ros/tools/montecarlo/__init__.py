"""Monte-Carlo runs and sweeps of a design over rig uncertainty (``cartpole montecarlo`` / ``cartpole sweep``).

One module per concern:

* :mod:`.spec` - tolerance specs (YAML file and ``--tol KEY=SPEC``), strictly validated;
* :mod:`.cases` - the cases: rigs drawn from the tolerances (one seed per case from the
  master seed and the case index) or a grid;
* :mod:`.designs` - the design under test (a gains file, or ``--q``/observer options) at each loop rate;
* :mod:`.evaluate` - one case through the ideal loop :func:`cartpole_ros.core.simulate.simulate` and
  the metrics of a run (shared with the graph path);
* :mod:`.graph` - one case through the real node graph in lockstep (own ROS_DOMAIN_ID), recorded;
* :mod:`.runner` - scale-out on Dask distributed, results streamed as they finish;
* :mod:`.results` - the table (CSV written as results arrive, Parquet when pyarrow is there);
* :mod:`.report` - PNG plots and a markdown summary;
* :mod:`.bench` - cases per second on 1 and 2 workers, graph runs per minute.
"""
