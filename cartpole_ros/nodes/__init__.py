"""The three ROS 2 nodes (thin rclpy shells over the core classes).

plant_node.py      PlantSimulator  -> /cartpole/joint_states, /cartpole/true_state (+ /clock in lockstep)
observer_node.py   DiscreteObserver -> /cartpole/state_estimate
controller_node.py StateFeedbackController -> /cartpole/voltage_cmd
common.py          parameters from config/gains.yaml, diagnostics, executor, main()
"""
