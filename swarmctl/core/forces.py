"""Virtual forces of the VF scheme, eqs. (3)-(8) of the paper as fixed by SPEC section 4.

Everything here is compiled with numba and pure: arrays in, arrays out, no clock, no RNG.
Row conventions shared by all kernels:

- ``pos``, ``centre``, ``root_centre``: (n, 2) float64, swarm ENU frame, metres. A row whose
  root centre is unknown carries NaN there.
- ``ptr``, ``idx``: neighbour lists in CSR form (see ``network.neighbour_csr``); only the
  first ``ptr.size - 1`` rows are computed, further rows are context (neighbours only).
  That is how one drone's agent computes its own row from its neighbours' rows with the
  very code the simulator runs for the whole swarm.
- Neighbour lists are sorted by node id, so the force sums are taken in the same order
  whoever computes them: a single drone gets bit-for-bit the simulator's row.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from swarmctl.core.params import VFParams

COINCIDENT_M = 1e-6
"""Centres closer than this are treated as coincident (no direction of their own)."""

# Irrational multipliers (plastic-number R2 sequence) spreading (id, id) pairs over angles.
_R2_A = 0.7548776662466927
_R2_B = 0.5698402909980532


@njit(cache=True)
def unit(x: float, y: float) -> tuple[float, float, float]:
    """Unit vector and norm of (x, y). A vector with no finite, non-zero length (zero,
    infinite or NaN) maps to (0, 0, 0): no direction means no motion, never a NaN."""
    n = math.sqrt(x * x + y * y)  # hypot's overflow guard is not needed at field scale
    if not 0.0 < n < math.inf:
        return 0.0, 0.0, 0.0
    return x / n, y / n, n


@njit(cache=True)
def coincident_direction(id_i: int, id_j: int) -> tuple[float, float]:
    """Deterministic push direction for node i away from a coincident node j.

    Derived from the unordered pair so both nodes agree on the axis, with opposite signs
    so the pair forces stay antisymmetric. Runs stay reproducible (no random draw).
    """
    if id_i == id_j:
        return 0.0, 0.0
    lo = min(id_i, id_j)
    hi = max(id_i, id_j)
    frac = (lo * _R2_A + hi * _R2_B) % 1.0
    angle = 2.0 * math.pi * frac
    sign = 1.0 if id_i < id_j else -1.0
    return sign * math.cos(angle), sign * math.sin(angle)


@njit(cache=True)
def circle_step_length(p: VFParams) -> float:
    """Dist_C of eq. (9) for the (constant) circle-force magnitude eta_c * S_uav."""
    return min(p.eta_d * p.eta_c * p.s_uav * p.dt, 0.5 * p.s_max * p.dt)


@njit(cache=True)
def circle_force(pos: np.ndarray, centre: np.ndarray, n_rows: int, t: float, p: VFParams):
    """Eq. (3): pull toward the next point of the circle of radius R_circle around c_i.

    Locked phase: theta = omega * t with omega = Dist_C / (R_circle * dT_m), the same for
    every drone, so drone-to-drone distances equal centre distances. Free phase: theta is
    the drone's own angle around its centre (the paper's reading).
    """
    out = np.zeros((n_rows, 2))
    if p.r_circle <= 0.0:
        return out
    dtheta = circle_step_length(p) / p.r_circle
    locked = dtheta * t / p.dt + dtheta
    off_x = p.r_circle * math.cos(locked)  # the same offset for every drone when locked
    off_y = p.r_circle * math.sin(locked)
    magnitude = p.eta_c * p.s_uav
    for i in range(n_rows):
        if not p.phase_locked:
            theta = math.atan2(pos[i, 1] - centre[i, 1], pos[i, 0] - centre[i, 0]) + dtheta
            off_x = p.r_circle * math.cos(theta)
            off_y = p.r_circle * math.sin(theta)
        qx = centre[i, 0] + off_x
        qy = centre[i, 1] + off_y
        ux, uy, _ = unit(qx - pos[i, 0], qy - pos[i, 1])
        out[i, 0] = magnitude * ux
        out[i, 1] = magnitude * uy
    return out


@njit(cache=True)
def pair_axis(
    cix: float, ciy: float, cjx: float, cjy: float, id_i: int, id_j: int
) -> tuple[float, float, float]:
    """u(D(i,j)) = u(c_i - c_j) and D; coincident centres get ``coincident_direction``."""
    dx = cix - cjx
    dy = ciy - cjy
    d = math.sqrt(dx * dx + dy * dy)
    if d < COINCIDENT_M:
        ux, uy = coincident_direction(id_i, id_j)
        return ux, uy, 0.0
    return dx / d, dy / d, d


@njit(cache=True)
def formation_gain(d: float, rho: float, eta_a: float, eta_r: float) -> float:
    """The gain of eq. (4) at centre distance d: eta_a beyond rho, eta_r inside, 0 at rho."""
    if d > rho:
        return eta_a
    if d < rho:
        return eta_r
    return 0.0


@njit(cache=True)
def formation_pair(
    cix: float,
    ciy: float,
    cjx: float,
    cjy: float,
    id_i: int,
    id_j: int,
    rho: float,
    eta_a: float,
    eta_r: float,
) -> tuple[float, float, float]:
    """Eq. (4) on circle centres: attraction toward j beyond rho, repulsion inside it.

    Also returns the gain that applied: no force of the pair changes faster than that
    per metre moved, which the no-overshoot cap of the motion relies on.
    """
    ux, uy, d = pair_axis(cix, ciy, cjx, cjy, id_i, id_j)
    gain = formation_gain(d, rho, eta_a, eta_r)
    m = gain * (rho - d)
    return m * ux, m * uy, gain


@njit(cache=True)
def cohesion_value(
    centre: np.ndarray, root_centre: np.ndarray, is_root: np.ndarray, c_max: float, d_max: float
) -> np.ndarray:
    """Eq. (6): C_max at the root's centre, falling linearly to 0 at D_max; 0 if no root known."""
    n = centre.shape[0]
    out = np.zeros(n)
    for i in range(n):
        if is_root[i]:
            out[i] = c_max
            continue
        rx = root_centre[i, 0]
        ry = root_centre[i, 1]
        if not (math.isfinite(rx) and math.isfinite(ry)):
            continue
        dx = centre[i, 0] - rx
        dy = centre[i, 1] - ry
        d = math.sqrt(dx * dx + dy * dy)
        if d < d_max:
            out[i] = c_max * (d_max - d) / d_max
    return out


@njit(cache=True)
def cohesion_pair(
    cix: float, ciy: float, cjx: float, cjy: float, c_i: float, c_j: float, eta_s: float
) -> tuple[float, float]:
    """Eq. (5): toward a neighbour of higher cohesion value, magnitude < eta_s."""
    dc = c_j - c_i
    if not dc > 0.0:
        return 0.0, 0.0
    ux, uy, _ = unit(cjx - cix, cjy - ciy)
    m = eta_s * math.exp(-1.0 / dc)
    return m * ux, m * uy


@njit(cache=True)
def local_forces(
    centre: np.ndarray,
    cohesion: np.ndarray,
    root_centre: np.ndarray,
    is_root: np.ndarray,
    ids: np.ndarray,
    ptr: np.ndarray,
    idx: np.ndarray,
    p: VFParams,
    bound: np.ndarray,
):
    """Eq. (7) in its parts: (formation sum, cohesion sum incl. the orphan pull, stiffness).

    The root feels neither (the network forms around it). A monitor with no neighbour of
    higher cohesion value gets one cohesion term toward its root's centre with
    C(j) - C(i) := C_max - C(i), so a member out of range of the network still returns.
    ``stiffness`` is the sum of the formation gains that acted (1/m): a bound on how fast
    the formation force can change per metre moved, used by the no-overshoot cap.
    ``bound``: each row's cohesion bound, NaN for eta_s (the monitoring one); a network
    whose root gathers drones (a split, a relocation) pulls with eta_s_gather instead.
    """
    n_rows = ptr.size - 1
    f_form = np.zeros((n_rows, 2))
    f_coh = np.zeros((n_rows, 2))
    stiffness = np.zeros(n_rows)
    # the orphan pull's exp(-1/dC) repeats (dC = C_max for every node beyond D_max): kept
    last_dc = math.nan
    last_exp = 0.0
    for i in range(n_rows):
        if is_root[i]:
            continue
        cix = centre[i, 0]
        ciy = centre[i, 1]
        c_i = cohesion[i]
        eta_s = bound[i] if math.isfinite(bound[i]) else p.eta_s
        # sums kept in registers, in list order (stored once: the same bits as += in place)
        form_x = form_y = gains = 0.0
        coh_x = coh_y = 0.0
        has_higher = False
        for k in range(ptr[i], ptr[i + 1]):
            j = idx[k]
            cjx = centre[j, 0]
            cjy = centre[j, 1]
            fx, fy, gain = formation_pair(
                cix, ciy, cjx, cjy, ids[i], ids[j], p.rho, p.eta_a, p.eta_r
            )
            form_x += fx
            form_y += fy
            gains += gain
            if cohesion[j] > c_i:
                has_higher = True
                hx, hy = cohesion_pair(cix, ciy, cjx, cjy, c_i, cohesion[j], eta_s)
                coh_x += hx
                coh_y += hy
        rx = root_centre[i, 0]
        ry = root_centre[i, 1]
        if not has_higher and math.isfinite(rx) and math.isfinite(ry):
            dc = p.c_max - c_i  # cohesion_pair toward the root, its exp reused when it repeats
            if dc > 0.0:
                if dc != last_dc:
                    last_dc = dc
                    last_exp = math.exp(-1.0 / dc)
                pull = eta_s * last_exp
                ux, uy, _ = unit(rx - cix, ry - ciy)
                coh_x += pull * ux
                coh_y += pull * uy
        f_form[i, 0] = form_x
        f_form[i, 1] = form_y
        stiffness[i] = gains
        f_coh[i, 0] = coh_x
        f_coh[i, 1] = coh_y
    return f_form, f_coh, stiffness
