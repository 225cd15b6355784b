"""Algorithm constants as one flat, immutable record the compiled kernels can take.

The typed YAML config (``swarmctl.config``) is converted into this once, at the edge;
the core never sees dicts or files.
"""

from __future__ import annotations

import math
from typing import NamedTuple


class VFParams(NamedTuple):
    """Constants of the virtual-force scheme (SPEC sections 4-5), SI units."""

    r_circle: float  # R_circle, m
    rho: float  # formation threshold between circle centres, m
    r_comm: float  # R_comm: who is a neighbour (SPEC 3), m
    eta_a: float  # formation attraction gain, 1/m
    eta_r: float  # formation repulsion gain, 1/m
    eta_s: float  # cohesion gain (bound of one cohesion term)
    eta_c: float  # circle force gain, s/m (times S_uav gives a dimensionless force)
    eta_d: float  # circle force to distance gain, m/s per unit force
    c_max: float  # cohesion value of the root
    d_max: float  # distance from the root centre at which cohesion value reaches 0, m
    s_max: float  # S_max, m/s
    s_uav: float  # S_uav, m/s (cruise speed feeding the circle force)
    dt: float  # dT_m, s
    relocate_speed: float  # root centre speed toward a relocation target, m/s
    phase_locked: bool  # circle phase from the shared clock (True) or own angle (False)
    damped: bool  # cap Dist_L at the linearised distance to equilibrium (docs/paper.md)
    follow_root: bool  # monitors' centres also take their root's relocation step (ditto)
    local_share: float = 0.5  # share of S_max dT_m the local step may take (eq. 10: half)
    square: bool = False  # formation: False the paper's eq. (4) (hex), True the square
    # lattice of coverage mode (SPEC 11), axes along the swarm frame's x and y
    spread_from: float = math.nan  # square lattice: spacing at t = 0, m (NaN: rho)
    spread_rate: float = 0.0  # square lattice: spacing growth, m/s, up to rho
    spread_hold: float = 0.0  # square lattice: seconds at spread_from before it opens
    eta_s_gather: float = math.nan  # cohesion bound while the root gathers (NaN: eta_s)


class FieldBox(NamedTuple):
    """Axis-aligned geofence in the swarm ENU frame, m."""

    x_min: float
    y_min: float
    x_max: float
    y_max: float
