"""The functional core: the rig, its model, the design, observer, controller and simulator.

Plain Python and numpy: no rclpy, no message package, no process or thread of its own, so
every module is tested in milliseconds (``lint-imports`` holds it to that).

- ``rig``, ``rigs``, ``gains``: rig files, named rig profiles and gains files (validated)
- ``model``, ``design``: Eqs. (22)-(23) and (35), linearisation, LQR, N̄, observer poles
- ``observer``, ``controller``, ``plant``, ``simulate``, ``offline``: the loop's pieces and the ideal loop
- ``rig_interface``, ``sim_rig``: the one interface every rig sits behind, and the simulated rig
- ``stamps``, ``statistics``, ``numbers``, ``cpus``: input checks, small numerical helpers, CPU lists
- ``errors``, ``paths``, ``ament_env``: the error class, configuration files, the ament layout
"""
