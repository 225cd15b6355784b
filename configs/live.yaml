# A live fleet at small scale: the paper's scheme with every distance scaled by 0.3 (and
# the per-metre gains by 1/0.3, so forces keep their size), for agents flying sitl_mock or
# SITL vehicles in tests and demos: 10 drones form in about 30 s instead of 300 s.
# Frames: swarm ENU, metres, about fleet.origin (the field's south-west corner).
seed: 0                      # base seed: a run of --seeds N uses seed, seed+1, ..., seed+N-1

field:                       # [0, X] x [0, Y] in the swarm frame
  x_size_m: 600              # room to relocate and split at this scale
  y_size_m: 600

sim:
  duration_s: 1000           # Table 1: simulation time
  dt_s: 1.0                  # Table 1: dT_m, the movement period

uav:
  count: 10                  # agents on channel root_id at start
  speed_m_s: 10              # S_max: below PX4's default MPC_XY_VEL_MAX (12 m/s)
  sensing_range_m: 30        # 0.3 x Table 1
  comm_range_m: 60           # 0.3 x Table 1
  deploy_square_m: 60         # simulator only: the mock fleet's grid is what the agents start from
  root_id: 0                 # Fig. 9: node 0 is the root

vf:
  circle_radius_m: 15        # 0.3 x 40 (rounded up); v^2/R = 1.7 m/s^2 at 5 m/s, within a copter's
  circle_phase: locked       # SPEC 4: shared-clock phase keeps drone distances = centre distances
  rho_m: 57                  # 0.3 x 190: 5% under R_comm
  # The gains below were chosen by the formation, relocation, split and merge tests
  # (tests/unit/sim/test_scenarios.py) and the sweep recorded in docs/tuning.md.
  eta_a: 0.33                # per-metre gains x 1/0.3: forces keep the paper's size at 0.3 scale
  eta_r: 1.67                # repulsion per metre inside rho: stiff, so cohesion compresses the lattice
                             # by only ~3%; `damped` keeps it from chattering
  eta_s: 3.0                 # bound of one cohesion term: strong enough that leaves picked by a split
                             # gather around their new root (> 1 m/s) instead of jamming in a chain
  eta_s_gather: 3.0          # the same while the root relocates: small fields, one bound (paper.yaml
  gather_s: 0                # splits the two; a live old root is not told of a split: no gather_s)
  eta_c: 1.0                 # circle force eta_c * S_uav = 10 saturates eq. (9): circling uses half
  eta_d: 1.0                 # the speed budget (lap 2 pi 15 m / 5 m/s = 19 s)
  c_max: 40.0                # root's cohesion value; it falls 0.033 per metre, so one
  d_max_m: 1200              # 0.3 x 4000: one lattice step (57 m) still gives dC = 1.9; d_max beyond
                             # any distance in the field keeps the gradient (and the pull) everywhere
  relocate_speed_m_s: 1.0    # S_max / 10: members keep up (agent relocation test)
  damped: true               # cap the local step at |F_L| / stiffness (the linearised distance to
                             # equilibrium): stiff gains then do not make centres chatter (README)
  follow_root: true          # members' centres also take the root's relocation step, as broadcast in
                             # its beacon (README): cohesion alone cannot drag a formed lattice

coverage:                    # SPEC 11: `agent.formation: coverage` (docs/tuning.md "Coverage mode")
  link_margin: 0.05          # spacing 57 m = 0.95 R_comm: a flown orbit is off its circle by up to
                             # ~2 m and centres lag their sites, so links keep 3 m to spare
  orbit_radius_m: 18         # 0.3 x 60: a corner drone's 30 m disc sweeps the cell's middle
                             # (40 m from each site) once a lap (23 s at S_max / 2)
  eta_site: 1.0              # pull toward the drone's site, per metre: arrives exactly, no creep
  spread_from_m: 20          # the fleet takes off from a 20 m grid (LocalFleet): the net forms that
  spread_hold_s: 5           # compact for 5 s after its root starts monitoring (its beacon says when),
  spread_rate_m_s: 3         # then opens at 3 m/s: open 17 s after the root began

events:
  count: 100                 # Table 1
  dt_min_s: 5                # Table 1: dT_min
  dt_max_s: 30               # Table 1: dT_max
  lambda: 1                  # Table 1; must be in (0, 1] so periods stay within [dT_min, dT_max]
  mobile_speed_max_m_s: 10   # Section V.3: mobile events move at U(0, 10) m/s
  regional:                  # Section V.3 and Fig. 10
    alpha: 0.5               # share of events placed uniformly in A (the whole field)
    beta: 0.3                # ... in B
    gamma: 0.2               # ... in C
    b_fraction: 0.6666666667 # SPEC 8: B is the central 2/3 of each side
    c_fraction: 0.3333333333 # SPEC 8: C is the central 1/3 of each side

baselines:
  virfid:
    rho_m: 52               # sqrt(3) * R_s
    # VirFID's own best settings: the highest static EDR of a sweep over eta_a, eta_r and
    # the cap (docs/tuning.md) among settings whose drones do not chatter at rest. Stiff
    # repulsion spreads the swarm at full speed; a weak attraction keeps it connected.
    eta_a: 0.005             # weak attraction: keeps the lattice together without chattering
    eta_r: 5.0               # stiff repulsion: spreads at full speed to rho, then stops
    damped: false            # VirFID spreads faster without VF's no-overshoot cap (and does not chatter)
  rw_correlated:
    turn_sigma_deg: 10       # heading persists, perturbed by N(0, 10 deg) per period

fleet:
  origin: [47.3950, 8.5420, 488.0]   # lat, lon, alt AMSL of the field's south-west corner
  # the keys, next to this file: `swarmctl keys init configs` writes all three (docs/fleets.md)
  key_file: fleet.key        # the fleet's HMAC key: every drone and ground station
  command_key_file: gcs.pub  # the ground station's public key: every drone (verifies commands)
  command_secret_file: gcs.key  # its private key: ground stations only (signs commands)
  size: 10

agent:
  altitude_m: 20             # lowest layer above home; drone i flies layer i % layers
  layer_step_m: 3
  layers: 4
  auto_takeoff: false        # wait for the GCS's takeoff command
  formation: vf              # the paper's VF; `coverage`: the coverage section's square lattice
  state_rate_hz: 5
  min_separation_m: 15       # SPEC 6 default
  isolation_timeout_s: 10
  rtl_timeout_s: 30
  root_timeout_s: 3
  low_battery: 0.25

link:
  setpoint_rate_hz: 20
  setpoint_timeout_s: 1.0    # the agent refreshes at 10 Hz; a stuck agent stops the drone in 1 s
  stop_unused_streams: true  # mock and SITL links are the agent's alone (not on a shared port)

gossip:
  fleet: live
  neighbour_timeout_s: 3.0
  sign_states: true          # states and detections signed (false: loopback only)
  sharding: auto
  cell_m: 120                # >= R_comm; coverage mode: >= two lattice steps (2 x 57 m)
