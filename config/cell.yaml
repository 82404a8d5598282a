# ROS 2 parameters of every node of the force-feedback cell (--params-file config/cell.yaml).
# Units: SI (m, rad, N, N·m, s) unless a name says otherwise (_mm, _deg, _percent, _hz).
# Values from the seed report where DESIGN.md gives them. Each node validates its block
# with a pure function and refuses out-of-range values with a message naming value and limit.

kawasaki_bridge:
  ros__parameters:
    controller_host: 127.0.0.1        # D71 address (the simulated cell listens on loopback)
    controller_port: 49200
    heartbeat_period: 0.1             # [s] PC -> D71 heartbeat (Com 0), at most 0.1
    controller_timeout: 0.5           # [s] no state for this long: controller lost
    controller_watchdog: 0.5          # [s] the D71's watchdog: unable to send for longer, the link is lost at once
    reconnect_min: 0.25               # [s] first reconnect back-off, doubling
    reconnect_max: 5.0                # [s] longest back-off
    move_timeout: 10.0                # [s] default Move goal timeout
    state_publish_rate: 100.0         # [Hz] /joint_states, /flange_pose, /kawasaki/status
    accel_percent: 25                 # Com 5 Vec1 (= ff_control stream_accel 2.5 m/s^2: hand guiding)
    decel_percent: 25                 # Com 5 Vec2 (= accel: a blended stream keeps its speed)
    speed_percent: 100                # Com 5 Vec3
    mech_speed_mm_s: 1000             # Com 5 Vec4, mechanical speed [mm/s]
    reach: 1.0                        # [m] targets beyond this distance from the J1/J2 origin are refused

netft_node:
  ros__parameters:
    sensor_host: 127.0.0.1            # Net F/T address
    rdt_port: 49152
    http_port: 8049                   # Net F/T web server (netftapi2.xml); 80 on a real box
    use_http_calibration: true        # read counts per unit from netftapi2.xml
    http_timeout: 2.0                 # [s] netftapi2.xml request timeout
    counts_per_force: 1000000.0       # used when the web server is off [counts/N]
    counts_per_torque: 1000000.0      # [counts/N·m]
    sensor_rate: 0.0                  # [Hz] record rate; 0: comrdtrate from netftapi2.xml
    frame_id: ft_sensor
    # [Hz] 0: every record; else average blocks of sensor_rate/publish_rate records. 500 Hz:
    # a Python subscriber keeps up with only ~84 % of a 7000 Hz DDS stream (ROS2_FROM_PYPI).
    publish_rate: 500.0
    receive_timeout: 0.1              # [s] no record for this long: data stale
    wake_margin_max: 0.001            # [s] longest wait past a due record: CPU vs latency
    wake_lead: 0.0005                 # [s] wake before the due record, read it on arrival
    restart_min: 0.1                  # [s] stream restart back-off, doubling
    restart_max: 2.0                  # [s]
    buffered: false                   # request buffered (0x0003) instead of real-time (0x0002)
    bias_samples: 100                 # records averaged by /netft/bias
    bias_on_start: false              # tare automatically at start (off: only on request)
    hardware_bias: false              # /netft/bias sends RDT 0x0042 instead of a software tare
    publish_faulty: false             # publish records whose status word is an error
    kalman:
      enabled: false                  # publish /netft/wrench_filtered (raw topic stays)
      model: constant_velocity        # or constant_acceleration
      process_noise_force: 1000.0     # [N²/s³] white-acceleration spectral density per axis
      process_noise_torque: 4.0       # [(N·m)²/s³]
      measurement_noise_force: 0.0156 # [N²] variance, (1/8 N)²
      measurement_noise_torque: 0.0000563  # [(N·m)²], (10/1333 N·m)²

ff_control:
  ros__parameters:
    wrench_topic: /netft/wrench       # or /netft/wrench_filtered (netft_node's Kalman)
    # Frames and model
    sensor_yaw: 1.5707963267948966    # [rad] M23: ft_sensor = flange rotated about z
    pose_source: joints               # joints (kinematics) | controller (XYZOAT)
    pose_check_position: 0.001        # [m] warn when the two poses disagree by more
    pose_check_angle: 0.0017453292519943296  # [rad] 0.1°
    moment_projection: seed           # seed (joint 6 -> joint 3) | jacobian (J^T w)
    kinematics_correction_file: ""    # calibration YAML (joint offsets, base yaw, lengths)
    joint_limit_margin: 0.017453292519943295  # [rad] increments keep 1° inside the limits
    reach: 1.0                        # [m] increments keep the flange this near the base
    # Tool and mounting (seed's calibration, DESIGN.md)
    tool_weight: 30.0                 # [N] F1 = (0, 0, -tool_weight) in base_link
    tool_com: [0.0, 0.0, 0.07]        # [m] r_c0 in ft_sensor
    force_offset: [-12.5, 0.0, -20.0] # [N] F_v in ft_sensor
    moment_offset: [-0.34, -0.18, 0.52]  # [N·m] M_v in ft_sensor
    # Loop
    loop_location: pc                 # pc | controller (seed's split: Com 4/6/7)
    loop_mode: auto                   # waiting | streaming | auto (streams hand guiding, contact law for a force set point)
    queue_depth: 2                    # streaming: increments in flight (running + 1 waiting)
    wait_for_completion: true         # waiting mode: each increment waits for the move
    cycle_period: 0.02                # [s] shortest time between increments
    average_samples: 10               # moving window of wrench samples (after the last move)
    admittance: 0.0055                # [m/s per N] streamed: flange speed per newton beyond the deadband
    guide_speed_max: 0.2              # [m/s] streamed: fastest flange speed asked for (<= 0.25)
    stream_accel: 2.5                 # [m/s^2] = kawasaki_bridge Com 5: 1 m/s x 100 % / 0.1 s x 25 %
    blend_accuracy: 0.001             # [m] ffcell.as ACCURACY 1
    kp_force: [0.00015, 0.00015, 0.00015]   # [m/N] per cycle (table 5 kN/m: 0.75 per cycle)
    ki_force: [0.000001, 0.000001, 0.000001] # [m/N] per cycle, times the window sum
    kp_moment: [0.004, 0.004, 0.004, 0.004]  # [rad/(N·m)] JT3..JT6 (2 N·m: 0.46° per cycle)
    ki_moment: [0.00001, 0.00001, 0.00001, 0.00001]
    integral_window: 20               # FIFO length of the integral (seed 5.6.2)
    anti_windup: true                 # the window stops filling while a step is clamped
    integral_reset: true              # empty an axis's window in the deadband / on a sign change
    release_check: true               # newest sample in the deadband (let go): that axis moves 0
    deadband_force: 0.5               # [N]
    deadband_moment: 0.02             # [N·m]
    clamp_steps: true                 # false (seed-style): unclamped, step_limit_* aborts
    max_step_linear: 0.015            # [m] per increment (streamed steps 11.5 mm at 20 N)
    max_step_angular: 0.008726646259971648  # [rad] per cycle (0.5°)
    step_limit_linear: 0.03           # [m] an increment beyond this aborts the goal
    step_limit_angular: 0.08726646259971647  # [rad] (5°)
    # The contact law (auto or streaming, position mode, a force set point; ff_control/contact.py)
    contact_stiffness: 5000.0         # [N/m] assumed until measured; approach steps |set point| / this
    contact_stiffness_min: 500.0      # [N/m] the online estimate's clamp
    contact_stiffness_max: 200000.0   # [N/m]
    contact_gain: 1.0                 # share of the deadbeat step error / stiffness taken
    contact_deadband: 0.25            # [N] per axis
    contact_detect: 1.0               # [N] pressing force at which the tool touches
    contact_fine_gain: 0.5            # share of it within contact_fine_band of the set point
    contact_fine_band: 1.0            # [N]
    contact_hold_margin: 1.0          # [N] a moving step is held this far past the set point
    force_limit: 200.0                # [N] |F| beyond: abort and hold
    moment_limit: 20.0                # [N·m]
    sensor_timeout: 0.1               # [s] no wrench for this long: abort
    status_timeout: 1.0               # [s] no /kawasaki/status for this long: controller lost
    move_timeout: 2.0                 # [s] per increment
    diagnostics_period: 1.0           # [s]
    executor: events                  # events (rclpy's EventsExecutor) | single_threaded; at start only
    pin_cpu: ''                       # '' not pinned | last | '1' (a CPU, quoted): every thread on it

state_publisher:
  ros__parameters:
    # /robot_description, /tf_static and /tf from /joint_states (ff_control.state_publisher).
    # sensor_yaw and kinematics_correction_file: bringup passes ff_control's values; set
    # them here only to publish a different model.
    tool_tip: [0.0, 0.0, 0.15]        # [m] tool frame origin in ft_sensor (as sim_cell's)

sim_cell:
  ros__parameters:
    host: 127.0.0.1
    d71_port: 49200
    d71_recv_priority: 0              # SCHED_FIFO of the Python D71's receive task, 0: normal
                                      # (a real D71 reads its socket on its own CPU; bench_release: 11)
    d71_backend: python               # python emulator | as: the shipped ffcell.as interpreted
    d71_program: ""                   # AS file of the 'as' backend ("" : kawasaki_bridge/as/ffcell.as)
    d71_timing_file: ""               # controller timing profile (config/d71_timing_*.yaml; "" none)
    netft_port: 49152
    http_port: 8049
    allowed_client: ""                # "" any loopback client; else only this address
    state_rate: 100.0                 # [Hz] D71 state packets
    command_latency: 0.0              # [s] before a motion command starts
    step_latency: 0.0                 # [s] extra dwell at the end of each motion (seed's stepping)
    watchdog: 0.5                     # [s] hold when nothing arrives for this long
    loop_period: 0.01                 # [s] dwell between cycles of the controller-side loop
    wire_log: ""                      # D71 wire log path ("" off): packets in/out, monotonic time
    scan_period: 0.0                  # [s] PC task cycle: a packet waits for the next scan
    cp: true                          # CP switch: a queued relative move blends (no stop)
    accuracy: 0.001                   # [m] how close a blended path passes the target
    # Flange down at (0, 0.704, 0.363) m, off the elbow and wrist singularities.
    initial_joints_deg: [0.0, 20.0, -70.0, 0.0, -90.0, 0.0]
    # A "true" arm differing from DESIGN.md's table (calibration tests; the simulated
    # controller is calibrated to it, the PC's model stays nominal until identified).
    true_joint_offsets_deg: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]  # true angle = reading + offset
    true_base_yaw_deg: 0.0            # [deg] about base_link z
    # Fault injection of the D71 emulator (settable at runtime): fault.drop_state,
    # fault.freeze, fault.reply_code (-1 off), fault.motor_power, fault.close_now,
    # fault.garbage_state, fault.inject (raw bytes); see sim_cell/d71_faults.py FAULTS.
    sensor_rate: 1000.0               # [Hz] RDT records, 1-7000
    noise: true                       # Gaussian noise at the sensor's resolution
    seed: 1
    table_height: .nan                # [m] z of a horizontal table in base_link; NaN: none
    table_stiffness: 5000.0           # [N/m]
    tool_weight: 30.0                 # [N] the "true" tool
    tool_com: [0.0, 0.0, 0.07]        # [m] in ft_sensor
    force_offset: [-12.5, 0.0, -20.0] # [N]
    moment_offset: [-0.34, -0.18, 0.52]  # [N·m]
    sensor_yaw: 1.5707963267948966    # [rad]
    counts_per_force: 1000000.0       # [counts/N] of the simulated box
    counts_per_torque: 1000000.0      # [counts/(N·m)]
    tool_tip: [0.0, 0.0, 0.15]        # [m] tool contact point in ft_sensor (touches the table)
    netft_sender_priority: 0          # SCHED_FIFO of the RDT sender thread, 0: normal (a real
                                      # box streams on its own CPU; bench_release: 11)
    netft_buffer_size: 10             # records per datagram in buffered mode (1-40)
    netft_force_unit: "N"             # unit netftapi2.xml reports (N, lbf, kN, kgf, ...)
    netft_torque_unit: "Nm"           # (Nm, Nmm, lbf-in, lbf-ft, kgf-cm, kNm)
    # Net F/T fault injection (runtime): fault.netft_stop (bool), fault.netft_drop_every,
    # fault.netft_reorder_every (N, 0 off), fault.netft_status (bits OR-ed into every
    # record), fault.netft_xml ("", "missing", "malformed"); see sim_cell/netft_server.py.
