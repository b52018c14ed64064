"""cartpole_ros: a ROS 2 emulator of the cart-inverted-pendulum rig of the paper
"State-feedback control with a full-state estimator for a cart-inverted pendulum system".

One folder a layer, each importing only the ones below it (``lint-imports``, contract in
``.importlinter``):

    cli            the ``cartpole`` command (one module per subcommand)
    tools          bench, montecarlo, view, paper, report, conformance
    orchestration  launch (the launcher and supervisor), bag (record, play, analyse)
    ros            the three nodes, topics, DDS profile, rclpy internals
    hardware       rig drivers behind the rig interface (serial, example, emulator)
    core           model, design, observer, controller, simulator, rig interface: no rclpy
"""

__version__ = "0.1.0"
