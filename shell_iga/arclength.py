"""Arc-length continuation (Riks 1979, Crisfield 1981) of r(a, load) = 0 through a limit point of the load path,
where load control stalls (newton.follow_load_path's min_step): the load becomes an unknown beside a, and the step
is fixed by its length along the path instead of by its load increment."""
from dataclasses import dataclass

import numpy as np

from shell_iga.newton import (ROUNDOFF_MARGIN, LoadStepError, NewtonOptions, TangentSolver, _evaluate, _newton,
                              _residual)


@dataclass(frozen=True)
class ArcLengthInfo:
    steps: int
    """Converged arc-length steps."""
    iterations: int
    """Corrector iterations over every step (one tangent factorisation and two solves each), failed steps included,
    plus the hand-off's Newton iterations at the target."""
    failures: int
    """Steps whose corrector failed and were retried with half the arc length."""
    limit_load: float
    """The largest load met on the path before it passed the target: the limit load within the step resolution."""
    lowest_load: float
    """The smallest load met after the limit point (the foot of the snap-back)."""


GROW_ITERATIONS = 4
"""A step converged in at most this many corrector iterations lets the next one grow by GROWTH."""
GROWTH = 1.5
MAX_GROWTH = 4.0
"""The arc length stays within this factor of the first one: the far branch must not be overstepped."""


def continue_past_limit(problem, a, load, previous, target, options=NewtonOptions(), max_steps=200,
                        max_iterations=12, max_halvings=10, path=None):
    """From an equilibrium (load, a) follow the load path by arc length until its load passes target, then solve
    r(a, target) = 0 by Newton from the path's secant at target; returns (a at target, ArcLengthInfo).

    previous = (load_p, a_p): an earlier equilibrium on the same branch; it gives the path's forward direction (the
    first predictor's sign), the load scale psi (psi^2 dlambda^2 weighs as ||da||^2 on that increment) and the first
    arc length ds (half that increment's). Unknowns (a, lambda), the constraint ||Da||^2 + psi^2 Dlambda^2 = ds^2 on
    the step (Da, Dlambda) from the last equilibrium, Newton on the bordered system
        -K da + q dlambda = -r,   2 Da . da + 2 psi^2 Dlambda dlambda = -g,   q = dr/dload (r is affine in the load):
    da = x_r + dlambda x_q with x_r = K^-1 r, x_q = K^-1 q, two solves of one factorisation of K, which is indefinite
    on the unstable branch (TangentSolver's banded LU; the bordered matrix stays regular at the fold, where K is
    singular). Predictor: along the tangent (K^-1 q, 1), its sign the one whose dot product with the last step is
    positive (forward along the path, through the fold, where the load increment changes sign). A failed corrector
    halves ds (at most max_halvings in a row); a step in at most GROW_ITERATIONS iterations lets ds grow.
    path: a list that receives (load, a) of every converged step.
    Raises LoadStepError (load and state: the last equilibrium on the path) when no step converges or max_steps
    pass without reaching target."""
    a = np.array(a, dtype=float)
    load = float(load)
    q = _residual(problem, a, 1.0) - _residual(problem, a, 0.0)
    step_a, step_load = a - previous[1], load - previous[0]
    if step_load == 0.0 or not np.any(step_a):
        raise ValueError("previous must be another equilibrium on the path (a different load and state)")
    psi2 = float(step_a @ step_a) / step_load ** 2
    ds0 = ds = 0.5 * np.sqrt(2.0 * float(step_a @ step_a))
    # the corrector's tolerance is the load-control one of an increment as long as the last, so the states on the
    # path are as accurate as load control's (newton.follow_load_path's "tangent": relative to |r(a, load')|)
    tolerance = max(options.residual_rtol * abs(step_load) * np.linalg.norm(q), options.residual_atol)
    iterations = failures = steps = halvings = 0
    limit_load, lowest_load, past_limit = load, np.inf, False
    for _ in range(max_steps + max_halvings * max_steps):
        if steps >= max_steps:
            break
        corrected, used = _step(problem, a, load, q, psi2, ds, step_a, step_load, tolerance, options, max_iterations)
        iterations += used
        if corrected is None:
            failures += 1
            halvings += 1
            if halvings > max_halvings:
                raise LoadStepError(f"arc length stalled: {max_halvings} halvings of the arc length failed in a row "
                                    f"from {load:.6g}", load, a)
            ds *= 0.5
            continue
        new_a, new_load = corrected
        steps += 1
        halvings = 0
        step_a, step_load = new_a - a, new_load - load
        if (new_load - target) * (load - target) <= 0.0:
            # passed the target: Newton at it from the secant, on the far branch (the near one ends below it)
            guess = a + (target - load) / step_load * step_a
            start = _evaluate(problem, guess, target)
            if start is None:
                raise LoadStepError(f"arc length: the secant at {target:g} is infeasible", new_load, new_a)
            result, info = _newton(problem, guess, start, target, options, reference=tolerance / options.residual_rtol,
                                   roundoff=True, chord=True)
            iterations += info.iterations
            if not info.converged:
                raise LoadStepError(f"arc length: Newton at {target:g} from the path's secant failed "
                                    f"({info.reason})", new_load, new_a)
            return result, ArcLengthInfo(steps, iterations, failures, limit_load,
                                         lowest_load if past_limit else float("nan"))
        a, load = new_a, new_load
        if path is not None:
            path.append((load, a))
        if step_load < 0:
            past_limit = True
        if past_limit:
            lowest_load = min(lowest_load, load)
        else:
            limit_load = max(limit_load, load)
        if used <= GROW_ITERATIONS:
            ds = min(GROWTH * ds, MAX_GROWTH * ds0)
    raise LoadStepError(f"arc length: {max_steps} steps from the limit point did not reach {target:g} pN (last "
                        f"{load:.6g})", load, a)


def _step(problem, a, load, q, psi2, ds, step_a, step_load, tolerance, options, max_iterations):
    """One arc-length step of length ds from the equilibrium (load, a) after the step (step_a, step_load): the
    converged (a, load) or None, and the corrector iterations used."""
    try:
        t = TangentSolver(problem.tangent(a, load)).solve(q)  # da/dload on the path
    except RuntimeError:  # a singular tangent: exactly at the fold
        return None, 0
    forward = 1.0 if float(step_a @ t) + psi2 * step_load >= 0.0 else -1.0
    Dl = forward * ds / np.sqrt(float(t @ t) + psi2)
    Da = Dl * t
    da = None
    for iteration in range(max_iterations + 1):
        if not problem.feasible(a + Da):
            return None, iteration
        r = _residual(problem, a + Da, load + Dl)
        if r is None:
            return None, iteration
        norm = np.linalg.norm(r)
        # converged as newton._converged with roundoff: the residual below the tolerance, or within ROUNDOFF_MARGIN
        # of it (its round-off floor), after a correction below increment_rtol
        if da is not None and norm <= ROUNDOFF_MARGIN * tolerance and np.linalg.norm(da) <= (
                options.increment_rtol * max(np.linalg.norm(a + Da), np.linalg.norm(Da))):
            return (a + Da, load + Dl), iteration
        if iteration == max_iterations:
            break
        g = float(Da @ Da) + psi2 * Dl ** 2 - ds ** 2
        try:
            solver = TangentSolver(problem.tangent(a + Da, load + Dl))
            x_r, x_q = solver.solve(r), solver.solve(q)
        except RuntimeError:
            return None, iteration + 1
        denominator = 2.0 * (float(Da @ x_q) + psi2 * Dl)
        dl = -(g + 2.0 * float(Da @ x_r)) / denominator if denominator != 0.0 else np.nan
        da = x_r + dl * x_q
        if not (np.all(np.isfinite(da)) and np.isfinite(dl)):
            return None, iteration + 1
        Da, Dl = Da + da, Dl + dl
    return None, max_iterations
