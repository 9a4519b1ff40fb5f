# avc_ros parameters, ROS 2 parameter-file format (ros2 run ... --ros-args --params-file config/avc.yaml).
# The same file drives the offline tools: avc sim --params-file config/avc.yaml.
# Units are SI throughout. The plant and the scenario are the chapter's (Table 1 and section 6); the
# estimator and the control law are the robust path (identifier_node.method: algebraic_ekf,
# controller_node.scheme: robust), which holds on real encoders and on plants the model gets wrong. The
# chapter's own scheme, to reproduce its figures exactly, is config/chapter.yaml (make chapter).

# Shared by every node: the plant model of Table 1 (the plant simulates it, the
# identifier and the controller assume it). Override one node's copy in its own
# section to study a model mismatch, e.g. plant_node: {m1: 10.5} makes the true
# plant 5 % heavier than the model the identifier and the controller keep.
/**:
  ros__parameters:
    m1: 10.0        # primary mass, kg
    m2: 2.0         # absorber mass, kg
    k1: 1000.0      # primary linear stiffness, N/m
    k2: 200.0       # absorber linear stiffness, N/m
    k1p: 100.0      # primary cubic stiffness, N/m^3
    k2p: 50.0       # absorber cubic stiffness, N/m^3
    sample_period: 0.000884  # s, servo period h (the chapter's; the ECP's default servo period is 0.00442)
    force_limit: 50.0        # N, |u| clipped by the controller and again by the plant (about the ECP's full scale)
    actuation_delay: 0       # samples: 1 = the plant applies command k over [t_k+1, t_k+2], the controller predicts
    timing_mode: lockstep    # lockstep (plant waits for each command, publishes /clock) | realtime (wall clock)
    executor: events         # events (rclpy.experimental.EventsExecutor) | single (SingleThreadedExecutor)

/**/plant_node:
  ros__parameters:
    c1: 0.0                          # primary viscous damping of the simulated plant, N s/m
    c2: 0.0                          # absorber (relative) viscous damping, N s/m
    coulomb1: 0.0                    # Coulomb friction of the primary cart on its slide, N (F tanh(v / 1 mm/s))
    coulomb2: 0.0                    # Coulomb friction of the absorber cart on its slide, N
    disturbance_amplitude: 2.0       # F0, N (section 6: f = 2 sin(12 t))
    disturbance_frequency: 12.0      # omega, rad/s
    disturbance_phase: 0.0           # rad, f = F0 sin(omega t + phase)
    # a changing disturbance, phase-continuous (the defaults keep the constant one above)
    disturbance_profile: constant    # constant | step (jump at disturbance_change_time) | chirp (linear from t = 0)
    disturbance_change_time: 12.0    # s, when a step happens, or when a chirp ends
    disturbance_frequency_final: -1.0  # rad/s after the step / at the chirp's end; < 0 = disturbance_frequency
    disturbance_amplitude_final: -1.0  # N after the step / at the chirp's end; < 0 = disturbance_amplitude
    disturbance_second_amplitude: 0.0  # N, a second stationary harmonic added to f (outside the model); 0 = none
    disturbance_second_frequency: 0.0  # rad/s, its frequency
    disturbance_second_phase: 0.0      # rad, its phase at t = 0
    integration_substeps: 1          # RK4 steps per sample
    encoder_counts_per_meter: 0.0    # 0 = exact positions; ECP Model 210: 226630.0
    position_noise_std: 0.0          # m
    velocity_from_positions: false   # true = differenced from measured positions, as on the ECP
    velocity_filter_cutoff: 0.0      # Hz, first-order low-pass on differenced velocity; 0 = none
    noise_seed: 0
    duration: 0.0                    # s of sample time after which the plant ends the run; 0 = run until stopped
    command_timeout: 0.01            # s, realtime: a command older than this is stale, zero force is applied
    lockstep_timeout: 5.0            # s of wall time, lockstep: no command for a sample this long ends the run
    wait_for_subscribers: 2          # start once this many nodes subscribe to the state
    driver: sim                      # sim | udp (a real-time target over UDP) | a registered third-party driver
    slew_limit: 20000.0              # N/s, largest force change per second; 0 = none
    x1_limit: 0.05                   # m, |x1| beyond latches a travel fault (zero force until reset); 0 = none
    x2_limit: 0.1                    # m, the same for the absorber cart
    # the udp driver's own parameters (they apply while driver: udp is selected)
    udp_target_host: 127.0.0.1       # udp driver: the real-time target (loopback only)
    udp_target_port: 47101           # udp driver: the target's port
    udp_local_port: 47100            # udp driver: this node's port (the target sends states here)
    udp_force_gain: 1.0              # udp driver: target force units per N
    udp_timeout: 0.1                 # s, udp driver: no state packet for this long is a fault
    autostart: true                  # configure + activate itself (a managed node; avc run performs them)
    inactive_state_rate: 10.0        # Hz, the state while not actuating (frame_id 'inactive', zero force); 0 = none
    publish_clock: true              # /clock = sample time, for use_sim_time
    clock_period: 0.01               # s of sample time between /clock messages (message stamps are exact)

/**/identifier_node:
  ros__parameters:
    method: algebraic_ekf     # the chapter's identifier acquires; an output-error fit and a Kalman filter refine
    form: position            # position (positions only) | velocity (the chapter's eq. 18)
    estimator: least_squares  # least_squares over the window | pointwise (eq. 19 at the newest sample)
    weight_power: 5           # n = N of eq. (17); 0 = the form's minimum (4 position, 3 velocity)
    quadrature: product       # product | simpson | trapezoidal (cascaded, as in the chapter)
    interpolation_degree: 5   # product rule's interpolation degree, 1..7
    start_time: 0.0           # s
    frequency_window: 0.2     # s, omega latched this long after start (delta_0)
    amplitude_window: 0.1     # s, F0 and phase latched this long after omega
    validity_threshold: 0.001 # denominators below this fraction of their running peak are invalid
    restart_period: 0.0       # s, re-identify periodically; 0 = never
    omega_min: 0.1            # rad/s, plausible range of a latched omega
    omega_max: 1000.0         # rad/s
    gap_fill: 10              # samples: a gap this short (lost packets) is interpolated; longer restarts
    niceness: 5               # Linux nice increment taken at the first state (not before: niced, it discovers peers slowly)

/**/controller_node:
  ros__parameters:
    scheme: robust            # robust (disturbance observers, resonant refinement) | chapter (eq. 23) | excitation
    zeta: 0.7071              # tracking-error poles (s^2 + 2 zeta wn s + wn^2)^2, section 6
    omega_n: 10.0             # rad/s
    form: state               # state | flat (through eq. 10); identical to rounding
    feedforward: true         # certainty-equivalence disturbance feed-forward, eq. (23)
    reference_position: 0.01  # L-bar of eq. (24), m
    reference_start: 5.0      # T1, s
    reference_end: 10.0       # T2, s
    state_timeout: 0.5        # s of wall time without a state before the controller reports it and stops

# Section 2 scenario for `avc identify-msd` (not a node).
msd:
  ros__parameters:
    m: 2.2685                 # kg
    c: 4.1241                 # N s/m
    k: 356.56                 # N/m
    step_force: 4.0           # N
    sample_period: 0.000884   # s
    duration: 1.5             # s
    window: 0.3               # s, estimates latched this long after start
    encoder_counts_per_meter: 0.0
    quadrature: product
    validity_threshold: 0.001
