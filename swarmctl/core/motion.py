"""From force to motion, eqs. (9)-(12), plus the geofence (SPEC sections 5-6).

A node never moves more than S_max * dT_m per period: the circle part is capped at half of
it by eq. (9), the local part approaches the other half by eq. (10), and a root moving
toward a relocation target is capped at the same half. (``local_share`` gives the local
part the whole budget instead, for coverage mode's opening net, when nobody circles.)
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from swarmctl.core.forces import unit
from swarmctl.core.params import FieldBox, VFParams


@njit(cache=True)
def force_step_length(force_norm: float, budget: float, stiffness: float, damped: bool) -> float:
    """Eq. (10): Dist = budget * exp(-1 / |F|) (0 for no force), the budget being
    S_max dT_m / 2 for VF's local part; with ``damped``, never more than |F| / stiffness,
    the distance at which the linearised formation force would vanish."""
    if not force_norm > 0.0:
        return 0.0
    dist = budget * math.exp(-1.0 / force_norm)
    if damped and stiffness > 0.0:
        dist = min(dist, force_norm / stiffness)
    return dist


@njit(cache=True)
def root_step(cx: float, cy: float, tx: float, ty: float, p: VFParams) -> tuple[float, float]:
    """A root centre's move this period: straight toward its target (NaN: none) by
    min(remaining, relocate_speed dT_m, local_share S_max dT_m)."""
    if not (math.isfinite(tx) and math.isfinite(ty) and math.isfinite(cx) and math.isfinite(cy)):
        return 0.0, 0.0
    ux, uy, remaining = unit(tx - cx, ty - cy)
    step = min(remaining, p.relocate_speed * p.dt, p.local_share * p.s_max * p.dt)
    return ux * step, uy * step


@njit(cache=True, error_model="numpy")
def unit_rows(xy: np.ndarray):
    """``unit`` of every row of an (n, 2) array, as (ux, uy, norm) arrays.

    One branch-free loop over the flat array, so it compiles to SIMD square roots and
    divisions: the same IEEE operations as ``unit``, hence the same bits, several times
    faster. (error_model="numpy": the division by a zero norm is computed, then
    discarded by the select, instead of raising.)
    """
    flat = np.ascontiguousarray(xy).reshape(-1)
    n = flat.size // 2
    ux = np.empty(n)
    uy = np.empty(n)
    norm = np.empty(n)
    for i in range(n):
        x = flat[2 * i]
        y = flat[2 * i + 1]
        d = math.sqrt(x * x + y * y)
        ok = (d > 0.0) & (d < math.inf)
        ux[i] = x / d if ok else 0.0
        uy[i] = y / d if ok else 0.0
        norm[i] = d if ok else 0.0
    return ux, uy, norm


@njit(cache=True)
def vf_motion(
    pos: np.ndarray,
    centre: np.ndarray,
    f_circle: np.ndarray,
    f_local: np.ndarray,
    stiffness: np.ndarray,
    is_root: np.ndarray,
    root_centre: np.ndarray,
    root_target: np.ndarray,
    p: VFParams,
):
    """Eqs. (9), (11), (12) and the root rule: next positions and next centres.

    A root's centre holds still unless it has a relocation target (``root_target`` of a
    root row is its own target). Monitors move centre and drone by u(F^L) Dist_L; with
    ``follow_root`` they add their root's step, computed from the root's broadcast centre
    and target, and the sum is capped at local_share S_max dT_m (eq. 10: S_max dT_m / 2).
    The drone adds u(F^C) Dist_C.
    With ``damped``, Dist_L never exceeds |F^L| / stiffness, the distance at which the
    linearised formation force would vanish: a step never jumps past the equilibrium, so
    a stiff lattice does not chatter (docs/paper.md, "Deviations").
    """
    n_rows = f_circle.shape[0]
    half = 0.5 * p.s_max * p.dt
    local = p.local_share * p.s_max * p.dt  # the local part's budget: half, by eq. (10)
    pos_next = np.empty((n_rows, 2))
    centre_next = np.empty((n_rows, 2))
    circle_x, circle_y, circle_norm = unit_rows(f_circle)
    local_x, local_y, local_norm = unit_rows(f_local[:n_rows])
    for i in range(n_rows):
        ucx = circle_x[i]
        ucy = circle_y[i]
        dist_c = min(p.eta_d * circle_norm[i] * p.dt, half)
        if is_root[i]:
            mx, my = root_step(centre[i, 0], centre[i, 1], root_target[i, 0], root_target[i, 1], p)
        else:
            dist_l = force_step_length(local_norm[i], local, stiffness[i], p.damped)
            mx = local_x[i] * dist_l
            my = local_y[i] * dist_l
            if p.follow_root:
                dx, dy = root_step(
                    root_centre[i, 0], root_centre[i, 1], root_target[i, 0], root_target[i, 1], p
                )
                mx += dx
                my += dy
                norm = math.sqrt(mx * mx + my * my)
                if norm > local:
                    mx *= local / norm
                    my *= local / norm
        pos_next[i, 0] = pos[i, 0] + ucx * dist_c + mx
        pos_next[i, 1] = pos[i, 1] + ucy * dist_c + my
        centre_next[i, 0] = centre[i, 0] + mx
        centre_next[i, 1] = centre[i, 1] + my
    return pos_next, centre_next


@njit(cache=True)
def _clip(xy: np.ndarray, lo_x: float, lo_y: float, hi_x: float, hi_y: float) -> np.ndarray:
    out = np.empty_like(xy)
    for i in range(xy.shape[0]):
        out[i, 0] = min(max(xy[i, 0], lo_x), hi_x)
        out[i, 1] = min(max(xy[i, 1], lo_y), hi_y)
    return out


def clip_bounds(box: FieldBox, margin: float = 0.0) -> tuple[float, float, float, float]:
    """(x_min, y_min, x_max, y_max) of the box shrunk by ``margin``; a margin wider than
    the box collapses that axis to its middle line."""
    mid_x = 0.5 * (box.x_min + box.x_max)
    mid_y = 0.5 * (box.y_min + box.y_max)
    return (
        min(box.x_min + margin, mid_x),
        min(box.y_min + margin, mid_y),
        max(box.x_max - margin, mid_x),
        max(box.y_max - margin, mid_y),
    )


def clip_to_box(xy: np.ndarray, box: FieldBox, margin: float = 0.0) -> np.ndarray:
    """Geofence: clip points into the box shrunk by ``margin`` (projection, never expands).

    Projection onto a convex set is non-expansive, so clipping a step that starts inside
    the fence never lengthens it: the S_max bound survives the geofence.
    """
    return _clip(np.asarray(xy, dtype=np.float64), *clip_bounds(box, margin))
