"""Neighbour search (SPEC section 3): CSR lists of the alive, same-key rows within a radius.

A cell list, linear in the rows and the pairs whatever the fleet size:

1. every present row gets a dense int64 code ordered by (key, cell column, cell row),
   cells ``radius`` wide, so all neighbours of a row lie in the 3 x 3 cells around it;
2. a stable counting (LSD radix) sort of the codes, one pass for a field of about as many
   cells as rows;
3. a sweep over half the 3 x 3 stencil (own cell forward, the cell above, the next
   column), so each unordered pair is looked at once;
4. two counting passes (by neighbour, then by row, neighbours visited in id order)
   that leave every list sorted by id without sorting any list. The visit order is the
   row order when ids increase with the row within every key (the simulator's layout,
   checked in O(n)); otherwise the rows are sorted by id once.

The lists are the same whatever the internal order (sorted by unique ids), so a drone's
``node_step`` and the simulator sum the forces in the same order.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_FAR = float(1 << 20)  # a row beyond this many cells from the origin is treated as absent
_CODE_LIMIT = float(1 << 62)  # codes (key, column, row) must fit in an int64


@njit(cache=True)
def _lower_bound(a: np.ndarray, x: int) -> int:
    """First index of sorted ``a`` whose value is >= x (numba's searchsorted is slower)."""
    lo = 0
    hi = a.size
    while lo < hi:
        mid = (lo + hi) >> 1
        if a[mid] < x:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(cache=True)
def _cell_codes(pos, key, alive, radius):
    """(rows, codes, column step, code bound, key ranks, rank count) of the present
    rows, in row order.

    Present: alive, at a finite position no more than 2^20 cells away (one stale record
    cannot break the search). code = (key rank * W + column) * H + row of the cell, with
    one spare cell on every side so the stencil of a column never reaches the next
    column or key. Key ranks are offsets from the smallest key, or dense ranks when the
    keys are too spread out for that.
    """
    n = pos.shape[0]
    rows = np.empty(n, dtype=np.int64)
    cx = np.empty(n, dtype=np.int64)
    cy = np.empty(n, dtype=np.int64)
    m = 0
    for i in range(n):
        fx = pos[i, 0] / radius
        fy = pos[i, 1] / radius
        if alive[i] and abs(fx) < _FAR and abs(fy) < _FAR:  # False for NaN too
            rows[m] = i
            cx[m] = math.floor(fx)
            cy[m] = math.floor(fy)
            m += 1
    code = np.empty(m, dtype=np.int64)
    if m == 0:
        return rows[:0], code, 1, 1, code, 0
    x0, x1, y0, y1 = cx[0], cx[0], cy[0], cy[0]
    k0 = k1 = key[rows[0]]
    for s in range(m):
        x0 = min(x0, cx[s])
        x1 = max(x1, cx[s])
        y0 = min(y0, cy[s])
        y1 = max(y1, cy[s])
        k0 = min(k0, key[rows[s]])
        k1 = max(k1, key[rows[s]])
    width = x1 - x0 + 3
    height = y1 - y0 + 3
    cells = float(width) * float(height)
    rank = np.empty(m, dtype=np.int64)
    if (float(k1) - float(k0) + 1.0) * cells < _CODE_LIMIT:
        for s in range(m):
            rank[s] = key[rows[s]] - k0
        n_ranks = k1 - k0 + 1
    else:  # fold arbitrary keys into dense ranks
        uniq = np.unique(key[rows[:m]])
        if float(uniq.size) * cells >= _CODE_LIMIT:
            raise ValueError("too many distinct neighbour keys")
        for s in range(m):
            rank[s] = _lower_bound(uniq, key[rows[s]])
        n_ranks = uniq.size
    for s in range(m):
        code[s] = (rank[s] * width + cx[s] - x0 + 1) * height + cy[s] - y0 + 1
    return rows[:m], code, height, n_ranks * width * height, rank, n_ranks


@njit(cache=True)
def _radix_sort(code, rows, bound):
    """Stable LSD counting sort of ``code`` (values in [0, bound)) carrying ``rows``.

    Digits of about log2(n) bits: one pass when there are about as many cells as rows,
    each pass O(n + 2^digit). Returns (sorted codes, rows in that order).
    """
    n = code.size
    bits = 1
    while (1 << bits) < bound:
        bits += 1
    per = 8
    while per < 20 and (1 << per) < n:
        per += 1
    passes = (bits + per - 1) // per
    digit = (bits + passes - 1) // passes
    mask = (1 << digit) - 1
    key = code.copy()
    val = rows.copy()
    key2 = np.empty(n, dtype=np.int64)
    val2 = np.empty(n, dtype=np.int64)
    start = np.empty(mask + 2, dtype=np.int64)
    for p in range(passes):
        shift = p * digit
        start[:] = 0
        for s in range(n):
            start[((key[s] >> shift) & mask) + 1] += 1
        for d in range(mask + 1):
            start[d + 1] += start[d]
        for s in range(n):
            d = (key[s] >> shift) & mask
            key2[start[d]] = key[s]
            val2[start[d]] = val[s]
            start[d] += 1
        key, key2 = key2, key
        val, val2 = val2, val
    return key, val


@njit(cache=True)
def _sweep(spos, scode, height, r2, pair_s, pair_q):
    """Unordered neighbour pairs as code-order positions s < q, each found once, over
    positions already in code order (candidates read from contiguous memory).

    The half stencil of the row at s, code c: c itself (later rows only) and c + 1, which
    follow s, then c + H - 1 .. c + H + 1, the next column, behind one monotone cursor.
    Appends are branch-free; past the buffers' end pairs are only counted. Returns the
    number of pairs.
    """
    n = scode.size
    m = 0
    q0 = 0
    for s in range(n):
        c = scode[s]
        m = _scan(spos, scode, s, s + 1, c + 1, r2, pair_s, pair_q, m)  # own cell, above
        lo = c + height - 1  # the next column
        while q0 < n and scode[q0] < lo:
            q0 += 1
        m = _scan(spos, scode, s, q0, lo + 2, r2, pair_s, pair_q, m)
    return m


@njit(cache=True, inline="always")
def _scan(spos, scode, s, q, last, r2, pair_s, pair_q, m):
    """Row s against the candidates from q while their code is at most ``last``: each
    pair within sqrt(r2) appended (branch-free) after the m found so far; the new m."""
    n = scode.size
    x = spos[s, 0]
    y = spos[s, 1]
    while q < n and scode[q] <= last:
        dx = x - spos[q, 0]
        dy = y - spos[q, 1]
        if m < pair_s.size:
            pair_s[m] = s
            pair_q[m] = q
        m += dx * dx + dy * dy <= r2
        q += 1
    return m


@njit(cache=True)
def _visit_order(rows, rank, n_ranks, ids, by_id):
    """The present rows in an order whose ids increase within every key: row order when
    ids already increase with the row within each key (the simulator's layout, checked in
    O(n)), else sorted by id. Lists filled in this order come out sorted by id."""
    if not by_id:
        return rows
    if n_ranks <= 2 * rows.size + 64:
        last = np.empty(n_ranks, dtype=ids.dtype)
        seen = np.zeros(n_ranks, dtype=np.bool_)
        follow = True
        for s in range(rows.size):
            r = rank[s]
            v = ids[rows[s]]
            if seen[r] and v <= last[r]:
                follow = False
                break
            seen[r] = True
            last[r] = v
        if follow:
            return rows
    return rows[np.argsort(ids[rows], kind="mergesort")]


@njit(cache=True)
def _row_lists(pair_s, pair_q, m, order, n, n_rows, visit):
    """CSR (ptr, idx) of the first ``n_rows`` rows from m pairs of code-order positions
    (turned into rows in place), each list in ``visit`` order.

    Two counting passes: every entry (row -> neighbour) is bucketed by its neighbour,
    then the buckets are read in visit order and each neighbour appended to its entry's
    row, so every list comes out in visit order without a sort.
    """
    per_nb = np.zeros(n + 1, dtype=np.int64)
    for k in range(m):  # positions to rows, in place, and the buckets' sizes
        a = order[pair_s[k]]
        b = order[pair_q[k]]
        pair_s[k] = a
        pair_q[k] = b
        if a < n_rows:
            per_nb[b + 1] += 1
        if b < n_rows:
            per_nb[a + 1] += 1
    for j in range(n):
        per_nb[j + 1] += per_nb[j]
    per_row = per_nb  # the lists' lengths: the same counts when every row is stepped
    if n_rows < n:
        per_row = np.zeros(n_rows + 1, dtype=np.int64)
        for k in range(m):
            a = pair_s[k]
            b = pair_q[k]
            if a < n_rows:
                per_row[a + 1] += 1
            if b < n_rows:
                per_row[b + 1] += 1
        for i in range(n_rows):
            per_row[i + 1] += per_row[i]
    by_nb = np.empty(per_nb[n], dtype=np.int32)  # the row of each entry, by neighbour
    fill = per_nb[:-1].copy()
    for k in range(m):
        a = pair_s[k]
        b = pair_q[k]
        if a < n_rows:
            by_nb[fill[b]] = a
            fill[b] += 1
        if b < n_rows:
            by_nb[fill[a]] = b
            fill[a] += 1
    idx = np.empty(per_row[n_rows], dtype=np.int64)
    fill = per_row[:-1].copy()
    for j in visit:
        for k in range(per_nb[j], per_nb[j + 1]):
            i = by_nb[k]
            idx[fill[i]] = j
            fill[i] += 1
    return per_row, idx


@njit(cache=True)
def _neighbour_lists(pos, key, alive, ids, radius, n_rows, by_id):
    """The whole search in one compiled call (see the module docstring)."""
    rows, code, height, bound, rank, n_ranks = _cell_codes(pos, key, alive, radius)
    visit = _visit_order(rows, rank, n_ranks, ids, by_id)
    scode, order = _radix_sort(code, rows, bound)
    spos = np.empty((order.size, 2))
    for s in range(order.size):
        spos[s, 0] = pos[order[s], 0]
        spos[s, 1] = pos[order[s], 1]
    r2 = radius * radius
    # room for a spread-out swarm (a handful of pairs per row); a crowd is counted, rerun
    capacity = 4 * order.size + 16
    pair_s = np.empty(capacity, dtype=np.int32)  # int32 halves the passes' memory traffic
    pair_q = np.empty(capacity, dtype=np.int32)
    m = _sweep(spos, scode, height, r2, pair_s, pair_q)
    if m > capacity:
        pair_s = np.empty(m, dtype=np.int32)
        pair_q = np.empty(m, dtype=np.int32)
        m = _sweep(spos, scode, height, r2, pair_s, pair_q)
    return _row_lists(pair_s, pair_q, m, order, pos.shape[0], n_rows, visit)


def neighbour_csr(
    pos: np.ndarray,
    key: np.ndarray,
    alive: np.ndarray,
    ids: np.ndarray,
    radius: float,
    n_rows: int,
    by_id: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Neighbour lists of the first ``n_rows`` rows among all rows, as CSR (ptr, idx).

    j is a neighbour of i when i != j, both alive (and at a finite position),
    key[i] == key[j] and |p_i - p_j|^2 <= radius^2. Each list is sorted by ``ids`` so
    that force sums are taken in one fixed order by the simulator and by a single drone
    alike (ids must be unique among the rows that can be neighbours). ``by_id=False``
    leaves the lists in row order whatever the ids, for graphs used only for their
    connectivity.
    """
    if not 0.0 < radius < math.inf:
        raise ValueError(f"neighbour radius must be positive, got {radius}")
    if not 0 <= n_rows <= pos.shape[0]:
        raise ValueError(f"n_rows {n_rows} outside 0..{pos.shape[0]}")
    if pos.shape[0] >= 2**31:
        raise ValueError("neighbour search is limited to 2^31 rows")
    key = np.asarray(key, dtype=np.int64)
    return _neighbour_lists(pos, key, alive, ids, float(radius), n_rows, by_id)
