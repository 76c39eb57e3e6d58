# Parameters of the highway DQN node graph: one file for the four nodes (ROS params-file
# format) and for the in-process tools (highway-evaluate --params-file). Every key mirrors a
# field of a core dataclass (ScenarioParams, IDMParams, PlannerParams, ControllerParams,
# ObservationParams) with its default; tests/graph/test_params.py checks that they agree.
# scenario.name picks the base scenario (overtake or oncoming); any other ScenarioParams field
# added under scenario: overrides it, e.g. n_oncoming: 3.
/**:
  ros__parameters:
    scenario:
      name: oncoming
highway_sim:
  ros__parameters:
    episodes: 5
    seed: 2000000000
    clock_mode: lockstep
    realtime_factor: 1.0
    tick_timeout_s: 2.0
    start_timeout_s: 60.0
    min_subscribers: 3
    path_grace_s: 0.05
    publish_markers: true
    start_file: ''
    summary_path: ''
    filmstrip_path: ''
    idm:
      accel_max_mps2: 1.5
      decel_comfort_mps2: 2.0
      decel_limit_mps2: 9.0
      time_gap_s: 1.5
      standstill_gap_m: 2.0
      delta: 4.0
      lateral_margin_m: 0.3
      model: idm
      eq10_alpha_per_s: 1.0
      eq10_standstill_gap_m: 5.0
      eq10_time_gap_s: 1.0
      eq10_accel_max_mps2: 2.0
      eq10_decel_max_mps2: 8.0
    mobil:
      politeness: 0.3
      threshold_mps2: 0.2
      safe_decel_mps2: 4.0
      keep_right_bias_mps2: 0.2
      lateral_speed_mps: 1.0
      lateral_gain_per_s: 1.0
      min_gap_m: 2.0
      decision_interval_steps: 5
dqn_policy:
  ros__parameters:
    use_sim_time: true
    policy: ''
    decision_log: ''
    d_max: 5
    stale_after_ticks: 2
    path_wait_s: 0.02
    shield:
      enabled: true
      horizon_s: 8.0
      commit_s: 4.0
      time_step_s: 0.2
      longitudinal_margin_m: 2.0
      lateral_margin_m: 0.3
      prediction: constant_velocity
      mask_infeasible: true
    observation:
      view_range_m: 150.0
      x_scale_m: 150.0
      v_scale_mps: 33.333333333333336
      vy_scale_mps: 2.0
      grid_cell_m: 5.0
      ego_features: true
trajectory_planner:
  ros__parameters:
    use_sim_time: true
    solver: osqp
    path_samples: 11
    planner:
      lat_accel_max_mps2: 5.0
      n_collocation: 16
      min_length_m: 5.0
      v_eps_mps: 0.1
      feasibility_tol: 1.0e-06
      osqp_eps_abs: 1.0e-10
      osqp_eps_rel: 1.0e-10
      osqp_max_iter: 20000
      osqp_polish: true
      overshoot_m: 0.7
      end_condition: free_curvature
longitudinal_controller:
  ros__parameters:
    use_sim_time: true
    trajectory_wait_s: 0.05
    stale_after_ticks: 2
    controller:
      alpha_per_s: 1.0
      standstill_gap_m: 5.0
      time_gap_s: 1.0
      accel_max_mps2: 2.0
      decel_max_mps2: 8.0
      lane_capture_m: 1.0
