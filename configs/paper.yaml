# The paper's scenario: Table 1 of Chun, Yoon, Kim (IIBC 2016) plus the constants the
# paper does not give. Units are in the key names; frames: swarm ENU, metres.
seed: 0                      # base seed: a run of --seeds N uses seed, seed+1, ..., seed+N-1

field:                       # [0, X] x [0, Y] in the swarm frame
  x_size_m: 1500             # Table 1: 1500 m x 1500 m
  y_size_m: 1500             # Table 1

sim:
  duration_s: 1000           # Table 1: simulation time
  dt_s: 1.0                  # Table 1: dT_m, the movement period

uav:
  count: 50                  # Table 1
  speed_m_s: 15              # Table 1: S_uav = S_max
  sensing_range_m: 100       # Table 1: R_s
  comm_range_m: 200          # Table 1: R_comm
  deploy_square_m: 500       # Fig. 8: uniform in a 500 m square at the field centre
  root_id: 0                 # Fig. 9: node 0 is the root

vf:
  circle_radius_m: 40        # Table 1: R_circle (must not exceed R_s, Fig. 2)
  circle_phase: locked       # SPEC 4: shared-clock phase keeps drone distances = centre distances
  rho_m: 190                 # SPEC 10: just under R_comm (5% margin); swept discs of 140 m still overlap
  # The gains below were chosen by the formation, relocation, split and merge tests
  # (tests/unit/sim/test_scenarios.py) and the sweep recorded in docs/tuning.md.
  eta_a: 0.1                 # attraction per metre beyond rho; acts only in the 10 m band up to R_comm
  eta_r: 0.5                 # repulsion per metre inside rho: stiff, so cohesion compresses the lattice
                             # by only ~3% (median spacing 184 m); `damped` keeps it from chattering
  eta_s: 0.3                 # bound of one cohesion term while monitoring: weak, so the lattice spreads
                             # over its field instead of huddling round the root (docs/tuning.md)
  eta_s_gather: 5.0          # ... while the root gathers drones: on its way to a relocation target (a
                             # merge's approach too) and after a split: strong, so leaves picked by a
                             # split gather round their new root instead of jamming in a chain
  gather_s: 900              # both roots gather this long after a split
  eta_c: 1.0                 # circle force eta_c * S_uav = 15 saturates eq. (9): circling uses its
  eta_d: 1.0                 # whole half of the speed budget (lap 2 pi 40 m / 7.5 m/s = 34 s)
  c_max: 40.0                # root's cohesion value; with d_max the value falls 0.01 per metre, so one
  d_max_m: 4000              # lattice step (190 m) gives dC = 1.9 and exp(-1/dC) = 0.59; d_max beyond
                             # any distance in the field keeps the gradient (and the pull) everywhere
  relocate_speed_m_s: 2.0    # root centre speed toward a target (S_max / 7.5): members keep up and the
                             # network stays connected at every period (relocation test)
  damped: true               # cap the local step at |F_L| / stiffness (the linearised distance to
                             # equilibrium): stiff gains then do not make centres chatter (README)
  follow_root: true          # members' centres also take the root's relocation step, as broadcast in
                             # its beacon (README): cohesion alone cannot drag a formed lattice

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
    rho_m: 173.2             # SPEC 9: hole-free lattice for static discs, sqrt(3) * R_s
    # VirFID's own best settings: the highest static EDR of a sweep over eta_a, eta_r and
    # the cap (docs/tuning.md) among settings whose drones do not chatter at rest. Stiff
    # repulsion spreads the swarm at full speed; a weak attraction keeps it connected.
    eta_a: 0.005             # weak attraction: keeps the lattice together without chattering
    eta_r: 5.0               # stiff repulsion: spreads at full speed to rho, then stops
    damped: false            # VirFID spreads faster without VF's no-overshoot cap (and does not chatter)
  rw_correlated:
    turn_sigma_deg: 10       # heading persists, perturbed by N(0, 10 deg) per period

coverage:                    # SPEC 11, `--algorithm vf-coverage`; chosen in docs/tuning.md ("Coverage")
  link_margin: 0.005         # spacing 199 m: in the simulator drone distances equal centre distances
                             # (phase-locked orbits) and centres sit on their sites to 0.2 m, so 1 m
                             # of margin holds every axis link; a real fleet needs more (live.yaml)
  orbit_radius_m: 60         # a square cell's centre is 141 m from its corners: a 60 m orbit takes a
                             # corner drone's 100 m disc over it once a lap (50 s at S_max / 2)
  eta_site: 1.0              # pull toward the drone's site, per metre: arrives exactly, no creep
  spread_from_m: 70          # the deployment's own spacing (500 m / sqrt(50)): the net forms compact
  spread_hold_s: 10          # where the drones were deployed, for 10 s, then opens at
  spread_rate_m_s: 3.4       # 3.4 m/s: the corner sites (4.2 steps out) move 14.4 m/s < S_max
