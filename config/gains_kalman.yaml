# ROS 2 parameter file for the cartpole_ros nodes, written by `cartpole design -o`.
# Do not edit the gains by hand: re-run the design (the record under /** says how
# this file was made). K and L here are the DISCRETE gains for rate_hz; the
# continuous design is recorded under design.*. Matrices are row-major.
# The /** section comes last on purpose: it lets `--ros-args -p name:=value`
# override the node sections (rcl files -p values under /**).
plant_node:
  ros__parameters:
    sensor_rate_hz: 500.0
    physics_rate_hz: 5000.0
    initial_state: [0.0, 0.02, 0.0, 0.0]
    command_timeout_s: 0.05
    noise_seed: 0
    hold_until_first_command: true
    push_cart_impulse_ns: 0.1
    kick_pendulum_rad_s: 0.2
    lockstep: false
    lockstep_timeout_s: 1.0
observer_node:
  ros__parameters:
    L: [0.0894287102667944, -0.0017934329605895363, -0.17940415927405096, 0.023946135087415707, 1.9867517993071562, -0.04839952751663008,
      -4.871177689734526, 0.21816664014012796]
    command_timeout_s: 0.05
    lockstep: false
controller_node:
  ros__parameters:
    K: [-3.829679199641983, -281.17035351470145, -15.964742105098017, -52.89966814225167]
    Nbar: -3.8296791996418453
    reference: 0.0
    theta_trip_rad: 0.35
    estimate_timeout_s: 0.05
    lockstep: false
/**:
  ros__parameters:
    rate_hz: 500.0
    rig: {M: 1.04, m: 0.19, l: 0.4, K_t: 0.01, R_a: 1.0, r_1: 0.1, K_b: 0.407, g: 9.81, voltage_limit: 12.0, rail_half_length: 1.5,
      encoder_counts_cart: 4096, encoder_counts_pendulum: 4096, cart_viscous_friction: 0.0, cart_coulomb_friction: 0.0, pendulum_viscous_friction: 0.0,
      noise_std_x: 0.0, noise_std_theta: 0.0}
    Ad: [1.0, -3.583522742992368e-06, 0.0019992175106861763, -2.389161734770056e-09, 0.0, 1.0000580092810882, 1.9562392783919386e-06,
      0.0020000386730940306, 0.0, -0.003583089989445735, 0.9992176115790179, -3.583522742992369e-06, 0.0, 0.05800867343124541,
      0.001956003038929682, 1.0000580092810882]
    Bd: [1.922578166643489e-07, -4.806484713493708e-07, 0.00019223302726831856, -0.0004805904272554501]
    C: [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0]
    design:
      q: [15.0, 1.0, 0.0, 0.0]
      r: 1.0
      observer: kalman
      observer_poles: [-40.0, -41.0, -42.0, -43.0]
      rig_name: paper_table1
      rig_file: config/rigs/paper_table1.yaml
      rig_sha256: sha256:3ea127b97f40e9f02e058340e3e9dfc1dc1635383301fe168ce6d6e9011ea942
      K_continuous: [-3.8729833462072394, -282.8266419930936, -16.095354791407935, -53.21343474676547]
      Nbar_continuous: -3.8729833462072385
      L_continuous: [44.750418271576876, -0.8977437581709191, -89.77437581709192, 11.975034386098432, 1041.59715942911, -25.386270199785898,
        -2553.8650858069113, 111.99791709437667]
      discretisation: ZOH; K by dlqr(Ad, Bd, Q*Ts, R*Ts); L places eig(Ad - L C) at exp(p*Ts)
