"""The three ROS 2 nodes (thin rclpy shells over the core classes).

plant_node.py      PlantSimulator  -> /cartpole/joint_states, /cartpole/true_state (+ /clock in lockstep)
  plant_command.py      its command rule and watchdog (both modes)
  plant_realtime.py     its real-time sampling and publishing threads
  plant_lockstep.py     its lockstep stepping (/clock, one period per answered sample)
  plant_services.py     ~/reset, ~/push_cart, ~/kick_pendulum
  plant_diagnostics.py  its counters, /diagnostics, summary, measurement hooks
observer_node.py   DiscreteObserver -> /cartpole/state_estimate
controller_node.py StateFeedbackController -> /cartpole/voltage_cmd
container.py       several nodes in one process, on one executor
plant_params.py, observer_params.py, controller_params.py
                   each node's parameter declarations (no node module imported)
common.py          the one import of a node module (re-exports the framework below)
params.py          parameters: descriptors, defaults from config/gains.yaml, checks
base.py            NodeMixin: parameter sets, loop QoS, logging, /diagnostics
spin.py            executor and spin loop
early_signals.py   a stop signal while a launched node is still importing (each node module's first call)
lifetime.py        signals, launcher gone, deadline, bounded teardown
usage.py           --help
main.py            run(): main() of a node process

Importing this package does nothing else: the node modules call ``early_signals.install()``.
"""
