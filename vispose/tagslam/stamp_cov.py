"""Per-stamp marginal covariances of a solved tag-SLAM graph (:func:`stamp_marginals`), for
:mod:`vispose.tagslam.covariance` (both front-ends), and the graph helpers they share.

A stamp's own variables (its ``x``, the ``y`` of its estimated cameras, its moving bodies' ``d``,
``r``, ``v``) touch the map (corners, extrinsics) and, through odometry, the stamps next to it. With
``A`` the information of all stamps' own variables, ``B`` their coupling to the map variables
they touch and ``S`` those map variables' joint marginal covariance (one
``jointMarginalCovariance``), the stamps' joint marginal is exactly ``A^-1 + A^-1 B S B^T A^-1``:

* where no factor ties two stamps, ``A`` is block-diagonal: each stamp's block in one vectorized
  pass over chunks of stamps (test_13: 384 corners, 0.7 s CPU; one Bayes-tree query per stamp
  took 30 s for 3,000 stamps);
* stamps tied by odometry (a body's ``odom_topic``, fake odometry, a moving body's odometry) form
  runs along which ``A`` is block tridiagonal (groups of consecutive stamps: one stamp a group
  along an odometry chain): the diagonal blocks of ``A^-1`` by the Rauch-Tung-Striebel
  recursion, the map's share as the rows of ``A^-1 (B L)`` (``S = L L^T``) by forward and back
  substitution in the same factorization. Equal to ``gtsam.Marginals``' per-key queries to 1e-7
  relative on TagSLAM's test_11 (4,500 stamps in one odometry chain) and test_21
  (tests/vispose/tagslam/test_bag_odometry_sigma_exact.py: a toy graph whose ties skip stamps).
  Cost of all covariances (``rig_covariances``, CPU, same run against the covariance given the
  map): test_11 0.85-0.96 s against 0.53-0.74 s (the whole run 2.6 s), test_21 0.54-0.57 against
  0.36-0.52 s; test_13 (no ties) unchanged, 2.30-2.32 s against 2.30-2.38 s, the same figures.

Where the solver damped a loosely held direction there is no ``gtsam.Marginals``; S then comes
from ``H`` itself (:func:`_schur_map_marginal`) where that is small enough, else (test_20: 3,001
stamps tied by fake odometry over ~3,000 map columns) the stamps get the covariance given the map
(now along their chain: 33 % wider than the one given the neighbours too; 3.55 s against 3.18 s),
a lower bound, said so.

A run whose group would be over :data:`MAX_GROUP_DIMS` (ties that skip far along the stamps)
gets each stamp's covariance given everything else, a lower bound, said so.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from vispose.tagslam.problem import NCAM, NMOV


def whitened_jacobian(graph: Any, result: Any) -> tuple[Any, dict[int, int]]:
    """The whitened sparse Jacobian (scipy CSC) of ``graph`` linearized at ``result``, and the
    first column of each variable (keys in sorted order, 6 columns a pose, 3 a point)."""
    from scipy import sparse

    keys = sorted(int(k) for k in result.keys())
    dims = [6 if is_pose(k) else 3 for k in keys]
    start = dict(zip(keys, np.concatenate([[0], np.cumsum(dims)[:-1]]).astype(np.int64).tolist()))
    trip = np.asarray(graph.linearize(result).sparseJacobian_())
    rows, cols, vals = trip[0].astype(np.int64) - 1, trip[1].astype(np.int64) - 1, trip[2]
    n = int(sum(dims))
    keep = cols < n  # the last column is the right-hand side
    J = sparse.csc_matrix((vals[keep], (rows[keep], cols[keep])), shape=(int(rows.max()) + 1, n))
    return J, start


def is_pose(key: int) -> bool:
    """A Pose3 variable of the graph (rig, camera, tag, extrinsic, body), not a corner point."""
    import gtsam

    return chr(gtsam.Symbol(key).chr()) in "xypebdrv"


def first_line(exc: Exception) -> str:
    """The first non-empty line of an exception's message (GTSAM's start with a newline)."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    return (lines[0] if lines else type(exc).__name__)[:80]


def _stamp_keys(keys: list[int]) -> dict[int, list[int]]:
    """Per stamp, its own variables: ``x(s)`` first, then its cameras' ``y`` and its moving
    bodies' ``d``, ``r``, ``v`` (problem.py's key layout)."""
    import gtsam

    per_stamp: dict[int, list[int]] = {}
    for k in keys:
        sym = gtsam.Symbol(k)
        c, i = chr(sym.chr()), int(sym.index())
        if c == "x":
            per_stamp.setdefault(i, []).insert(0, k)
        elif c in "ydrv":
            per_stamp.setdefault(i // {"y": NCAM, "d": NMOV, "r": NMOV, "v": NCAM * NMOV}[c], []).append(k)
    return {s: ks for s, ks in per_stamp.items() if ks and chr(gtsam.Symbol(ks[0]).chr()) == "x"}


def stamp_marginals(
    graph: Any, result: Any, stamps: list[int], marg: Any, skipped: list[str] | None = None
) -> tuple[dict[int, np.ndarray], dict[str, list[int]], dict[str, list[int]]]:
    """Per stamp, the 6x6 marginal covariance of ``x(s)`` (unscaled). With the stamps' own
    variables (``A``: their information, a stamp's ``x``, ``y``, ``d``, ``r``, ``v`` together) and the
    map variables ``m`` they touch (corners, extrinsics; ``B``: the coupling), it is exactly the
    ``x(s)`` block of ``A^-1 + A^-1 B S B^T A^-1``, S the joint marginal of ``m`` from ``marg`` (a
    ``gtsam.Marginals``; None: from ``H`` itself, :func:`_schur_map_marginal`). Where no factor ties two stamps ``A`` is block-diagonal (one vectorized
    pass over chunks of stamps); stamps tied by odometry form runs along which ``A`` is block
    tridiagonal (:func:`_tied_marginals`). Returns the covariances, ``{reason: stamps}`` of those that
    got only the ``A^-1`` block (no S: the covariance given the map, a lower bound) and of those
    that got none; a failed joint marginal is said in ``skipped``."""
    J, start = whitened_jacobian(graph, result)
    lay = _Layout(J, start, stamps)
    out: dict[int, np.ndarray] = {}
    given: dict[str, list[int]] = {}
    runs = _runs(len(lay.posed), lay.pairs)
    wide = [r for r in runs if max(_run_dims(lay, r)) > MAX_GROUP_DIMS]  # each stamp given all else
    runs = [r for r in runs if max(_run_dims(lay, r)) <= MAX_GROUP_DIMS]
    S, pos = _map_marginal(lay, marg, runs if not wide else None, skipped)
    kind = np.zeros(len(lay.posed), dtype=np.int64)  # 0 untied, 1 in a run, 2 in a run too wide
    for k, rs in ((1, runs), (2, wide)):
        for r in rs:
            kind[r[0][0] : r[-1][1] + 1] = k
    _untied_marginals(lay, np.flatnonzero(kind == 0), S, pos, out, lay.missing)
    _untied_marginals(lay, np.flatnonzero(kind == 2), None, pos, out, lay.missing)
    lone = [lay.posed[i] for i in np.flatnonzero(kind == 2) if lay.posed[i] in out]
    given[f"tied to other stamps in blocks over {MAX_GROUP_DIMS} dimensions: given the other stamps too"] = lone
    _tied_marginals(lay, runs, S, pos, out)
    if S is None and lay.m_keys:
        given.setdefault("no joint marginal of the map", []).extend(s for s in lay.posed if s in out)
    given = {why: sorted(set(ss)) for why, ss in given.items() if ss}
    return out, given, {why: ss for why, ss in lay.missing.items() if ss}


class _Layout:
    """The information matrix ``H`` of a linearized graph (COO) and where each posed stamp's own
    variables are in it: ``block_of`` / ``local`` (per column: the posed stamp's row, -1 for a map
    variable, and the column within that stamp's block), ``pairs`` (the posed rows a factor ties,
    ``(p, 2)``), ``couple`` (per entry of ``H``: a stamp's row, a map variable's column) and
    ``m_keys`` (the map variables the stamps touch)."""

    def __init__(self, J: Any, start: dict[int, int], stamps: list[int]) -> None:
        self.H = (J.T @ J).tocoo()  # the information matrix
        self.start = start
        self.per_stamp = _stamp_keys(sorted(start))
        self.dims = {k: 6 if is_pose(k) else 3 for k in start}
        self.missing: dict[str, list[int]] = {"not in the solved graph": [s for s in stamps if s not in self.per_stamp]}
        self.posed = [s for s in stamps if s in self.per_stamp]
        H, n = self.H, self.H.shape[0]
        self.block_of, self.local = np.full(n, -1, dtype=np.int64), np.zeros(n, dtype=np.int64)
        for i, s in enumerate(self.posed):  # column -> (row of posed, column within its stamp's block)
            idx = self.columns(s)
            self.block_of[idx], self.local[idx] = i, np.arange(len(idx))
        self.br, self.bc = self.block_of[H.row], self.block_of[H.col]
        between = (self.br >= 0) & (self.bc >= 0) & (self.br != self.bc)  # a factor ties two stamps
        self.pairs = np.stack([self.br[between], self.bc[between]], axis=1)
        self.couple = (self.br >= 0) & (self.bc < 0)
        touched = np.zeros(n, dtype=bool)
        touched[H.col[self.couple]] = True
        self.m_keys = [k for k in sorted(start) if touched[start[k]]]

    def columns(self, s: int) -> np.ndarray:
        """The columns of stamp ``s``'s own variables, ``x(s)`` first."""
        return np.concatenate([self.start[k] + np.arange(6) for k in self.per_stamp[s]])


def _map_marginal(
    lay: _Layout, marg: Any, runs: list[Run] | None, skipped: list[str] | None
) -> tuple[np.ndarray | None, np.ndarray]:
    """The joint marginal covariance S of the map variables the stamps touch, and per column its
    row in S (-1: none): from ``marg`` (its query failing: None, said in ``skipped``), or without
    one (the solver damped a loose direction) from ``H`` (:func:`_schur_map_marginal`, ``runs``
    the tied stamps' runs; None: not tried)."""
    import gtsam

    S, pos = None, np.full(lay.H.shape[0], -1, dtype=np.int64)
    if not lay.m_keys:
        return S, pos
    cols = np.concatenate([lay.start[k] + np.arange(lay.dims[k]) for k in lay.m_keys])
    pos[cols] = np.arange(len(cols))
    if marg is None:
        return (_schur_map_marginal(lay, runs, cols) if runs is not None else None), pos
    try:
        S = np.asarray(marg.jointMarginalCovariance(gtsam.KeyVector(lay.m_keys)).fullMatrix())
    except (RuntimeError, IndexError) as exc:
        if skipped is not None:
            skipped.append(f"the map's share of the stamp covariances skipped: {first_line(exc)}")
    return S, pos


#: the most map dimensions :func:`_schur_map_marginal` inverts densely
MAX_MAP_DIMS = 4000


def _schur_map_marginal(lay: _Layout, runs: list[Run], cols: np.ndarray) -> np.ndarray | None:
    """S without ``gtsam.Marginals`` (whose Cholesky refuses a system with a loosely held
    direction, where the solver damped it): the Schur complement ``M - B^T A^-1 B`` of every
    stamp's own variables (each stamp alone, a run of tied stamps through :class:`_Chain`) over
    all map variables, inverted densely (Cholesky), at the map columns ``cols``. None where the
    map is over :data:`MAX_MAP_DIMS`, a run's ``A^-1 B`` over :data:`_CHUNK_NUMBERS` numbers
    (test_20: 3,001 stamps tied by fake odometry over ~3,000 map columns) or a block is not
    positive definite."""
    from scipy import linalg, sparse

    H = lay.H
    mcols = np.flatnonzero(lay.block_of < 0)
    run_of = np.full(len(lay.posed) + 1, -1, dtype=np.int64)  # posed row -> its run (-1: alone, the map)
    for j, r in enumerate(runs):
        run_of[r[0][0] : r[-1][1] + 1] = j
    tie = lay.couple & (run_of[lay.br] >= 0)
    n_used = np.bincount(np.unique(run_of[lay.br[tie]] * H.shape[0] + H.col[tie]) // H.shape[0], minlength=len(runs))
    sizes = np.array([sum(_run_dims(lay, r)) for r in runs], dtype=np.int64)
    if len(mcols) > MAX_MAP_DIMS or np.any(sizes * n_used[: len(runs)] > _CHUNK_NUMBERS):
        return None  # a long run's A^-1 B over many map columns: too big to hold
    mid = np.full(H.shape[0], -1, dtype=np.int64)
    mid[mcols] = np.arange(len(mcols))
    schur = np.zeros((len(mcols),) * 2)
    mm = (mid[H.row] >= 0) & (mid[H.col] >= 0)
    np.add.at(schur, (mid[H.row[mm]], mid[H.col[mm]]), H.data[mm])
    stamp_cols = np.concatenate([lay.columns(s) for s in lay.posed] or [np.zeros(0, dtype=np.int64)])
    loc = np.full(H.shape[0], -1, dtype=np.int64)
    loc[stamp_cols] = np.arange(len(stamp_cols))
    own = (loc[H.row] >= 0) & (loc[H.col] >= 0)
    A = sparse.csr_matrix((H.data[own], (loc[H.row[own]], loc[H.col[own]])), shape=(len(stamp_cols),) * 2)
    cross = (loc[H.row] >= 0) & (mid[H.col] >= 0)
    B = sparse.csr_matrix((H.data[cross], (loc[H.row[cross]], mid[H.col[cross]])), shape=(len(stamp_cols), len(mcols)))
    first = np.cumsum([0] + [6 * len(lay.per_stamp[s]) for s in lay.posed])
    alone: list[Run] = [[(int(i), int(i))] for i in np.flatnonzero(run_of[:-1] < 0)]
    for run in [*runs, *alone]:
        bounds = np.cumsum([0] + _run_dims(lay, run)) + first[run[0][0]]
        chain = _Chain.factor(A, bounds)
        if chain is None:
            return None
        used, Bd = _dense_rows(B, int(bounds[0]), int(bounds[-1]))
        schur[np.ix_(used, used)] -= Bd.T @ chain.solve(Bd)
    try:
        cho = linalg.cho_factor(schur)
    except linalg.LinAlgError:
        return None
    m = mid[cols]
    pick = np.zeros((len(mcols), len(m)))
    pick[m, np.arange(len(m))] = 1.0
    return np.asarray(linalg.cho_solve(cho, pick)[m])


def _dense_rows(M: Any, a: int, b: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows ``a:b`` of the canonical CSR ``M``: the columns they use and those columns, dense."""
    e = slice(M.indptr[a], M.indptr[b])
    used = np.unique(M.indices[e])
    out = np.zeros((b - a, len(used)))
    out[np.repeat(np.arange(b - a), np.diff(M.indptr[a : b + 1])), np.searchsorted(used, M.indices[e])] = M.data[e]
    return used, out


def _untied_marginals(
    lay: _Layout, rows_all: np.ndarray, S: np.ndarray | None, pos: np.ndarray, out: dict, missing: dict
) -> None:
    """:func:`stamp_marginals` of the stamps ``rows_all`` (posed rows) no factor ties to another:
    ``A`` block-diagonal, the blocks of a chunk of stamps inverted at once."""
    H, br, bc, local = lay.H, lay.br, lay.bc, lay.local
    D = 6 * max((len(lay.per_stamp[lay.posed[m]]) for m in rows_all), default=1)
    chunk_of = np.full(len(lay.posed) + 1, -1, dtype=np.int64)  # posed row -> row in the chunk
    for a in range(0, len(rows_all), _CHUNK_STAMPS):  # the A^-1 (and B) of a chunk of stamps at once
        rows = rows_all[a : a + _CHUNK_STAMPS]
        chunk_of[:] = -1
        chunk_of[rows] = np.arange(len(rows))
        real = np.arange(D) < np.array([6 * len(lay.per_stamp[lay.posed[m]]) for m in rows])[:, None]
        A = np.where(real[:, :, None] | real[:, None, :], 0.0, np.eye(D))  # padded: A^-1 padded so too
        own = (chunk_of[br] >= 0) & (br == bc)
        np.add.at(A, (chunk_of[br[own]], local[H.row[own]], local[H.col[own]]), H.data[own])
        Ainv, bad = _inverses(A)
        cov = Ainv[:, :6, :6]
        if S is not None:
            cov = cov + _map_share(lay, chunk_of, len(rows), D, Ainv, S, pos)
        for j, m in enumerate(rows):
            if bad[j]:
                missing.setdefault("singular information block", []).append(lay.posed[m])
            else:
                out[lay.posed[m]] = cov[j]


def _map_share(
    lay: _Layout, chunk_of: np.ndarray, n: int, D: int, Ainv: np.ndarray, S: np.ndarray, pos: np.ndarray
) -> np.ndarray:
    """``A^-1 B S B^T A^-1``'s x blocks ``(n, 6, 6)`` of a chunk of untied stamps (``chunk_of``:
    posed row -> row in the chunk; ``Ainv`` their padded block inverses): on the map columns each
    stamp touches (K at most) where K is under 1 / :data:`_SPARSE_SHARE` of S's, else with the
    whole S (BLAS: faster there; test_13, 96 tags: 2.8 s against 2.3 s for all covariances)."""
    H, br, local = lay.H, lay.br, lay.local
    sel = lay.couple & (chunk_of[br] >= 0) & (pos[H.col] >= 0)
    f, m = chunk_of[br[sel]], pos[H.col[sel]]
    if len(m) == 0:
        return np.zeros((n, 6, 6))
    pairs, k = np.unique(f * len(S) + m, return_inverse=True)
    first = np.searchsorted(pairs // len(S), np.arange(n))
    slot = np.arange(len(pairs)) - first[pairs // len(S)]  # the column's place in its stamp's list
    K = int(slot.max()) + 1
    if _SPARSE_SHARE * K > len(S) or n * K * K > _CHUNK_NUMBERS:
        B = np.zeros((n, D, len(S)))
        np.add.at(B, (f, local[H.row[sel]], m), H.data[sel])
        AB = Ainv[:, :6] @ B
        return np.asarray(np.einsum("fim,fjm->fij", (AB.reshape(-1, len(S)) @ S).reshape(AB.shape), AB))
    idx = np.full((n, K), len(S))  # padding: a zero row and column of S
    idx[pairs // len(S), slot] = pairs % len(S)
    B = np.zeros((n, D, K))
    np.add.at(B, (f, local[H.row[sel]], slot[k]), H.data[sel])
    AB = Ainv[:, :6] @ B
    return np.asarray(AB @ np.pad(S, ((0, 1), (0, 1)))[idx[:, :, None], idx[:, None, :]] @ np.swapaxes(AB, 1, 2))


#: :func:`_map_share` gathers S's blocks per stamp where it touches under 1/this of S's columns
_SPARSE_SHARE = 4
#: stamps whose covariances are assembled at once (memory: stamps x block x map columns a stamp touches)
_CHUNK_STAMPS = 200
#: the largest block of tied stamps' variables (tangent dimensions) inverted densely
MAX_GROUP_DIMS = 3000
#: the most numbers of ``A^-1 B`` held at once (rows x columns of S)
_CHUNK_NUMBERS = 8_000_000

Run = list[tuple[int, int]]


def _runs(n: int, pairs: np.ndarray) -> list[Run]:
    """The runs of posed stamps (rows ``0..n-1``) that ``pairs`` ``(p, 2)`` tie, each as its groups
    ``(first, last)`` of consecutive rows, such that every tie joins a group to itself or to the
    next: the run's ``A`` is block tridiagonal in them (one stamp a group along an odometry chain)."""
    reach = np.arange(n)
    if len(pairs):
        np.maximum.at(reach, pairs.min(axis=1), pairs.max(axis=1))
    runs: list[Run] = []
    i = 0
    while i < n:
        if reach[i] <= i:
            i += 1
            continue
        groups, far = [(i, i)], int(reach[i])
        while far > groups[-1][1]:  # the next group reaches as far as this one's ties do
            a = groups[-1][1] + 1
            groups.append((a, far))
            far = int(reach[a : far + 1].max())
        runs.append(groups)
        i = groups[-1][1] + 1
    return runs


def _run_dims(lay: _Layout, run: Run) -> list[int]:
    """The tangent dimensions of each group of ``run``."""
    return [sum(6 * len(lay.per_stamp[lay.posed[i]]) for i in range(a, b + 1)) for a, b in run]


def _tied_marginals(lay: _Layout, runs: list[Run], S: np.ndarray | None, pos: np.ndarray, out: dict) -> None:
    """:func:`stamp_marginals` of the stamps of ``runs`` (:func:`_runs`): along each run the
    block-tridiagonal factorization of its ``A`` (:class:`_Chain`), the diagonal blocks of ``A^-1``
    from it, and with ``S = L L^T`` the map's share as the rows of ``A^-1 (B L)`` (in chunks of
    S's columns). A run with a singular block gets none (``lay.missing``)."""
    from scipy import sparse

    H = lay.H
    rows = np.concatenate([np.arange(r[0][0], r[-1][1] + 1) for r in runs] or [np.zeros(0, dtype=np.int64)])
    if not len(rows):
        return
    cols = np.concatenate([lay.columns(lay.posed[i]) for i in rows])
    loc = np.full(H.shape[0], -1, dtype=np.int64)  # column -> its row in the runs' A
    loc[cols] = np.arange(len(cols))
    x_at = np.cumsum([0] + [6 * len(lay.per_stamp[lay.posed[i]]) for i in rows])  # each stamp's x row
    inside = (loc[H.row] >= 0) & (loc[H.col] >= 0)
    A = sparse.csr_matrix((H.data[inside], (loc[H.row[inside]], loc[H.col[inside]])), shape=(len(cols),) * 2)
    B, L = None, None
    if S is not None:
        sel = (loc[H.row] >= 0) & (pos[H.col] >= 0) & lay.couple
        B = sparse.csr_matrix((H.data[sel], (loc[H.row[sel]], pos[H.col[sel]])), shape=(len(cols), len(S)))
        L = _factor(S)
    at = 0
    for run in runs:
        n = run[-1][1] + 1 - run[0][0]
        first, stamps = x_at[at], [lay.posed[i] for i in rows[at : at + n]]
        chain = _Chain.factor(A, np.cumsum([0] + _run_dims(lay, run)) + first)
        at += n
        if chain is None:
            lay.missing.setdefault("singular information block", []).extend(stamps)
            continue
        xr = (x_at[at - n : at] - first)[:, None] + np.arange(6)  # each stamp's x rows in the run
        cov = chain.diagonal(xr[:, 0])
        if B is not None and L is not None:
            step = max(1, _CHUNK_NUMBERS // max(chain.n, 1))
            Bl = B[first : first + chain.n]
            for c in range(0, L.shape[1], step):
                Y = chain.solve(np.asarray(Bl @ L[:, c : c + step]))[xr]  # (stamps, 6, chunk)
                cov += np.einsum("fik,fjk->fij", Y, Y)
        out.update(zip(stamps, cov))


def _factor(S: np.ndarray) -> np.ndarray:
    """``L`` with ``L L^T = S`` (Cholesky; a covariance not numerically positive definite through
    its eigen-decomposition, negative eigenvalues, rounding, taken as 0)."""
    try:
        return np.linalg.cholesky(S)
    except np.linalg.LinAlgError:
        w, V = np.linalg.eigh((S + S.T) / 2)
        return np.asarray(V * np.sqrt(np.clip(w, 0.0, None)))


class _Chain:
    """The block-tridiagonal factorization of a symmetric positive definite ``A`` whose groups
    are ``bounds[g]:bounds[g+1]`` (made by :meth:`factor`): ``D_g = A_gg - A_g,g-1 D_g-1^-1
    A_g-1,g``, kept as ``D_g^-1`` with ``A_g,g+1``."""

    def __init__(self, Dinv: list[np.ndarray], off: list[np.ndarray], bounds: np.ndarray) -> None:
        self.Dinv, self.off, self.bounds = Dinv, off, bounds - bounds[0]
        self.n = int(self.bounds[-1])

    @classmethod
    def factor(cls, A: Any, bounds: np.ndarray) -> _Chain | None:
        """Of the groups ``bounds`` of ``A`` (scipy CSR, canonical); None where a ``D_g`` is
        singular."""
        Dinv: list[np.ndarray] = []
        off: list[np.ndarray] = []  # A_g,g+1
        G, ptr = len(bounds) - 1, A.indptr
        for g in range(G):
            a, b = int(bounds[g]), int(bounds[g + 1])
            end = int(bounds[g + 2]) if g + 1 < G else b
            e = slice(ptr[a], ptr[b])  # the group's rows, read from the CSR arrays directly
            r, c, v = np.repeat(np.arange(b - a), np.diff(ptr[a : b + 1])), A.indices[e], A.data[e]
            keep = c >= a  # its coupling to the previous group is that group's A_g-1,g
            blk = np.zeros((b - a, end - a))
            blk[r[keep], c[keep] - a] = v[keep]
            D = blk[:, : b - a] - (off[-1].T @ Dinv[-1] @ off[-1] if g else 0.0)
            try:
                Dinv.append(np.linalg.inv(D))
            except np.linalg.LinAlgError:
                return None
            off.append(blk[:, b - a :])
        return cls(Dinv, off, bounds)

    def diagonal(self, at: np.ndarray) -> np.ndarray:
        """The 6x6 diagonal blocks of ``A^-1`` at rows ``at`` ``(P,)``, ascending, each block within
        one group: ``(P, 6, 6)``: ``Sigma_gg = D_g^-1 + U_g Sigma_g+1,g+1 U_g^T``, ``U_g = D_g^-1 A_g,g+1``
        (the Rauch-Tung-Striebel recursion)."""
        bd, sig = self.bounds, self.Dinv[-1]
        group = np.searchsorted(bd, at, side="right") - 1
        out = np.zeros((len(at), 6, 6))
        for g in range(len(self.Dinv) - 1, -1, -1):
            if g < len(self.Dinv) - 1:
                U = self.Dinv[g] @ self.off[g]
                sig = self.Dinv[g] + U @ sig @ U.T
            for j in range(np.searchsorted(group, g), np.searchsorted(group, g, side="right")):
                o = int(at[j] - bd[g])
                out[j] = (sig[o : o + 6, o : o + 6] + sig[o : o + 6, o : o + 6].T) / 2
        return out

    def solve(self, R: np.ndarray) -> np.ndarray:
        """``A^-1 R`` for ``R`` ``(n, k)``: forward, then back substitution."""
        bd, z = self.bounds, list[np.ndarray]()
        for g in range(len(self.Dinv)):
            zg = R[bd[g] : bd[g + 1]]
            z.append(zg - self.off[g - 1].T @ (self.Dinv[g - 1] @ z[-1]) if g else zg)
        X, nxt = np.empty_like(R), None
        for g in range(len(self.Dinv) - 1, -1, -1):
            nxt = self.Dinv[g] @ (z[g] if nxt is None else z[g] - self.off[g] @ nxt)
            X[bd[g] : bd[g + 1]] = nxt
        return X


def _inverses(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The inverses of the blocks ``A`` ``(F, D, D)`` and which were singular (their inverse NaN)."""
    try:
        return np.linalg.inv(A), np.zeros(len(A), dtype=bool)
    except np.linalg.LinAlgError:
        out, bad = np.full(A.shape, np.nan), np.zeros(len(A), dtype=bool)
        for j, a in enumerate(A):
            try:
                out[j] = np.linalg.inv(a)
            except np.linalg.LinAlgError:
                bad[j] = True
        return out, bad


__all__ = ["MAX_GROUP_DIMS", "first_line", "is_pose", "stamp_marginals", "whitened_jacobian"]
