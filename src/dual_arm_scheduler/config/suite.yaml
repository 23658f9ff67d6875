# Parameters of the whole suite, one file for every node (bringup passes it to each child).
# `/**` matches every node in any namespace; per-node sections override it. Units: SI.
/**:
  ros__parameters:
    cell_config: ''            # '' = dual_arm_sim's config/cell.yaml; every node must use the same cell

/**/simulator:
  ros__parameters:
    use_sim_time: true         # the cell's clock, which this node makes and publishes on /clock
    time_scale: 1.0            # cell seconds per wall second (the /clock rate); the other nodes measure it
    scenario_file: ''          # '' = sample n_tasks boxes with seed
    n_tasks: 10
    seed: 0
    publish_rate_hz: 100.0
    place_tolerance_m: 0.01

/**/cost_predictor:
  ros__parameters:
    use_sim_time: true         # the cell's clock: /clock from the simulator
    model_path: ''             # '' = the shipped models/cost_predictor.pt
    max_tasks: 40
    torch_threads: 1
    feasibility_threshold: 0.5  # the network alone (endpoint_checks false)
    endpoint_checks: true      # start/goal collisions by the cell's check, the network deciding the rest
    path_threshold: 0.01       # with endpoint_checks: p(feasible) cut between free endpoints
    check_confidence: 0.999    # with endpoint_checks: the network's surer answers stand unchecked

/**/executor:
  ros__parameters:
    use_sim_time: true         # phases stamped on the cell's clock (/clock)
    goal_tolerance_rad: 0.01
    # Path tolerance unchecked (<= 0, joint_trajectory_controller's default) for the simulated cell,
    # whose follower can lag on a loaded machine when run faster than real time (at time_scale 5 a
    # 0.1 s stall is 1.5 rad); goal tolerance and the time limit still apply. Set it on a real cell.
    path_tolerance_rad: 0.0
    time_limit_scaling: 1.5
    time_limit_margin_s: 2.0
    # fail_actions: ["3,-1"]  # fault injection: these joint actions (task ids) fail once

/**/scheduler:
  ros__parameters:
    use_sim_time: true
    method: portfolio+ls       # portfolio, rl, greedy, matching, exact, mtsp, each optionally +ls
    allocator_model: ''        # '' = the shipped models/allocator.pt
    server_wait_s: 15.0        # discovery of a server can lag seconds on a loaded machine; an absent one costs this wait
    predictor_timeout_s: 10.0
    executor_timeout_s: 120.0
    max_step_backs: 20
    planning_time_limit_s: 60.0
    planning_budget: time      # or work: fixed amounts of search, the same plan under any load

/**/recorder:
  ros__parameters:
    use_sim_time: true         # bag stamps on the cell's clock, as `ros2 bag record --use-sim-time`
