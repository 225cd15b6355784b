"""One control period of the VF scheme for many rows (simulator) or one row (agent).

Both entry points run the same kernels in the same order; ``node_step`` just builds the
one-row problem from what a drone hears, so its answer is bit-for-bit the simulator's row
for the same situation (tests/unit/core/test_step.py proves it).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from swarmctl.core.forces import circle_force, cohesion_value, local_forces
from swarmctl.core.lattice import (
    lattice_forces,
    lattice_spacing,
    root_site_targets,
    sight_range,
)
from swarmctl.core.motion import clip_bounds, clip_to_box, vf_motion
from swarmctl.core.network import neighbour_csr
from swarmctl.core.params import FieldBox, VFParams


class Rows(NamedTuple):
    """The scheme's inputs, one row per drone: the simulator's whole swarm, or one drone's
    neighbourhood (built by ``node_step`` from a ``Heard`` table)."""

    ids: np.ndarray  # (n,) node ids (ties are broken by id)
    pos: np.ndarray  # (n, 2) drone positions
    centre: np.ndarray  # (n, 2) circle centres
    cohesion: np.ndarray  # (n,) C(i), eq. (6)
    is_root: np.ndarray  # (n,) bool
    root_centre: np.ndarray  # (n, 2) the centre of each row's root (NaN: not known)
    root_target: np.ndarray  # (stepped rows, 2) its root's relocation target (NaN: none)
    bound: np.ndarray | None = None  # (stepped rows,) cohesion bound (NaN or None: eta_s)


class VFStep(NamedTuple):
    """Next state and the force terms that produced it (kept so a flight can be explained)."""

    pos: np.ndarray  # (n, 2) next drone positions, geofenced
    centre: np.ndarray  # (n, 2) next circle centres, geofenced
    f_circle: np.ndarray  # (n, 2) eq. (3)
    f_formation: np.ndarray  # (n, 2) sum of eq. (4) over neighbours
    f_cohesion: np.ndarray  # (n, 2) sum of eq. (5) over neighbours, plus the orphan pull


def vf_step(
    rows: Rows,
    ptr: np.ndarray,
    idx: np.ndarray,
    t: float,
    params: VFParams,
    box: FieldBox,
    sight: tuple[np.ndarray, np.ndarray] | None = None,
    lattice_age: float | None = None,
) -> VFStep:
    """Eqs. (3)-(12) for the first ``ptr.size - 1`` rows (``ptr``/``idx``: their neighbours,
    CSR); later rows are neighbours only. Centres are kept R_circle inside the fence so
    that the circles stay inside it too. The square lattice (``params.square``) also needs
    ``sight``: the same rows' neighbours within ``sight_range(params)``, whose sites they
    must know to pick a free one, and ``lattice_age``: how long ago the network's lattice
    began to form (default ``t``: the simulator's networks form at t = 0; an agent's root
    announces when its own began).
    """
    n_rows = ptr.size - 1
    moving, root_target = params, rows.root_target
    f_coh = np.zeros((n_rows, 2))
    if params.square:
        if sight is None:
            raise ValueError("the square lattice needs the neighbours in sight_range")
        fence = clip_bounds(box, params.r_circle)
        spacing = lattice_spacing(params, t if lattice_age is None else lattice_age)
        opening = spacing < params.rho
        if opening:  # nobody circles, the local step has the whole budget (core.lattice)
            moving = params._replace(r_circle=0.0, local_share=1.0, relocate_speed=params.s_max)
        f_form, stiffness = lattice_forces(
            rows.centre, rows.root_centre, rows.is_root, rows.ids, *sight, params, fence,
            spacing, sight_range(params),
        )  # fmt: skip
        root_target = root_site_targets(
            rows.root_centre[:n_rows], rows.is_root[:n_rows], rows.root_target, fence, opening
        )
    else:
        bound = np.full(n_rows, np.nan) if rows.bound is None else rows.bound
        f_form, f_coh, stiffness = local_forces(
            rows.centre, rows.cohesion, rows.root_centre, rows.is_root, rows.ids, ptr, idx,
            params, bound,
        )  # fmt: skip
    f_circle = circle_force(rows.pos, rows.centre, n_rows, t, moving)
    pos_next, centre_next = vf_motion(
        rows.pos, rows.centre, f_circle, f_form + f_coh, stiffness, rows.is_root,
        rows.root_centre, root_target, moving,
    )  # fmt: skip
    return VFStep(
        pos=clip_to_box(pos_next, box),
        centre=clip_to_box(centre_next, box, margin=params.r_circle),
        f_circle=f_circle,
        f_formation=f_form,
        f_cohesion=f_coh,
    )


class Heard(NamedTuple):
    """One drone's neighbour table: row 0 is the drone itself, rows 1.. every state it
    currently hears, as announced (row 0's cohesion is not read: it is recomputed)."""

    ids: np.ndarray  # (n,)
    pos: np.ndarray  # (n, 2)
    centre: np.ndarray  # (n, 2)
    channel: np.ndarray  # (n,)
    cohesion: np.ndarray  # (n,)
    alive: np.ndarray  # (n,) bool: the row counts in the network (its flags)


class OwnRole(NamedTuple):
    """The drone's place in its channel at this step."""

    is_root: bool
    root_centre: tuple[float, float]  # its root's centre (a root: its own)
    root_target: tuple[float, float] | None  # the relocation target, None: holding still
    lattice_age: float = math.inf  # s since its network's lattice began to form (coverage)
    cohesion_bound: float = math.nan  # while its root gathers: eta_s_gather (NaN: eta_s)


class NodeStep(NamedTuple):
    """One drone's step: where it goes, the terms behind it, and what the step used."""

    pos: np.ndarray  # (2,) next position, geofenced
    centre: np.ndarray  # (2,) next centre
    f_circle: np.ndarray  # (2,)
    f_formation: np.ndarray  # (2,)
    f_cohesion: np.ndarray  # (2,)
    cohesion: float  # its own C(i), as it announces it
    neighbours: int  # rows that counted: same channel, alive, trusted, within R_comm


def node_step(heard: Heard, own: OwnRole, t: float, params: VFParams, box: FieldBox) -> NodeStep:
    """A drone's own step over its neighbour table (row 0: itself).

    Neighbours are selected here exactly as the simulator selects them (same channel,
    alive, within R_comm); rows of other channels or out of range are ignored, and so are
    rows that cannot be trusted: an echo of its own id, a second row of an id already
    seen (the first one counts), a non-finite position, centre or cohesion value.
    """
    pos, centre = heard.pos, heard.centre
    if not (np.isfinite(pos[0]).all() and np.isfinite(centre[0]).all()):
        raise ValueError("own position and centre must be finite")
    n = heard.ids.shape[0]
    _, first = np.unique(heard.ids, return_index=True)
    usable = np.zeros(n, dtype=np.bool_)
    usable[first] = True  # row 0 is the first row of its own id, so it is kept
    usable &= np.isfinite(pos).all(axis=1) & np.isfinite(centre).all(axis=1)
    usable &= np.isfinite(heard.cohesion)
    alive = np.asarray(heard.alive, dtype=np.bool_) & usable
    root_centre = np.full((n, 2), np.nan)
    root_centre[0] = own.root_centre
    root_target = np.full((1, 2), np.nan)
    if own.root_target is not None:
        root_target[0] = own.root_target
    is_root = np.zeros(n, dtype=np.bool_)
    is_root[0] = own.is_root
    cohesion = np.array(heard.cohesion, dtype=np.float64)
    cohesion[0] = cohesion_value(
        centre[:1], root_centre[:1], is_root[:1], params.c_max, params.d_max
    )[0]
    ptr, idx = neighbour_csr(pos, heard.channel, alive, heard.ids, params.r_comm, 1)
    sight = None
    if params.square:
        sight = neighbour_csr(pos, heard.channel, alive, heard.ids, sight_range(params), 1)
    bound = np.array([own.cohesion_bound], dtype=np.float64)
    rows = Rows(heard.ids, pos, centre, cohesion, is_root, root_centre, root_target, bound)
    step = vf_step(rows, ptr, idx, t, params, box, sight, own.lattice_age)
    return NodeStep(
        pos=step.pos[0], centre=step.centre[0], f_circle=step.f_circle[0],
        f_formation=step.f_formation[0], f_cohesion=step.f_cohesion[0],
        cohesion=float(cohesion[0]), neighbours=int(ptr[1] - ptr[0]),
    )  # fmt: skip
