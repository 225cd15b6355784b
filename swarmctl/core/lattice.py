"""Coverage mode's formation (SPEC 11): a square lattice of circle centres, one drone per
site, axes along the swarm frame's x and y (shared by the fleet, so all agree on one
lattice), spacing rho_c = (1 - margin) R_comm. Only the links along the axes must hold.

How a network gets there from the 500 m deployment square, fast and connected:

- **The net opens.** The spacing starts at the deployment's own (``spread_from``), holds
  for ``spread_hold`` seconds, then grows by ``spread_rate`` to rho_c, the lattice scaling
  about the middle of the fence: a compact net forms where the drones are and opens like
  a net, every link shorter than rho_c all along. While it opens nobody circles and the
  local step has the whole S_max budget (in step for all, so drone distances stay centre
  distances); when it is open every drone starts circling at once, in phase.
- **Sites are shared.** While the net opens, the drones a drone sees share the sites around
  it greedily, nearest pair first: neighbours, who see nearly the same crowd and sites,
  compute nearly the same sharing, so the compact net forms with little contention.
  Once open, a drone keeps its site while no neighbour sits on it with a better claim
  (nearer, or as near with a lower id),
  steps into a free site nearer its root, and when crowded out takes a free site it sees,
  or else walks out and round the rim of the block until it finds one.
- **The block centres on its root.** Sites are ranked by square rings around the root's
  site, so a network settles as a square block around its root, clipped by the fence. A
  root with no relocation target takes its centre to the middle of the fence, the field
  the network is there to cover (a block anchored anywhere else would lose a row or a
  column of the field); once open, the lattice is anchored at the root's centre, so a
  root on its way to a target carries its block with it (``follow_root``).

Sites are judged where they will be once the net is open, so the compact net already has
the shape of the open one. Pure and compiled, like ``forces``: no clock, no RNG.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from swarmctl.core.forces import COINCIDENT_M
from swarmctl.core.params import VFParams

Fence = tuple[float, float, float, float]
"""(x_min, y_min, x_max, y_max) that circle centres must stay within."""

REACH = 5
"""At most this many lattice steps away (per axis) a drone looks for a site; fewer when
its sight does not reach that far."""


def lattice_spacing(params: VFParams, t: float) -> float:
    """The lattice spacing at time t: ``spread_from`` until ``spread_hold``, then growing
    by ``spread_rate`` up to rho (rho at once when the rate is 0)."""
    if params.spread_rate <= 0.0 or not params.spread_from < params.rho:
        return params.rho
    opened = params.spread_rate * max(t - params.spread_hold, 0.0)
    return min(params.rho, params.spread_from + opened)


def is_opening(params: VFParams, lattice_age: float) -> bool:
    """Is a square lattice this old still opening (nobody circles yet)?"""
    return params.square and lattice_spacing(params, lattice_age) < params.rho


def sight_range(params: VFParams) -> float:
    """How far a drone must know its network's states to judge the sites next to its own
    along the axes, and those on the diagonals once it sits near its own site: two lattice
    steps (on drone positions, which in step equal centres plus one shared offset).
    Farther than R_comm: these states reach it over the mesh, as the agent's gossip cells
    deliver them."""
    return 2.0 * params.rho


@njit(cache=True)
def fence_middle(fence: Fence) -> tuple[float, float]:
    return 0.5 * (fence[0] + fence[2]), 0.5 * (fence[1] + fence[3])


def root_site_targets(
    centre: np.ndarray, is_root: np.ndarray, target: np.ndarray, fence: Fence, opening: bool
) -> np.ndarray:
    """Where roots take their centres: to their relocation target, or with none to the
    middle of the fence, the field the network is there to cover (its block centres on
    its root). ``centre``/``is_root``/``target``: the rows' roots' centres, whether the row
    is a root, and its root's target. Members get the same point, so ``follow_root``
    carries them along. While the net opens, every root goes to the middle (at up to
    S_max: nobody circles) and members follow nobody, their sites scaling about the
    middle; a relocation ordered meanwhile waits until the net is open, then carries the
    whole block."""
    heard = np.isfinite(centre).all(axis=1)
    if opening:
        out, idle = np.full_like(target, np.nan), is_root & heard
    else:
        out, idle = target.copy(), heard & ~np.isfinite(target).all(axis=1)
    out[idle] = fence_middle(fence)
    return out


@njit(cache=True)
def _better_claims(
    centre: np.ndarray,
    ids: np.ndarray,
    ptr: np.ndarray,
    idx: np.ndarray,
    i: int,
    ax: float,
    ay: float,
    rho: float,
    kx: float,
    ky: float,
    reach: int,
    claims: np.ndarray,
) -> None:
    """claims[reach + mx, reach + my]: how many neighbours of i sit on site (kx + mx,
    ky + my) (steps from the anchor ax, ay) with a better claim to it than i: nearer to
    it, or as near with a lower id. One pass over the neighbours for the whole window."""
    claims[:, :] = 0
    for k in range(ptr[i], ptr[i + 1]):
        j = idx[k]
        fx = (centre[j, 0] - ax) / rho
        fy = (centre[j, 1] - ay) / rho
        if not (abs(fx - kx) <= reach + 1.0 and abs(fy - ky) <= reach + 1.0):
            continue  # far off the window (or absurd: rounding it could overflow an int)
        sx = round(fx)
        sy = round(fy)
        mx = sx - kx
        my = sy - ky
        if abs(mx) > reach or abs(my) > reach:
            continue
        qx = ax + sx * rho
        qy = ay + sy * rho
        d_i = (centre[i, 0] - qx) ** 2 + (centre[i, 1] - qy) ** 2
        d_j = (centre[j, 0] - qx) ** 2 + (centre[j, 1] - qy) ** 2
        if d_j < d_i or (d_j == d_i and ids[j] < ids[i]):
            claims[int(mx) + reach, int(my) + reach] += 1


@njit(cache=True)
def _rank(sx: float, sy: float, root_x: float, root_y: float) -> float:
    """Nearness of site (sx, sy) to the root's site: by square rings, then by distance,
    so a network settles as a square block, the shape of a field."""
    ux = sx - root_x
    uy = sy - root_y
    return 1000.0 * max(abs(ux), abs(uy)) + ux * ux + uy * uy


@njit(cache=True)
def _inside(fence: Fence, ax: float, ay: float, rho_open: float, sx: float, sy: float) -> bool:
    """Is site (sx, sy) inside the fence once the net is open?"""
    x = ax + sx * rho_open
    y = ay + sy * rho_open
    return fence[0] <= x <= fence[2] and fence[1] <= y <= fence[3]


@njit(cache=True)
def _window(
    kx: float, ky: float, reach: int, own: bool, root_x: float, root_y: float,
    ax: float, ay: float, rho_open: float, fence: Fence, site_x: np.ndarray, site_y: np.ndarray,
) -> int:
    """The sites within ``reach`` steps of (kx, ky) a member may take: inside the fence
    once the net is open, not the root's, and (``own`` False) not (kx, ky) itself.
    Writes their steps into ``site_x``, ``site_y`` (at least (2 reach + 1)^2 long) in
    one fixed order and returns how many."""
    n = 0
    for mx in range(-reach, reach + 1):
        for my in range(-reach, reach + 1):
            sx = kx + mx
            sy = ky + my
            if (mx == 0 and my == 0 and not own) or (sx == root_x and sy == root_y):
                continue
            if _inside(fence, ax, ay, rho_open, sx, sy):
                site_x[n] = sx
                site_y[n] = sy
                n += 1
    return n


@njit(cache=True)
def _shared_site(
    centre: np.ndarray,
    ptr: np.ndarray,
    idx: np.ndarray,
    i: int,
    ax: float,
    ay: float,
    rho: float,
    rho_open: float,
    reach: int,
    root_x: float,
    root_y: float,
    rx: float,
    ry: float,
    fence: Fence,
) -> tuple[float, float, bool]:
    """The site drone i gets when the members it sees (the root keeps its own) share the
    sites within ``reach`` of it greedily, nearest pair first. Returns (sx, sy, got one)."""
    kx = round((centre[i, 0] - ax) / rho)
    ky = round((centre[i, 1] - ay) / rho)
    width = 2 * reach + 1
    site_x = np.empty(width * width)
    site_y = np.empty(width * width)
    n_sites = _window(kx, ky, reach, True, root_x, root_y, ax, ay, rho_open, fence, site_x, site_y)
    if n_sites == 0:  # no site of the open net within reach: nothing to share here
        return kx, ky, False
    members = np.empty(ptr[i + 1] - ptr[i] + 1, dtype=np.int64)
    members[0] = i
    n_members = 1
    near = ((reach + 1) * rho) ** 2  # farther members rarely reach these sites first
    for k in range(ptr[i], ptr[i + 1]):
        j = idx[k]
        if abs(centre[j, 0] - rx) + abs(centre[j, 1] - ry) <= COINCIDENT_M:
            continue  # the root
        if (centre[j, 0] - centre[i, 0]) ** 2 + (centre[j, 1] - centre[i, 1]) ** 2 <= near:
            members[n_members] = j
            n_members += 1
    cost = np.empty(n_members * n_sites)
    for m in range(n_members):
        for q in range(n_sites):
            dx = ax + site_x[q] * rho - centre[members[m], 0]
            dy = ay + site_y[q] * rho - centre[members[m], 1]
            cost[m * n_sites + q] = dx * dx + dy * dy
    # the others can take at most n_members - 1 sites before i: i is served by the cost
    # of its n_members-th nearest site, and dearer pairs cannot change its share. Greedy
    # decisions on pairs up to a cost never depend on dearer pairs, so the pairs are taken
    # in bands up to i's 1st, 2nd, 4th, ... nearest site: i is usually served in the first
    # ones, and the order (cost, then member, then site) is the one a full sort gives.
    own = np.sort(cost[:n_sites])
    last = min(n_members, n_sites) - 1
    member_done = np.zeros(n_members, dtype=np.bool_)
    site_done = np.zeros(n_sites, dtype=np.bool_)
    low = -math.inf
    rank = 0
    while True:
        high = own[min(rank, last)]
        band = np.flatnonzero((cost > low) & (cost <= high))
        for pair in band[np.argsort(cost[band], kind="mergesort")]:  # ties: member, site
            m = pair // n_sites
            q = pair % n_sites
            if member_done[m] or site_done[q]:
                continue
            if m == 0:
                return site_x[q], site_y[q], True
            member_done[m] = True
            site_done[q] = True
        if rank >= last:
            return kx, ky, False
        low = high
        rank = 2 * rank + 1


@njit(cache=True)
def _rim_step(
    kx: float,
    ky: float,
    ax: float,
    ay: float,
    rho_open: float,
    root_x: float,
    root_y: float,
    fence: Fence,
) -> tuple[float, float]:
    """The next site of a drone with no free site in sight: one step straight out from
    the root while that stays inside the fence, else one step counter-clockwise around
    it along the fence (or, far outside it, the nearest site inside). Members step inward
    into vacancies, which so move out to the rim, where a drone going round finds every
    one of them."""
    ux = kx - root_x
    uy = ky - root_y
    out_x, out_y, out_dot = 0.0, 0.0, 0.0
    round_x, round_y, round_dot = 0.0, 0.0, -math.inf
    for dx, dy in ((1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0)):
        inside = _inside(fence, ax, ay, rho_open, kx + dx, ky + dy)
        dot = dx * ux + dy * uy
        if dot > out_dot + 1e-9:  # the most outward step, fenced or not
            out_x, out_y, out_dot = (dx, dy, dot) if inside else (0.0, 0.0, dot)
        tangent = dy * ux - dx * uy
        if inside and tangent > round_dot:
            round_x, round_y, round_dot = dx, dy, tangent
    if out_x != 0.0 or out_y != 0.0:
        return kx + out_x, ky + out_y
    if round_dot > -math.inf:
        return kx + round_x, ky + round_y
    # not even a neighbouring site inside the fence: the nearest site that is
    lo_x = math.ceil((fence[0] - ax) / rho_open)
    hi_x = math.floor((fence[2] - ax) / rho_open)
    lo_y = math.ceil((fence[1] - ay) / rho_open)
    hi_y = math.floor((fence[3] - ay) / rho_open)
    return min(max(kx, lo_x), hi_x), min(max(ky, lo_y), hi_y)


@njit(cache=True)
def lattice_forces(
    centre: np.ndarray,
    root_centre: np.ndarray,
    is_root: np.ndarray,
    ids: np.ndarray,
    ptr: np.ndarray,
    idx: np.ndarray,
    p: VFParams,
    fence: Fence,
    rho: float,
    sight: float,
):
    """The formation force of coverage mode: eta_a (site - c_i) toward each monitor's
    site (module docstring), and its gain, the stiffness the motion's no-overshoot cap
    uses, so a centre arrives on its site and stays. ``rho``: the spacing now; ``ptr``,
    ``idx``: the neighbours within ``sight`` (same channel, alive).
    """
    n_rows = ptr.size - 1
    force = np.zeros((n_rows, 2))
    stiffness = np.zeros(n_rows)
    judge = sight - 0.5 * rho  # a farther site could hide a nearly settled occupant
    reach = min(REACH, int(judge // rho))
    width = 2 * reach + 1
    free_x = np.empty(width * width)
    free_y = np.empty(width * width)
    free_d = np.empty(width * width)
    claims = np.zeros((width, width), dtype=np.int64)
    site_x = np.empty(width * width)
    site_y = np.empty(width * width)
    opening = rho < p.rho
    mid_x, mid_y = fence_middle(fence)
    for i in range(n_rows):
        rx = root_centre[i, 0]
        ry = root_centre[i, 1]
        if is_root[i] or not (math.isfinite(rx) and math.isfinite(ry)):
            continue
        ax, ay = (mid_x, mid_y) if opening else (rx, ry)
        root_x = round((rx - ax) / rho)
        root_y = round((ry - ay) / rho)
        kx = round((centre[i, 0] - ax) / rho)
        ky = round((centre[i, 1] - ay) / rho)
        best_x, best_y = kx, ky
        if opening:
            sx, sy, got = _shared_site(
                centre, ptr, idx, i, ax, ay, rho, p.rho, reach, root_x, root_y, rx, ry, fence
            )
            if got:
                best_x, best_y = sx, sy
            else:
                best_x, best_y = _rim_step(kx, ky, ax, ay, p.rho, root_x, root_y, fence)
        else:
            _better_claims(centre, ids, ptr, idx, i, ax, ay, rho, kx, ky, reach, claims)
            behind = claims[reach, reach]
            if (kx == root_x and ky == root_y) or not _inside(fence, ax, ay, p.rho, kx, ky):
                behind = max(behind, 1)  # the root's site or one outside: no site of its own
            own_rank = _rank(kx, ky, root_x, root_y)
            n_free = 0
            best_d = math.inf
            n_sites = _window(
                kx, ky, reach, False, root_x, root_y, ax, ay, p.rho, fence, site_x, site_y
            )
            for q in range(n_sites):
                sx = site_x[q]
                sy = site_y[q]
                d = math.hypot(ax + sx * rho - centre[i, 0], ay + sy * rho - centre[i, 1])
                if d > judge or claims[int(sx - kx) + reach, int(sy - ky) + reach] > 0:
                    continue
                if behind == 0:  # on its own site: only a nearer one to the root, nearest
                    if _rank(sx, sy, root_x, root_y) < own_rank and d < best_d:
                        best_x, best_y, best_d = sx, sy, d
                else:
                    free_x[n_free] = sx
                    free_y[n_free] = sy
                    free_d[n_free] = d
                    n_free += 1
            if behind > 0 and n_free > 0:  # crowded out: the behind-th nearest free site
                f = np.argsort(free_d[:n_free])[min(behind, n_free) - 1]
                best_x, best_y = free_x[f], free_y[f]
            elif behind > 0:  # and no free site in sight: out, then round the rim
                best_x, best_y = _rim_step(kx, ky, ax, ay, p.rho, root_x, root_y, fence)
        force[i, 0] = p.eta_a * (ax + best_x * rho - centre[i, 0])
        force[i, 1] = p.eta_a * (ay + best_y * rho - centre[i, 1])
        stiffness[i] = p.eta_a
    return force, stiffness
