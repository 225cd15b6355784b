"""One control period of the VF scheme for many rows (simulator) or one row (agent).

Both entry points run the same kernels in the same order; ``node_step`` just builds the
one-row problem from what a drone hears, so its answer is bit-for-bit the simulator's row
for the same situation (tests/unit/core/test_step.py proves it).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from swarmctl.core.forces import circle_force, cohesion_value, local_forces
from swarmctl.core.motion import clip_to_box, vf_motion
from swarmctl.core.network import neighbour_csr
from swarmctl.core.params import FieldBox, VFParams


class VFStep(NamedTuple):
    """Next state and the force terms that produced it (kept so a flight can be explained)."""

    pos: np.ndarray  # (n, 2) next drone positions, geofenced
    centre: np.ndarray  # (n, 2) next circle centres, geofenced
    f_circle: np.ndarray  # (n, 2) eq. (3)
    f_formation: np.ndarray  # (n, 2) sum of eq. (4) over neighbours
    f_cohesion: np.ndarray  # (n, 2) sum of eq. (5) over neighbours, plus the orphan pull


def vf_step(
    pos: np.ndarray,
    centre: np.ndarray,
    cohesion: np.ndarray,
    root_centre: np.ndarray,
    root_target: np.ndarray,
    is_root: np.ndarray,
    ids: np.ndarray,
    ptr: np.ndarray,
    idx: np.ndarray,
    t: float,
    params: VFParams,
    box: FieldBox,
) -> VFStep:
    """Eqs. (3)-(12) for the first ``ptr.size - 1`` rows; later rows are neighbours only.

    ``root_target`` is the relocation target of each row's root (NaN: none), as the
    root broadcasts it. Centres are kept R_circle inside the fence so that the circles
    stay inside it too.
    """
    n_rows = ptr.size - 1
    f_circle = circle_force(pos, centre, n_rows, t, params)
    f_form, f_coh, stiffness = local_forces(
        centre, cohesion, root_centre, is_root, ids, ptr, idx, params
    )
    pos_next, centre_next = vf_motion(
        pos,
        centre,
        f_circle,
        f_form + f_coh,
        stiffness,
        is_root,
        root_centre,
        root_target,
        params,
    )
    return VFStep(
        pos=clip_to_box(pos_next, box),
        centre=clip_to_box(centre_next, box, margin=params.r_circle),
        f_circle=f_circle,
        f_formation=f_form,
        f_cohesion=f_coh,
    )


def node_step(
    ids: np.ndarray,
    pos: np.ndarray,
    centre: np.ndarray,
    channel: np.ndarray,
    cohesion: np.ndarray,
    alive: np.ndarray,
    is_root: bool,
    root_centre: np.ndarray,
    root_target: np.ndarray,
    t: float,
    params: VFParams,
    box: FieldBox,
    r_comm: float,
) -> VFStep:
    """A drone's own step: row 0 is itself, rows 1.. everything it currently hears.

    Neighbours are selected here exactly as the simulator selects them (same channel,
    alive, within R_comm); rows of other channels or out of range are ignored, and so are
    rows that cannot be trusted: an echo of its own id, a second row of an id already
    seen (the first one counts), a non-finite position, centre or cohesion value. Row 0's
    cohesion value is recomputed from its own centre and its root's centre; the others'
    are the values they announced. Returns one-row arrays.
    """
    if not (np.isfinite(pos[0]).all() and np.isfinite(centre[0]).all()):
        raise ValueError("own position and centre must be finite")
    n = ids.shape[0]
    _, first = np.unique(ids, return_index=True)
    usable = np.zeros(n, dtype=np.bool_)
    usable[first] = True  # row 0 is the first row of its own id, so it is kept
    usable &= np.isfinite(pos).all(axis=1) & np.isfinite(centre).all(axis=1)
    usable &= np.isfinite(cohesion)
    alive = np.asarray(alive, dtype=np.bool_) & usable
    own_root = np.full((n, 2), np.nan)
    own_root[0] = root_centre
    roles = np.zeros(n, dtype=np.bool_)
    roles[0] = is_root
    cohesion = np.array(cohesion, dtype=np.float64)
    cohesion[0] = cohesion_value(centre[:1], own_root[:1], roles[:1], params.c_max, params.d_max)[0]
    own_target = np.full((1, 2), np.nan)
    own_target[0] = root_target
    ptr, idx = neighbour_csr(pos, channel, alive, ids, r_comm, 1)
    return vf_step(
        pos, centre, cohesion, own_root, own_target, roles, ids, ptr, idx, t, params, box
    )
