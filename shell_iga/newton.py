"""Newton's method with a feasible backtracking line search for r(a) = q_ext(load) - q_int(a) = 0 (eq. 33,
Appendix A), load stepping with adaptive step cutting, and a homotopy fallback for a fixed load."""
from dataclasses import dataclass, replace
from types import SimpleNamespace

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.linalg import lapack


@dataclass(frozen=True)
class NewtonOptions:
    residual_rtol: float = 1e-6
    """||r|| <= residual_rtol * ||r_0||, r_0 the out-of-balance force at the start of the solve."""
    increment_rtol: float = 1e-6
    """||da_next|| <= increment_rtol * ||a||, da_next predicted with the last factorisation."""
    residual_atol: float = 1e-10
    """||r|| below this is converged whatever r_0 (an equilibrium start)."""
    max_iterations: int = 30
    armijo: float = 1e-4
    backtrack: float = 0.5
    max_backtracks: int = 40

    def __post_init__(self):
        for name in ("residual_rtol", "increment_rtol", "residual_atol", "armijo"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if not 0 < self.backtrack < 1:
            raise ValueError(f"backtrack must lie in (0, 1), got {self.backtrack}")
        if self.max_iterations < 1 or self.max_backtracks < 1:
            raise ValueError(f"max_iterations and max_backtracks must be >= 1, got "
                             f"{self.max_iterations}, {self.max_backtracks}")


@dataclass(frozen=True)
class NewtonInfo:
    converged: bool
    iterations: int
    residual_history: tuple
    energy_history: tuple
    step_lengths: tuple
    reason: str = ""


class LoadStepError(ValueError):
    """A target load could not be reached; `load` and `state` are the last converged load and solution. stalled:
    the failed increment was below follow_load_path's min_step (the path creeps toward a load it does not pass)."""

    def __init__(self, message, load, state, stalled=False):
        super().__init__(message)
        self.load = load
        self.state = state
        self.stalled = stalled


class TangentSolver:
    """Solve (K + sum_k c_k v_k v_k^T) x = b with one factorisation of K and the Sherman-Morrison-Woodbury identity.

    With Z = K^-1 V and y = K^-1 b: x = y - Z (I + C V^T Z)^-1 C V^T y, which never forms the dense matrix and
    never inverts C (a zero coefficient is allowed). Under the tangent's ordering, when it has one and the band pays
    (BANDED_FILL), K is factorised by LAPACK's banded Cholesky (dpbtrf), or by its banded LU (dgbtrf) where K is not
    positive definite (the first iterates of the early load steps, where the membrane is compressed); else by
    SuperLU's LU.
    """

    def __init__(self, tangent):
        K = tangent.sparse
        ordering = getattr(tangent, "ordering", None)  # a Tangent-like without one (tests) takes SuperLU
        self._band = None if ordering is None else _banded_factor(K, ordering)
        if self._band is None:
            # The shell tangent is symmetric: a symmetric ordering with diagonal pivoting halves the fill and, with
            # one BLAS thread (coupling.run sets it), factorises the 1431-dof tweezers tangent 1.7x faster (26 vs
            # 45 ms).
            self._lu = spla.splu(sp.csc_matrix(K), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.1,
                                 options={"SymmetricMode": True})
        pairs = list(tangent.rank_one)
        if pairs:
            self._c = np.array([float(c) for c, _ in pairs])
            self._V = np.column_stack([np.asarray(v, dtype=float) for _, v in pairs])
            self._Z = self._solve_K(self._V)
            self._small = np.eye(len(pairs)) + self._c[:, None] * (self._V.T @ self._Z)
        else:
            self._V = None

    @property
    def method(self):
        """"cholesky" or "lu" (banded), or "superlu"."""
        return "superlu" if self._band is None else self._band[0]

    def _solve_K(self, b):
        if self._band is None:
            return self._lu.solve(b)
        method, order, factor, pivots, bandwidth = self._band
        if method == "cholesky":
            y = lapack.dpbtrs(factor, b[order], lower=1)[0]
        else:
            y = lapack.dgbtrs(factor, bandwidth, bandwidth, b[order], pivots)[0]
        x = np.empty_like(y)
        x[order] = y
        return x

    def solve(self, b):
        y = self._solve_K(np.asarray(b, dtype=float))
        if self._V is None:
            return y
        return y - self._Z @ np.linalg.solve(self._small, self._c * (self._V.T @ y))


def _shifted_tangent(tangent, shift):
    """K + diag(shift) with K's rank-one terms and ordering (TangentSolver's input)."""
    return SimpleNamespace(sparse=sp.csr_matrix(tangent.sparse + sp.diags(shift)), rank_one=tuple(tangent.rank_one),
                           ordering=getattr(tangent, "ordering", None))


def _apply(tangent, x):
    """K x for a tangent-like with only `sparse` and `rank_one` (solve_equilibrium's protocol)."""
    return tangent.sparse @ x + sum(c * v * (v @ x) for c, v in tangent.rank_one)


def lowest_eigenpairs(tangent, k=1, shift=-1e-3):
    """The k eigenvalues of K = sparse + sum c v v^T nearest `shift` (below the spectrum of a positive-definite K:
    its lowest) and their unit eigenvectors, ascending; ARPACK's shift-invert with one TangentSolver of K - shift I."""
    n = tangent.sparse.shape[0]
    shifted = TangentSolver(_shifted_tangent(tangent, np.full(n, -shift)))
    values, vectors = spla.eigsh(spla.LinearOperator((n, n), matvec=lambda y: _apply(tangent, y), dtype=float),
                                 k=k, sigma=shift,
                                 OPinv=spla.LinearOperator((n, n), matvec=shifted.solve, dtype=float), which="LM")
    order = np.argsort(values)
    return values[order], vectors[:, order]


BANDED_FILL = 4.0
"""The banded factorisations are used when the band, (bandwidth + 1) n entries, holds at most this many times K's
non-zeros. Measured on the 40 x 40 tweezers tangent at 200 pN (4221 dofs, 566,703 non-zeros, bandwidth 353 under
the control net's row order: 2.6 times its non-zeros; CPU time, one BLAS thread): dpbtrf 0.030 s, dgbtrf 0.098 s,
SuperLU 0.166 s; dpbtrf under reverse Cuthill-McKee (bandwidth 641) 0.24 s and under the net's column order
(bandwidth 4118) 2.2 s of wall, against 0.050 s under the row order (load 6)."""


class BandOrdering:
    """A permutation of the dofs under which a tangent is banded (Tangent.ordering), with the map of a sparsity
    pattern's entries into the band's storage, kept for the last pattern: Newton's tangents share one, and the map
    cost 12 of the 36 ms of a 40 x 40 tweezers factorisation."""

    def __init__(self, order):
        self.order = np.asarray(order)
        self._pattern = None

    def band_map(self, K):
        """(bandwidth, entries of K.data in the lower triangle, their flat index into dpbtrf's (bandwidth + 1, n)
        storage, every entry's flat index into dgbtrf's (3 bandwidth + 1, n)) for the canonical CSR K."""
        key = self._pattern
        if key is None or not (np.array_equal(key[0], K.indptr) and np.array_equal(key[1], K.indices)):
            n = K.shape[0]
            rank = np.empty(n, dtype=np.int64)
            rank[self.order] = np.arange(n)
            rows = rank[np.repeat(np.arange(n), np.diff(K.indptr))]
            cols = rank[K.indices]
            bandwidth = int(np.abs(rows - cols).max(initial=0))
            lower = np.flatnonzero(rows >= cols)  # K is symmetric: its lower triangle is all dpbtrf reads
            self._pattern = key = (K.indptr.copy(), K.indices.copy(), bandwidth, lower,
                                   (rows[lower] - cols[lower]) * n + cols[lower],
                                   (2 * bandwidth + rows - cols) * n + cols)
        return key[2:]


def _banded_factor(K, ordering):
    """("cholesky" or "lu", order, factor, LU pivots or None, bandwidth) of K permuted by the ordering: dpbtrf's, or
    dgbtrf's where dpbtrf finds K not positive definite; None when the band would not pay (BANDED_FILL)."""
    ordering = ordering if isinstance(ordering, BandOrdering) else BandOrdering(ordering)
    K = sp.csr_matrix(K)
    K.sum_duplicates()  # a no-op on the assembled tangents (canonical CSR)
    n = K.shape[0]
    bandwidth, lower, lower_index, full_index = ordering.band_map(K)
    if (bandwidth + 1) * n > BANDED_FILL * max(K.nnz, 1):
        return None
    band = np.zeros((bandwidth + 1, n))
    band.ravel()[lower_index] = K.data[lower]
    factor, info = lapack.dpbtrf(band, lower=1, overwrite_ab=1)
    if info == 0:
        return "cholesky", ordering.order, factor, None, bandwidth
    band = np.zeros((3 * bandwidth + 1, n))  # dgbtrf's storage: kl rows for the fill of its row interchanges
    band.ravel()[full_index] = K.data
    factor, pivots, info = lapack.dgbtrf(band, bandwidth, bandwidth, overwrite_ab=1)
    return ("lu", ordering.order, factor, pivots, bandwidth) if info == 0 else None


def _energy(problem, a, load):
    """Total energy at a, or None where a is infeasible or the energy is not finite."""
    if not problem.feasible(a):
        return None
    with np.errstate(all="ignore"):
        energy = float(problem.energy(a, load))
    return energy if np.isfinite(energy) else None


def _residual(problem, a, load):
    with np.errstate(all="ignore"):
        residual = np.asarray(problem.residual(a, load), dtype=float)
    return residual if np.all(np.isfinite(residual)) else None


def _evaluate(problem, a, load):
    """(energy, residual) at a, or None where a is infeasible or anything is not finite."""
    energy = _energy(problem, a, load)
    residual = None if energy is None else _residual(problem, a, load)
    return None if residual is None else (energy, residual)


def _line_search(problem, a, load, da, energy, residual, options):
    """A step s <= 1 that stays feasible and decreases the merit function, and (energy, residual) there.

    Merit is the energy, with Armijo's condition on the slope -r . da, when da is a descent direction; else the
    residual norm. Energy differences below round-off are not trusted: such a step is accepted when the residual
    does not grow (this is how the last, quadratically convergent iterations pass). A rejected step is shrunk to
    the minimiser of the quadratic through E(0), E'(0) and E(s), kept within [s/10, s/2]; an infeasible or
    non-finite one by the factor `backtrack`. The residual is evaluated only where the energy test passes.
    """
    slope = -float(residual @ da)
    norm_r = np.linalg.norm(residual)
    roundoff = 64 * np.finfo(float).eps * max(abs(energy), 1.0)
    s = 1.0
    for _ in range(options.max_backtracks):
        trial = a + s * da
        e_trial = _energy(problem, trial, load)
        if e_trial is None:
            s *= options.backtrack
            continue
        if slope < 0 and e_trial <= energy + options.armijo * s * slope:
            r_trial = _residual(problem, trial, load)
            if r_trial is not None:
                return s, (e_trial, r_trial)
        elif abs(e_trial - energy) <= roundoff or slope >= 0:
            r_trial = _residual(problem, trial, load)
            if r_trial is not None:
                norm_trial = np.linalg.norm(r_trial)
                if norm_trial <= norm_r if slope < 0 else norm_trial <= (1 - options.armijo * s) * norm_r:
                    return s, (e_trial, r_trial)
        if slope < 0 and e_trial > energy + slope * s:
            s = float(np.clip(-0.5 * slope * s**2 / (e_trial - energy - slope * s), 0.1 * s, 0.5 * s))
        else:
            s *= options.backtrack
    return None, None


def solve_equilibrium(problem, a0, load, options=NewtonOptions()):
    """Newton's method for r(a) = q_ext(load) - q_int(a) = 0 from a0 (which must be feasible).

    The problem supplies energy(a, load) (the total energy W_int - W_ext, eq. 26), residual(a, load) = -dW/da
    (eq. 33), tangent(a, load) = dq_int/da as an object with `sparse` (scipy sparse) and `rank_one` ((coef, vector)
    pairs: K = sparse + sum coef vector vector^T), and feasible(a) (every spectrin link below L_max, eq. 16_2).

    Returns (a, info). On failure a is a0 unchanged and info.converged is False with the reason; a non-finite
    value is never returned.
    """
    a0 = np.array(a0, dtype=float)
    start = _evaluate(problem, a0, load)
    if start is None:
        raise ValueError("a0 is infeasible or gives a non-finite energy/residual")
    return _newton(problem, a0, start, load, options)


class _History:
    """Energies, residual norms and steps of one solve, its residual tolerance, and the NewtonInfo it reports."""

    def __init__(self, energy, residual, options, reference=None):
        self.energies, self.residuals, self.steps = [energy], [np.linalg.norm(residual)], []
        scale = self.residuals[0] if reference is None else reference
        self.tolerance = max(options.residual_rtol * scale, options.residual_atol)
        self.at_rest = self.residuals[0] <= options.residual_atol

    def add(self, energy, residual):
        self.energies.append(energy)
        self.residuals.append(np.linalg.norm(residual))

    def info(self, converged, reason=""):
        return NewtonInfo(converged, len(self.steps), tuple(self.residuals), tuple(self.energies), tuple(self.steps),
                          reason)


def _increment_small(solver, residual, a, da, options):
    """The next increment predicted with the current factorisation is below increment_rtol (exact for a quadratic
    energy): with a small residual, the test of convergence."""
    return np.linalg.norm(solver.solve(residual)) <= options.increment_rtol * max(np.linalg.norm(a), np.linalg.norm(da))


ROUNDOFF_MARGIN = 100.0
"""How far above the residual tolerance a solve may stop at the residual's round-off floor (_newton's roundoff): on
the 40 x 40 tweezers net the tolerance referred to the load increment is 3.2e-9 pN and the residual's floor 1e-9 to
8e-9 (docs/bead_contact.md section 3b)."""


CHORD_BAND = 1e6
"""A chord step is tried after a full Newton step whose residual lies within this factor of the tolerance: the 1e4
to 1e6 tried on the 10 to 40 control-point tweezers nets gave the same counts within one iteration."""


def _newton(problem, a0, start, load, options, reference=None, roundoff=False, chord=False, factor=None):
    """Newton from a0 with start = (energy, residual) there. reference: the residual norm the tolerance is relative
    to (default: the start's). roundoff: also stop where the residual, within ROUNDOFF_MARGIN of the tolerance, no
    longer halves under a step whose next increment is already below increment_rtol (the floor set by round-off,
    which no iteration lowers). chord: after a full step near convergence (CHORD_BAND), the chord step a + K^-1 r
    with the factorisation at hand, which the convergence test then judges as any iterate: in Newton's quadratic
    regime it lands where the next tangent would, for one residual instead of a tangent. factor: a list that
    receives the last TangentSolver on convergence."""
    a = a0
    energy, residual = start
    history = _History(energy, residual, options, reference)
    info = history.info
    if history.at_rest:
        return a, info(True)
    for _ in range(options.max_iterations):
        try:
            solver = TangentSolver(problem.tangent(a, load))
            da = solver.solve(residual)
        except RuntimeError as error:  # splu on a singular tangent
            return a0, info(False, f"tangent factorisation failed: {error}")
        if not np.all(np.isfinite(da)):
            return a0, info(False, "non-finite Newton increment")
        s, trial = _line_search(problem, a, load, da, energy, residual, options)
        if s is None:
            return a0, info(False, "line search found no feasible decreasing step")
        a = a + s * da
        energy, residual = trial
        history.add(energy, residual)
        history.steps.append(s)
        if _converged(history, solver, residual, a, da, options, roundoff):
            if factor is not None:
                factor[:] = [solver]
            return a, info(True)
        if chord and s == 1.0 and history.residuals[-1] <= CHORD_BAND * history.tolerance:
            step = solver.solve(residual)
            trial = _evaluate(problem, a + step, load) if np.all(np.isfinite(step)) else None
            if trial is not None and np.linalg.norm(trial[1]) < history.residuals[-1]:
                a = a + step
                energy, residual = trial
                history.add(energy, residual)
                if _converged(history, solver, residual, a, step, options, roundoff):
                    if factor is not None:
                        factor[:] = [solver]
                    return a, info(True)
    return a0, info(False, f"no convergence in {options.max_iterations} iterations")


def _converged(history, solver, residual, a, da, options, roundoff):
    """The residual below its tolerance and the next increment below increment_rtol; with roundoff, also a residual
    within ROUNDOFF_MARGIN of the tolerance that the last step did not halve (_newton)."""
    last = history.residuals[-1]
    if last > history.tolerance * (ROUNDOFF_MARGIN if roundoff else 1.0):
        return False
    if not _increment_small(solver, residual, a, da, options):
        return False
    return last <= history.tolerance or last > 0.5 * history.residuals[-2]


PREDICTORS = ("secant", "tangent")


def follow_load_path(problem, a0, loads, on_step=None, options=NewtonOptions(), load0=0.0, max_cuts=8, on_cut=None,
                     predictor="secant", min_step=None):
    """Solve at each target load in turn, from a0 in equilibrium at load0.

    A failed Newton solve halves the load increment (at most max_cuts times in a row); each success doubles it
    again, up to the distance between targets. Each solve starts from the predictor when that lowers the energy at
    the new load, else from the last converged state a. predictor "secant": through the last two converged states.
    "tangent": Euler's, a + K^-1 r(a, load'), K the last converged solve's factorised tangent; r is affine in the
    load, so r(a, load') = (load' - load) dr/dload + r(a, load) and this is the tangent da/dload = K^-1 dr/dload
    times the increment, plus the converged out-of-balance; one solve with a factorisation at hand. With it, the
    residual tolerance is relative to |r(a, load')|, the load increment's out-of-balance force, not to the start's
    residual (which a closer start lowers, tightening the tolerance down to round-off: the secant's looser starts
    left states 1e-8 um off on 10 x 10 and 16 x 16 tweezers nets), a solve may stop at the residual's round-off
    floor (the 40 x 40 net's floor lies at the tolerance) and takes chord steps near convergence (_newton's
    roundoff and chord; 94 -> 71 Newton iterations on the 40 x 40 tweezers net, docs/bead_contact.md section 3b).
    "secant" (the default, the coupled run's homotopy's) is the path of before "tangent" existed, bit for bit.
    on_step(load, a, info) is called at every converged target, so the caller can write it at once; on_cut(trial_load,
    cuts, info) at every failed solve whose increment is then halved (minutes of cuts can pass without a step).
    min_step: a failed solve whose increment is at most this raises LoadStepError(stalled=True) whatever the cuts
    in a row. Near a limit point each success brings the load closer to the limit, the next increment fails, and
    max_cuts in a row are never reached: the rigid bead's p = 3, 40 x 40 net crept from 73.2 to 73.3238 pN for 10
    minutes in increments down to 1e-5 pN (docs/bead_contact.md section 2f). None (the default): no such stop.
    Returns the list of (load, a, info) at the targets; raises LoadStepError when a target cannot be reached.
    """
    if max_cuts < 0:
        raise ValueError(f"max_cuts must be >= 0, got {max_cuts}")
    if predictor not in PREDICTORS:
        raise ValueError(f"predictor must be one of {PREDICTORS}, got {predictor!r}")
    tangent = predictor == "tangent"
    factor = []  # the last converged solve's TangentSolver ("tangent")
    a = np.array(a0, dtype=float)
    load = float(load0)
    if _evaluate(problem, a, load) is None:
        raise ValueError("a0 is infeasible or gives a non-finite energy/residual")
    previous = None  # (load, a) converged before the current state
    step = None
    results = []
    for target in (float(t) for t in loads):
        span = target - load
        step = span if step is None or step * span <= 0 else np.copysign(min(abs(step), abs(span)), span)
        info = NewtonInfo(True, 0, (), (), ())
        cuts = 0
        while load != target:
            trial_load = target if abs(target - load) <= abs(step) * (1 + 1e-12) else load + step
            e_a = _energy(problem, a, trial_load)
            guess, e_guess = a, e_a
            r_a = _residual(problem, a, trial_load) if tangent else None
            predicted = None
            if tangent and factor and r_a is not None:
                predicted = a + factor[0].solve(r_a)
            elif not tangent and previous is not None:
                predicted = a + (trial_load - load) / (load - previous[0]) * (a - previous[1])
            if predicted is not None and np.all(np.isfinite(predicted)):
                # the predictor, where it lowers the energy at the new load
                e_predicted = _energy(problem, predicted, trial_load)
                if e_predicted is not None and e_predicted < e_guess:
                    guess, e_guess = predicted, e_predicted
            r_guess = r_a if guess is a and tangent else _residual(problem, guess, trial_load)
            if r_guess is None and guess is not a:
                guess, e_guess, r_guess = a, e_a, r_a if tangent else _residual(problem, a, trial_load)
            if r_guess is None:
                raise LoadStepError(f"non-finite residual at load {trial_load:g}; last converged load {load:g}",
                                    load, a)
            reference = np.linalg.norm(r_a) if tangent else None
            a_new, info = _newton(problem, guess, (e_guess, r_guess), trial_load, options, reference=reference,
                                  roundoff=tangent, chord=tangent, factor=factor if tangent else None)
            if not info.converged:
                cuts += 1
                if cuts > max_cuts:
                    raise LoadStepError(f"load step to {target:g} failed after {max_cuts} cuts; last converged "
                                        f"load {load:g} ({info.reason})", load, a)
                if min_step is not None and abs(trial_load - load) <= min_step:
                    raise LoadStepError(f"load step to {target:g} stalled: an increment of {trial_load - load:.3g} "
                                        f"failed; last converged load {load:.6g} ({info.reason})", load, a,
                                        stalled=True)
                if on_cut is not None:
                    on_cut(trial_load, cuts, info)
                step = (trial_load - load) / 2
                continue
            previous, a, load = (load, a), a_new, trial_load
            step = np.copysign(min(2 * abs(step), abs(span)), span)
            cuts = 0
        results.append((load, a, info))
        if on_step is not None:
            on_step(load, a, info)
    return results


class _Homotopy:
    """r_t(a) = r(a, load) - (1 - t) r(a0, load) = 0 in the parameter t: a0 solves it at t = 0, the original problem
    at t = 1. Its energy is W(a, load) + (1 - t) r(a0, load) . a, so the line search keeps its meaning."""

    def __init__(self, problem, a0, load):
        self.problem, self.load = problem, load
        self.r0 = problem.residual(a0, load)
        self.tangents = 0  # one per Newton iteration

    def energy(self, a, t):
        return self.problem.energy(a, self.load) + (1.0 - t) * (self.r0 @ a)

    def residual(self, a, t):
        return self.problem.residual(a, self.load) - (1.0 - t) * self.r0

    def tangent(self, a, t):
        self.tangents += 1
        return self.problem.tangent(a, self.load)

    def feasible(self, a):
        return self.problem.feasible(a)


HOMOTOPY_ITERATIONS = 20
"""Newton iterations per homotopy step: a step that needs more is cheaper halved than pursued."""


def solve_with_homotopy(problem, a0, load, options=NewtonOptions(), max_cuts=8):
    """solve_equilibrium at a fixed load; where Newton fails from a0 (an equilibrium far away, e.g. past a
    snap-through), the residual homotopy r(a) = (1 - t) r(a0) is followed from t = 0 to 1 with step cutting, at most
    HOMOTOPY_ITERATIONS Newton iterations a step.

    Returns (a, info) as solve_equilibrium, info.iterations counting every Newton iteration spent.
    """
    a0 = np.array(a0, dtype=float)
    a, info = solve_equilibrium(problem, a0, load, options)
    if info.converged:
        return a, info
    homotopy = _Homotopy(problem, a0, load)
    step_options = replace(options, max_iterations=min(options.max_iterations, HOMOTOPY_ITERATIONS))
    try:
        (_, a, last), = follow_load_path(homotopy, a0, [1.0], options=step_options, load0=0.0, max_cuts=max_cuts)
    except LoadStepError as err:
        return a0, replace(info, iterations=info.iterations + homotopy.tangents,
                           reason=f"{info.reason}; homotopy: {err}")
    return a, replace(last, iterations=info.iterations + homotopy.tangents)


NEWTON_REGIME = 1e3
"""dt / dt_0 beyond which the drag term is negligible beside K and a pseudo-transient step is a Newton step."""


@dataclass(frozen=True)
class PseudoTransientOptions:
    """Pseudo-transient continuation (Kelley and Keyes 1998) of the membrane relaxing in a viscous fluid."""

    max_iterations: int = 120
    growth: float = 10.0
    """After a step that lowers the residual, dt grows by ||r_old|| / ||r_new|| (switched evolution relaxation),
    by at least `min_growth` and at most this factor; after one that raises it, dt shrinks by that ratio."""
    min_growth: float = 2.0
    """Measured on the tweezers' 200 pN from the disc (p = 3, 16 x 16): plain SER grows dt by the residual's 3 %
    per step there and needs 165 steps; doubling dt at least takes 47."""
    shrink: float = 0.25
    """A rejected step (infeasible, or the residual growing by more than `accept_growth`) shortens dt by this."""
    accept_growth: float = 4.0


def solve_pseudo_transient(problem, a0, load, drag, options=NewtonOptions(), pt=PseudoTransientOptions()):
    """Equilibrium r(a) = 0 at a fixed load as the end of the motion D da/dt = r(a): the membrane under frozen loads
    relaxes against the drag D of the fluid around it, backward Euler with growing time steps dt:
    (K + D / dt) da = r. A small dt makes each step a short descent along the drag-weighted gradient, which stays
    on one path through a snap-through (past a limit point of the dead-load problem there is no nearby equilibrium
    for Newton to converge to, but the motion has somewhere to go); as r falls, dt grows and the steps become
    Newton's, with its quadratic convergence.

    drag: the (n, n) sparse positive diagonal D. dt starts where D / dt matches K's diagonal (a strongly damped
    Newton step). Convergence as solve_equilibrium; returns (a, info) with info.iterations the number of
    factorisations, and a0 unchanged on failure.
    """
    a0 = np.array(a0, dtype=float)
    start = _evaluate(problem, a0, load)
    if start is None:
        raise ValueError("a0 is infeasible or gives a non-finite energy/residual")
    a, (energy, residual) = a0, start
    history = _History(energy, residual, options)
    info, residuals = history.info, history.residuals
    if history.at_rest:
        return a, info(True)
    d = drag.diagonal()
    dt = dt0 = None
    for _ in range(pt.max_iterations):
        tangent = problem.tangent(a, load)
        if dt is None:
            dt = dt0 = float(np.median(d) / np.median(np.abs(tangent.sparse.diagonal())))
        try:
            solver = TangentSolver(replace(tangent, sparse=tangent.sparse + drag / dt))
            da = solver.solve(residual)
        except RuntimeError as error:
            return a0, info(False, f"pseudo-transient: factorisation failed: {error}")
        trial = _evaluate(problem, a + da, load) if np.all(np.isfinite(da)) else None
        history.steps.append(dt)
        if trial is None or np.linalg.norm(trial[1]) > pt.accept_growth * residuals[-1]:
            dt *= pt.shrink
            continue
        a, (energy, residual) = a + da, trial
        norm = np.linalg.norm(residual)
        ratio = residuals[-1] / max(norm, 1e-300)
        dt *= float(np.clip(ratio, pt.min_growth, pt.growth) if ratio > 1 else max(ratio, pt.shrink))
        history.add(energy, residual)
        # with D / dt negligible beside K the step is Newton's, and so is the test of convergence
        if norm <= history.tolerance and dt >= NEWTON_REGIME * dt0 and _increment_small(solver, residual, a, da,
                                                                                          options):
            return a, info(True)
    return a0, info(False, f"pseudo-transient: no convergence in {pt.max_iterations} steps "
                           f"(|r| {residuals[-1]:.3g}, needed {history.tolerance:.3g})")


MINIMISER_ITERATIONS = 300
"""Factorisations of K + mu D the energy minimiser may spend, refused steps included: a snap-through crosses a
whole buckle of the membrane in steps that only lengthen where the quadratic model predicted the energy's fall
(p = 3, 33 x 28: 14 from 80.625 to 81.25 pN, 27 from 80 pN; docs/bead_contact.md section 2f)."""

SHIFT_FLOOR = 1e-6
"""The smallest Levenberg-Marquardt shift mu (relative to K's diagonal) once one is needed; below it mu is 0
(Newton)."""

RHO_REJECT = 1e-4
"""The least share of its predicted energy decrease a minimiser step must realise (Armijo's constant)."""

POLISH_BAND = 1e3
"""A step leaving the residual within this factor of the tolerance hands the minimiser over to _newton, whose
stopping rule is the load path's (at the minimum the residual's round-off floor stops the shifted steps' progress)."""


def minimise_energy(problem, a0, load, options=NewtonOptions(), reference=None):
    """A local minimiser of the total energy Pi(a) = problem.energy(a, load) from a0, where Newton from a0 has no
    equilibrium nearby to converge to (past a limit point of the load path the system jumps: the quasi-static
    snap-through lands on a minimiser of Pi at the new load, not on the saddle Newton's iteration is drawn to).

    Levenberg-Marquardt steps d = (K + mu diag|K|)^-1 r: for mu large a short step along the gradient (scaled by K's
    diagonal), a descent direction wherever K is indefinite; mu = 0 is Newton's. mu adapts to the ratio
    rho = (Pi(a) - Pi(a + d)) / (r.d - d.K d / 2) of the actual to the quadratic model's predicted decrease: a step
    that is infeasible, predicts no decrease or has rho below RHO_REJECT is refused and mu grows x4; a step taken
    with rho below 1/4 grows it x4 too, above 3/4 shrinks it /4 (to 0 below SHIFT_FLOOR). Energy differences within
    round-off are not trusted: there a step is taken when the residual falls. Once a step leaves the residual within
    POLISH_BAND of the tolerance (relative to `reference`, default |r(a0)|), _newton finishes with
    the load path's stopping rule (round-off stop and chord steps); where it fails the minimiser goes on.

    Returns (a, info): info.iterations counts every factorisation, info.step_lengths the shift mu of each step
    taken, info.energy_history is non-increasing but for round-off; on failure a0 and converged False.
    """
    a0 = np.array(a0, dtype=float)
    start = _evaluate(problem, a0, load)
    if start is None:
        raise ValueError("a0 is infeasible or gives a non-finite energy/residual")
    a, (energy, residual) = a0, start
    history = _History(energy, residual, options, reference)
    if history.at_rest:
        return a, history.info(True)
    reference = history.residuals[0] if reference is None else reference
    factorisations, mu, tangent = 0, 0.0, None
    while factorisations < MINIMISER_ITERATIONS:
        if tangent is None:
            tangent = problem.tangent(a, load)
            scale = np.abs(tangent.sparse.diagonal())
            scale = np.maximum(scale, 1e-12 * scale.max())  # a zero diagonal entry is still shifted
        factorisations += 1
        try:
            solver = TangentSolver(_shifted_tangent(tangent, mu * scale))
            d = solver.solve(residual)
        except RuntimeError:  # a singular K + mu D: a larger shift regularises it
            d = None
        trial = None
        if d is not None and np.all(np.isfinite(d)):
            predicted = float(residual @ d - 0.5 * d @ _apply(tangent, d))
            trial = _evaluate(problem, a + d, load) if predicted > 0 else None
        if trial is None:
            mu = max(4 * mu, SHIFT_FLOOR)
            continue
        actual = energy - trial[0]
        roundoff = 64 * np.finfo(float).eps * max(abs(energy), 1.0)
        if max(abs(actual), predicted) <= roundoff:
            rho = 1.0 if np.linalg.norm(trial[1]) < history.residuals[-1] else -1.0
        else:
            rho = actual / predicted
        if rho < RHO_REJECT:
            mu = max(4 * mu, SHIFT_FLOOR)
            continue
        a, (energy, residual), tangent = a + d, trial, None
        history.add(energy, residual)
        history.steps.append(mu)
        if rho < 0.25:
            mu = max(4 * mu, SHIFT_FLOOR)
        elif rho > 0.75:
            mu = 0.0 if mu / 4 < SHIFT_FLOOR else mu / 4
        if history.residuals[-1] > POLISH_BAND * history.tolerance:
            continue
        polished, last = _newton(problem, a, (energy, residual), load, options, reference=reference, roundoff=True,
                                 chord=True)
        factorisations += last.iterations  # a failed polish costs its iterations too
        if last.converged:
            return polished, NewtonInfo(True, factorisations,
                                        tuple(history.residuals) + last.residual_history[1:],
                                        tuple(history.energies) + last.energy_history[1:],
                                        tuple(history.steps) + (0.0,) * len(last.step_lengths))
    return a0, replace(history.info(False, f"energy minimiser: no convergence in {MINIMISER_ITERATIONS} "
                                           f"factorisations (|r| {history.residuals[-1]:.3g}, needed "
                                           f"{history.tolerance:.3g})"), iterations=factorisations)
