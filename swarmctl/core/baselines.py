"""Baselines of the paper's evaluation (SPEC section 9): random walks and VirFID.

Random numbers come in as arrays drawn by the caller's generator: the core has no RNG.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from swarmctl.core.forces import formation_pair, unit
from swarmctl.core.motion import clip_to_box, force_step_length
from swarmctl.core.params import FieldBox


def _reflect(values: np.ndarray, lo: float, hi: float) -> tuple[np.ndarray, np.ndarray]:
    """Mirror coordinates that left [lo, hi] back inside; also report which ones bounced."""
    below = values < lo
    above = values > hi
    values = np.where(below, 2 * lo - values, np.where(above, 2 * hi - values, values))
    return np.clip(values, lo, hi), below | above


def _walk(
    pos: np.ndarray, heading: np.ndarray, step_m: float, box: FieldBox
) -> tuple[np.ndarray, np.ndarray]:
    """Move every row step_m along its heading, reflecting at the box; return new headings."""
    x, bounced_x = _reflect(pos[:, 0] + step_m * np.cos(heading), box.x_min, box.x_max)
    y, bounced_y = _reflect(pos[:, 1] + step_m * np.sin(heading), box.y_min, box.y_max)
    heading = np.where(bounced_x, math.pi - heading, heading)
    heading = np.where(bounced_y, -heading, heading)
    return np.column_stack([x, y]), np.mod(heading, 2 * math.pi)


def random_walk_step(
    pos: np.ndarray, new_heading: np.ndarray, step_m: float, box: FieldBox
) -> np.ndarray:
    """RW: a fresh uniformly random heading every period, S_uav dT_m along it, reflecting."""
    return _walk(pos, new_heading, step_m, box)[0]


def correlated_walk_step(
    pos: np.ndarray, heading: np.ndarray, turn: np.ndarray, step_m: float, box: FieldBox
) -> tuple[np.ndarray, np.ndarray]:
    """rw-correlated: keep the heading up to a small random ``turn``, bounce off the walls."""
    return _walk(pos, heading + turn, step_m, box)


@njit(cache=True)
def virfid_forces(
    pos: np.ndarray,
    ids: np.ndarray,
    ptr: np.ndarray,
    idx: np.ndarray,
    rho: float,
    eta_a: float,
    eta_r: float,
) -> np.ndarray:
    """VirFID's formation force, eq. (1): eq. (4)'s law on drone positions, no circle.

    Returns (force, stiffness), the stiffness as in ``forces.local_forces``.
    """
    n_rows = ptr.size - 1
    out = np.zeros((n_rows, 2))
    stiffness = np.zeros(n_rows)
    for i in range(n_rows):
        for k in range(ptr[i], ptr[i + 1]):
            j = idx[k]
            fx, fy, gain = formation_pair(
                pos[i, 0], pos[i, 1], pos[j, 0], pos[j, 1], ids[i], ids[j], rho, eta_a, eta_r
            )
            out[i, 0] += fx
            out[i, 1] += fy
            stiffness[i] += gain
    return out, stiffness


@njit(cache=True)
def _force_to_step(
    force: np.ndarray, stiffness: np.ndarray, max_step: float, damped: bool
) -> np.ndarray:
    out = np.empty_like(force)
    for i in range(force.shape[0]):
        ux, uy, f = unit(force[i, 0], force[i, 1])
        d = force_step_length(f, max_step, stiffness[i], damped)
        out[i, 0] = ux * d
        out[i, 1] = uy * d
    return out


def virfid_step(
    pos: np.ndarray,
    force: np.ndarray,
    stiffness: np.ndarray,
    s_max: float,
    dt: float,
    box: FieldBox,
    damped: bool,
) -> np.ndarray:
    """Move along the formation force with eq. (10)'s saturating law, using the whole
    S_max dT_m budget (VirFID does not circle, so nothing else claims the other half),
    with the same optional no-overshoot cap as VF (``motion.vf_motion``)."""
    return clip_to_box(pos + _force_to_step(force, stiffness, s_max * dt, damped), box)
