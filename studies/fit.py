"""`python -m studies.fit SCENE --data FILE.csv --out DIR [--set ...] [--resume] [--executor E --workers N]`.

Fits the spectrin network's stiffness to a measured curve (diameters against load, studies.fit_data) by least
squares through full model runs of the scene, and reports the small-strain shear modulus mu_0 with a 95 % interval.

The parameter is the stiffness factor s of the network: the WLC persistence length p = p_scene / s at fixed L_max and
L_0 (eqs. 16-18; `stiffened`). Each model run is the scene with its final load set to the data's largest load; the
model curve (the rest state and every step) is interpolated in load at the data's loads by a cubic spline
(`interpolate`). Runs are cached in DIR/runs/<hash of the resolved scene>/, so a refit costs no run it has made;
independent runs (a point and its finite-difference neighbour, the interval's ends) go through one executor
(coupling.executors). A coupled scene should take the IGA field (scenes/electrodeformation_iga.toml): the FEM field's
gmsh meshes change with the membrane by discrete steps, and measured on the coarse electro-deformation scene (p = 2,
8 x 8, P1, h = 0.8 um) a 0.1 % stiffer network moved the 2 V axial diameter by +0.064 um (against -0.004 um
expected), where the IGA field's finite differences at 0.1 % and 1 % agree to 0.3 %. Bad data or options: a
one-line error and exit 2 (as coupling.run); a fit whose best run cannot reach the data's largest load: exit 1.
"""
from __future__ import annotations

import copy
import hashlib
import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as coupling.run: the shell's solves gain nothing from threads

import numpy as np
from scipy import optimize, stats
from scipy.interpolate import CubicSpline

from coupling import api
from coupling.errors import RunFailed
from coupling.executors import make_executor, run_all
from studies.fit_data import DIAMETERS, MeasuredCurve, read_curve
from coupling.materials import parameter_set
from coupling.outputs import write_atomic
from coupling.run import INPUT_ERROR, RUN_FAILED, _Parser
from coupling.scene import SceneError, effects
from shell_iga.constitutive import small_strain_moduli

# (section, final-load key, unit) of the scenes' loads: the bead force, the electrodes' voltage, the uniform field
LOADS = {"tweezers": ("tweezers", "force_pN", "pN"), "electrodes": ("electric", "voltage_V", "V"),
         "uniform": ("electric", "field_V_per_m", "V/m")}
LOG_FACTOR_BOUNDS = (np.log(0.1), np.log(10.0))  # set 1 x [0.1, 10] = 0.6-63 uN/m, beyond the RBCs' measured 2-15
FD_STEP = 1e-3
"""Forward-difference step in log s. Its truncation error (relative ~1e-3 on the Jacobian) changes the interval's
width by ~0.1 % and not the optimum; smaller steps meet the runs' own noise: the shell is solved to 1e-8, but a
coupled run's fixed point only to 1e-3 (the IGA field's derivatives at steps 1e-3 and 1e-2 differ by 0.3 %)."""
LOG_FACTOR_RESOLUTION = 1e-4
"""The grid of log s that runs are made on. The optimiser's last trial points differ by 1e-7 to 1e-5 (measured:
tweezers with 2 % noise, two runs at s = 1.233144; electro-deformation, four runs within s = 1.23986-1.24111, below
the coupled runs' own 1e-3 fixed-point tolerance), while 1e-4 in log s moves the diameters by under 5e-4 um, under a
500th of a 2 % SD; so points that close share one run and the optimiser, seeing no decrease, stops."""
FAILED_RESIDUAL = 1e3
"""Residual (in SDs, or um) of a data point beyond the load a run reached: a soft network can leave the WLC domain
before the data's largest load. The trust region then rejects the step and shrinks, as for any worse point."""
CONFIDENCE = 0.95


def load_of(scene: dict) -> tuple[str, str, str]:
    """(section, key, unit) of the scene's final load; a scene without the network (nothing to fit) is refused."""
    fx = effects(scene)
    if "membrane" not in fx:
        raise SceneError(f"scene.effects = {sorted(fx)}: no membrane, so no network stiffness to fit")
    return LOADS["tweezers" if "tweezers" in fx else scene["electric"]["applied"]]


def prepared(scene: dict, final_load: float | None = None) -> dict:
    """The scene as a model run of the fit: its final load set to `final_load`, no ParaView surfaces (a fit makes
    tens of runs and reads only their diameters) and no measured overlay."""
    section, key, _ = load_of(scene)
    scene = copy.deepcopy(scene)
    if final_load is not None:
        scene[section][key] = float(final_load)
    scene["output"].update(surface_samples_per_element=0, measured_csv="")
    return api.scene_from_dict(scene)


def stiffened(scene: dict, factor: float) -> dict:
    """The scene with its spectrin network `factor` times stiffer: persistence length p / factor.

    Why p: the link energy (eq. 16) is k_B T L_max / (4 p) times a function of the stretch, and the plaquette
    constant C_q (eq. 17, from the stress-free condition) is proportional to the link's w_sl'(1), so dividing p by s
    multiplies the whole network term by s and nothing else: the small-strain shear modulus scales by s exactly
    (small_strain_moduli, set 1: 6.2538 -> 7.8172 uN/m at s = 1.25, ratio 1.25000), while L_max and L_0, which set
    where the links stiffen (the curve's shape at large strain), stay. The area modulus K = k_s + 2 mu_0 gains only
    the network's part (set 1: k_s = 435.9 of K = 448.5 uN/m is the area penalty, which s leaves alone)."""
    p_nm = persistence_nm(scene, factor)
    scene = copy.deepcopy(scene)
    scene["material"]["persistence_nm"] = p_nm
    return api.scene_from_dict(scene)


def persistence_nm(scene: dict, factor: float) -> float:
    """The persistence length [nm] of the scene's network made `factor` times stiffer."""
    return 1e3 * parameter_set(scene["material"]).p / factor


def moduli(scene: dict) -> tuple[float, float]:
    """(shear, area) small-strain moduli of the scene's material, uN/m = pN/um."""
    mu, k = small_strain_moduli(parameter_set(scene["material"]))
    return float(mu), float(k)


def run_key(scene: dict) -> str:
    """The cache key of a model run: a hash of its resolved scene (every key, defaults included)."""
    return hashlib.sha256(json.dumps(scene, sort_keys=True).encode()).hexdigest()[:16]


def _curve(results: api.Results) -> dict:
    """The model curve of a run: load and diameters over the rest state and every converged step, and whether it
    reached its final load."""
    curve = {c: results.column(c) for c in ("load",) + DIAMETERS}
    curve["complete"] = results.complete
    return curve


def cached_curve(scene: dict, folder: Path) -> dict | None:
    """The curve of a finished run of exactly this scene in `folder` (complete, or stopped by a failed step: a
    failure is a result too), or None."""
    try:
        results = api.Results.load(folder)
    except FileNotFoundError:
        return None
    if results.scene != scene or not (results.complete or results.stopped):
        return None
    return _curve(results)


def model_curve(scene: dict, folder: Path, resume: bool = False) -> dict:
    """Run the scene into `folder` (or read it when cached there) and return its curve. `resume` continues a run
    that was interrupted there (coupling.run --resume) instead of starting it again."""
    folder = Path(folder)
    cached = cached_curve(scene, folder)
    if cached is not None:
        return cached
    resume = resume and (folder / "results.json").exists() and api.Results.load(folder).scene == scene
    try:
        api.run(scene, folder, overwrite=not resume, resume=resume)
    except RunFailed:
        pass  # its converged steps and the `stopped` record are in the folder
    return _curve(api.Results.load(folder))


def _model_job(job: tuple) -> tuple[dict, float]:
    """One model run in a worker (picklable for the process and mpi executors): its curve and wall time."""
    t0 = time.perf_counter()
    return model_curve(*job), time.perf_counter() - t0


def interpolate(curve: dict, column: str, loads: np.ndarray) -> np.ndarray:
    """The model's `column` at `loads` by a cubic spline through the rest state and the steps.

    Why interpolate rather than put a step on every data load: measured loads are irregular (the Mills data's
    15.9, 19.4, 30.3 ... pN), and a step grid through all of them would multiply the steps. The curve is smooth in
    the load except in the first step, where the unloaded cell's soft response bends it most: measured against a
    64-step run at the Mills loads (default tweezers scene to 193 pN), the spline through 16 steps is off by 0.018
    um at 16 pN and under 0.005 um from 30 pN on, through 32 steps by under 0.001 um everywhere (test_fit checks
    the coarse scene), against the Mills data's scatter of 0.6-1.8 um either side; data at the model's own steps
    are matched exactly. Loads beyond the run's last converged step are NaN (see FAILED_RESIDUAL)."""
    if curve["load"].size < 2:  # the first step failed: the rest state alone
        return np.full(np.shape(loads), np.nan)
    values = CubicSpline(curve["load"], curve[column])(loads)
    return np.where(loads <= curve["load"][-1] * (1 + 1e-12), values, np.nan)


def residuals(curve: dict, data: MeasuredCurve) -> np.ndarray:
    """(model - data) / SD per data value, column after column (in um when unweighted)."""
    model = np.concatenate([interpolate(curve, c, data.load) for c in data.columns])
    r = (model - data.stacked) * data.weights
    return np.where(np.isfinite(r), r, FAILED_RESIDUAL)


@dataclass
class Evaluations:
    """The model runs of one fit, memoised by log s: each run once, new runs batched through the executor."""

    base: dict
    data: MeasuredCurve
    runs_dir: Path
    executor: object
    resume: bool = False
    verbose: bool = True
    curves: dict = field(default_factory=dict)  # log s -> curve
    log: list = field(default_factory=list)  # one record per model run used

    def ensure(self, log_factors) -> None:
        """Every log s of the list has a curve: cached ones are read, the others run together."""
        todo = {}
        for x in dict.fromkeys(float(v) for v in log_factors):
            if x in self.curves:
                continue
            scene = stiffened(self.base, float(np.exp(x)))
            folder = self.runs_dir / run_key(scene)
            cached = cached_curve(scene, folder)
            if cached is None:
                todo[x] = (scene, folder)
            else:
                self._record(x, folder, cached, 0.0, cached=True)
        jobs = [(scene, folder, self.resume) for scene, folder in todo.values()]
        xs = list(todo)
        run_all(self.executor, _model_job, jobs,
                on_done=lambda i, out: self._record(xs[i], jobs[i][1], out[0], out[1], cached=False))

    def _record(self, x: float, folder: Path, curve: dict, wall_s: float, cached: bool) -> None:
        self.curves[x] = curve
        factor = float(np.exp(x))
        entry = {"stiffness_factor": factor, "persistence_nm": persistence_nm(self.base, factor),
                 "folder": str(folder), "cached": cached, "complete": bool(curve["complete"]),
                 "cost": sum_of_squares(curve, self.data), "wall_s": wall_s}
        self.log.append(entry)
        if self.verbose:
            how = "cached" if cached else f"run {sum(not e['cached'] for e in self.log):2d}, {wall_s:6.1f} s"
            print(f"[fit] s = {factor:.6f} (mu0 {factor * moduli(self.base)[0]:.4f} uN/m): "
                  f"sum r^2 = {entry['cost']:.6g}{'' if curve['complete'] else '  (stopped before the last load)'}"
                  f"  [{how}]", flush=True)

    @staticmethod
    def points(x) -> tuple[float, float]:
        """The run's log s, on a grid of LOG_FACTOR_RESOLUTION, and its finite-difference neighbour."""
        x0 = float(np.round(x[0] / LOG_FACTOR_RESOLUTION) * LOG_FACTOR_RESOLUTION)
        return x0, float(np.round((x0 + FD_STEP) / LOG_FACTOR_RESOLUTION) * LOG_FACTOR_RESOLUTION)

    def residual(self, x) -> np.ndarray:
        # the finite-difference neighbour runs beside the point: least_squares asks for the Jacobian at every
        # accepted point, and two runs in parallel cost one run's wall time
        x0, x1 = self.points(x)
        self.ensure([x0, x1])
        return residuals(self.curves[x0], self.data)

    def jacobian(self, x) -> np.ndarray:
        x0, x1 = self.points(x)
        self.ensure([x0, x1])
        return ((residuals(self.curves[x1], self.data) - residuals(self.curves[x0], self.data)) / (x1 - x0))[:, None]


def confidence_interval(jac: np.ndarray, r: np.ndarray, weighted: bool,
                        columns: int = 1) -> tuple[float, float, float]:
    """(half-width in log s, residual variance, quantile) of the 95 % interval from the linearised model; r and jac
    hold `columns` equally long columns (axial, transverse) one after the other.

    Weighted by SDs: the SDs are the errors as long as chi^2/dof <= 1, normal quantile; a larger chi^2/dof says the
    SDs (or the model) fall short, and the variance is scaled by it (the Birge ratio squared), Student's t quantile.
    Unweighted: each column's own residual variance RSS_c / (m_c - m_c / m) stands for its errors (a systematic
    misfit of one column must not be pooled into the other's scatter) and enters the sandwich
    J^T Sigma J / (J^T J)^2 of the unweighted least-squares estimate; Student's t quantile with m - 1 degrees of
    freedom. The variance returned is J^T Sigma J / J^T J, the pooled RSS / (m - 1) for one column."""
    dof = r.size - 1
    jj = float(jac[:, 0] @ jac[:, 0])
    if not jj > 0:
        raise RunFailed("the residuals do not change with the network stiffness at the optimum (zero Jacobian): the "
                        "data do not determine it (loads too small, or every run stopped early); no interval")
    if weighted:
        variance = max(1.0, float(r @ r) / dof)
    else:
        m = r.size
        sigma = np.concatenate([np.full(len(c), c @ c / (len(c) - len(c) / m)) for c in np.split(r, columns)])
        variance = float(jac[:, 0] ** 2 @ sigma) / jj
    normal = weighted and variance == 1.0  # errors known: no variance estimated
    quantile = float(stats.norm.ppf(0.5 + CONFIDENCE / 2) if normal else stats.t.ppf(0.5 + CONFIDENCE / 2, dof))
    return quantile * float(np.sqrt(variance / jj)), variance, quantile


def profile_ends(increase, x: float, half: float, target: float, rtol: float = 0.01, max_iter: int = 3) -> list:
    """The ends of {x': S(x') - S(x) <= target} (the profile, likelihood-ratio interval of the one parameter log s),
    from the linearised ends x -+ half. increase(list of x') -> S(x') - S(x) for each, one call per iteration (the
    two sides' model runs go together). Each side is the secant method on sqrt(increase), which is |x' - x| times a
    constant for a linear model, so the first step from (x, 0) is exact for a quadratic S; an end is kept once
    sqrt(increase / target) is within rtol of 1 (or after max_iter runs per side)."""
    root = np.sqrt(target)
    sides = [[(x, 0.0), (x + sign * half, None)] for sign in (-1, 1)]
    for _ in range(max_iter + 1):
        todo = [k for k, side in enumerate(sides) if side[-1][1] is None]
        if not todo:
            break
        for k, value in zip(todo, increase([sides[k][-1][0] for k in todo])):
            sides[k][-1] = (sides[k][-1][0], float(np.sqrt(max(value, 0.0))))
        for side in sides:
            (a, fa), (b, fb) = side[-2], side[-1]
            if abs(fb / root - 1) <= rtol or len(side) > max_iter + 1:
                continue
            # a flat side steps as far again; a step across x halves the distance instead
            new = b + ((root - fb) * (b - a) / (fb - fa) if fb != fa else b - a)
            side.append((new if (new - x) * (b - x) > 0 else x + (b - x) / 2, None))
    return [side[-1][0] if side[-1][1] is not None else side[-2][0] for side in sides]


def sum_of_squares(curve: dict, data: MeasuredCurve) -> float:
    r = residuals(curve, data)
    return float(r @ r)


def summary(base: dict, data: MeasuredCurve, x: float, ends: list, r: np.ndarray, variance: float,
            quantile: float) -> dict:
    """fit.json's answer: the factor, the moduli and their intervals, the misfit and how the interval was made."""
    mu_scene = moduli(base)[0]
    factor, interval = float(np.exp(x)), [float(np.exp(e)) for e in ends]
    weighted = data.sd is not None
    return {
        "data": data.source, "columns": list(data.columns), "n_points": int(data.load.size), "weighted": weighted,
        "load_unit": load_of(base)[2], "stiffness_factor": factor, "stiffness_factor_interval": interval,
        "persistence_nm": persistence_nm(base, factor),
        "shear_modulus_uN_per_m": factor * mu_scene, "interval_uN_per_m": [s * mu_scene for s in interval],
        "shear_modulus_scene_uN_per_m": mu_scene,
        "area_modulus_uN_per_m": moduli(stiffened(base, factor))[1],
        "area_modulus_interval_uN_per_m": [moduli(stiffened(base, s))[1] for s in interval],
        "confidence": CONFIDENCE,
        "interval_method": "linearised: Jacobian of the residuals in log s, " + (
            ("SDs as the errors, normal quantile" if variance == 1.0 else
             "SDs scaled by sqrt(chi^2/dof) > 1 (Birge), Student t quantile") if weighted else
            "each column's residual variance RSS_c/(m_c - m_c/m) in the sandwich, Student t quantile"),
        "quantile": quantile, "residual_variance": variance,
        "chi_square" if weighted else "residual_sum_of_squares_um2": float(r @ r),
        **({"chi_square_per_dof": float(r @ r) / (r.size - 1)} if weighted else
           {"residual_variance_per_column_um2": [float(c @ c) / (len(c) - len(c) / r.size)
                                                 for c in np.split(r, len(data.columns))]}),
        "residual_norm": float(np.linalg.norm(r)), "degrees_of_freedom": int(r.size - 1),
    }


def fit(scene: dict, data: MeasuredCurve, out: Path, executor, resume: bool = False, verbose: bool = True) -> dict:
    """The least-squares stiffness factor and its interval; writes DIR/fit.json and DIR/fit.png, returns the json."""
    t0 = time.perf_counter()
    base = prepared(scene, float(data.load.max()))
    evals = Evaluations(base, data, out / "runs", executor, resume, verbose)
    solution = optimize.least_squares(evals.residual, x0=[0.0], jac=evals.jacobian, bounds=LOG_FACTOR_BOUNDS,
                                      method="trf", xtol=1e-6)
    x = evals.points(solution.x)[0]
    best = evals.curves[x]
    if not best["complete"]:
        raise RunFailed(f"the best fit (s = {np.exp(x):.4g}) does not reach the data's largest load "
                        f"{data.load.max():g}; see {out / 'runs'}")
    r = residuals(best, data)
    half, variance, quantile = confidence_interval(evals.jacobian([x]), r, data.sd is not None, len(data.columns))
    ends = [x - half, x + half]
    evals.ensure(ends)  # the curves at the interval's ends: the plot, and the check of the linearisation

    def increase(xs):
        evals.ensure(xs)
        return [sum_of_squares(evals.curves[e], data) - float(r @ r) for e in xs]

    # the same criterion without the linearisation: where S rises by quantile^2 variance (issue 22, item 25)
    profile = profile_ends(increase, x, half, quantile ** 2 * variance)
    mu_scene = moduli(base)[0]
    result = {**summary(base, data, x, ends, r, variance, quantile),
              "stiffness_factor_profile_interval": [float(np.exp(e)) for e in profile],
              "profile_interval_uN_per_m": [float(np.exp(e)) * mu_scene for e in profile],
              # a linear model would raise sum r^2 at the interval's ends by quantile^2 * variance exactly
              "profile_check": {"expected_increase": quantile ** 2 * variance,
                                "increase_at_ends": [sum_of_squares(evals.curves[e], data) - float(r @ r)
                                                     for e in ends]},
              "optimizer": {"nfev": int(solution.nfev), "njev": int(solution.njev or 0),
                            "status": int(solution.status), "message": solution.message},
              "model_runs_new": sum(not e["cached"] for e in evals.log),
              "model_runs_cached": sum(e["cached"] for e in evals.log),
              "model_runs": evals.log, "scene": base, "wall_s": time.perf_counter() - t0}
    write_atomic(out / "fit.json", json.dumps(result, indent=1))  # a killed fit leaves no half a file
    plot_fit(out / "fit.png", data, {"fit": best, "low": evals.curves[ends[0]], "high": evals.curves[ends[1]]},
             result)
    return result


def plot_fit(path: Path, data: MeasuredCurve, curves: dict, result: dict) -> None:
    """The data (with error bars when given), the fitted curve and the curves at the interval's ends."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    lo, hi = result["interval_uN_per_m"]
    for k, (column, color) in enumerate(zip(data.columns, ("C0", "C1"))):
        ax.errorbar(data.load, data.values[column], yerr=None if data.sd is None else data.sd[column], fmt="o",
                    ms=4, color=color, capsize=2, label=f"data, {column.split('_')[0]}")
        ax.plot(curves["fit"]["load"], curves["fit"][column], "-", color=color,
                label=None if k else f"fit, mu0 = {result['shear_modulus_uN_per_m']:.3f} uN/m")
        for end in ("low", "high"):
            ax.plot(curves[end]["load"], curves[end][column], "--", color=color, lw=0.8,
                    label=None if k or end == "high" else f"95 % interval's ends, {lo:.3f} / {hi:.3f} uN/m")
    ax.set_xlabel(f"load [{result['load_unit']}]")
    ax.set_ylabel("diameter [µm]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def prepare_folder(out: Path) -> int:
    """DIR may be new, empty or an earlier fit's (its runs are re-used: their number is returned); anything else,
    a coupling.run folder or a runs/ that holds other files included, is refused."""
    if out.exists() and not out.is_dir():
        raise SceneError(f"--out = {str(out)!r}: is a file, not a folder")
    runs = out / "runs"
    if out.exists() and any(out.iterdir()):
        others = [p.name for p in out.iterdir() if p.name not in ("runs", "fit.json", "fit.png")]
        if others or not runs.is_dir() or any(not (p / "results.json").exists() for p in runs.iterdir()):
            raise SceneError(f"--out = {str(out)!r}: holds files that are not a fit's; choose another folder")
    try:
        runs.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise SceneError(f"--out = {str(out)!r}: cannot be created ({err.strerror})") from None
    return sum(1 for _ in runs.iterdir())


def parse_args(argv=None):
    p = _Parser(prog="python -m studies.fit", description=__doc__.splitlines()[0])
    p.add_argument("scene", help="scene TOML (a tweezers or an electric scene with a shell)")
    p.add_argument("--data", required=True, help="measured curve: CSV with load, axial_um [, transverse_um, SDs]")
    p.add_argument("--out", required=True, help="fit folder: fit.json, fit.png, runs/ (an earlier fit's is re-used)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE")
    p.add_argument("--columns", nargs="+", default=None, metavar="COLUMN",
                   help="the diameters to fit (axial_um, transverse_um; default: every one the data has)")
    p.add_argument("--resume", action="store_true", help="continue model runs that were interrupted in DIR/runs")
    p.add_argument("--executor", default="process", help="serial, process, mpi, dask:ADDRESS or module:callable")
    p.add_argument("--workers", type=int, default=2, help="workers of the process executor (default 2)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        scene = api.load_scene(args.scene, args.overrides)
        load_of(scene)
        data = read_curve(args.data, args.columns)
        out = Path(args.out)
        reused = prepare_folder(out)
        executor = make_executor(args.executor, args.workers)
    except SceneError as err:
        print(f"error: {err}", file=sys.stderr)
        return INPUT_ERROR
    if reused and not args.quiet:
        print(f"[fit] re-using the {reused} model runs cached in {out / 'runs'} (a run of the same resolved scene "
              "is not made again)", flush=True)
    try:
        with executor:
            result = fit(scene, data, out, executor, resume=args.resume, verbose=not args.quiet)
    except (SceneError, RunFailed) as err:
        print(f"error: {err}", file=sys.stderr)
        return INPUT_ERROR if isinstance(err, SceneError) else RUN_FAILED
    lo, hi = result["interval_uN_per_m"]
    plo, phi = result["profile_interval_uN_per_m"]
    print(f"[fit] mu0 = {result['shear_modulus_uN_per_m']:.4f} uN/m, 95 % [{lo:.4f}, {hi:.4f}] linearised, "
          f"[{plo:.4f}, {phi:.4f}] profile (s = "
          f"{result['stiffness_factor']:.5f}; scene {result['shear_modulus_scene_uN_per_m']:.4f} uN/m); "
          f"{result['model_runs_new']} new runs, {result['model_runs_cached']} cached, {result['wall_s']:.1f} s "
          f"-> {out / 'fit.json'}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
