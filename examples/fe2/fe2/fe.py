"""The macroscopic problem: total-Lagrangian finite strain on trilinear hexahedra (scikit-fem).

Residual    R(u)[δu]   = ∫ P(F) : ∇δu dX            (internal forces; no body forces or tractions)
Tangent     K(u)[δu,Δu] = ∫ ∇δu : A(F) : ∇Δu dX     A_iJkL = ∂P_iJ/∂F_kL
with F = I + ∇u (∇ with respect to the reference coordinates X) at each Gauss point (2×2×2 per
hexahedron unless a quadrature is given). Dirichlet conditions prescribe displacements g(λ) on
the dofs D as functions of the load factor λ(t); everything else is traction free.

Two ways to get P and A at the quadrature points (`Model`):
- FmuModel: from the material points (one FMU instance per quadrature point, possibly on other
  MPI ranks): P and A arrays enter the scikit-fem forms as fields;
- DirectNeoHookean: the compressible neo-Hookean law written in scikit-fem forms (verification:
  the FMU's `neo-hookean` model is the same law, so both must give the same displacements).

Lengths in mm, stresses in Pa, so forces are in Pa·mm² = µN.
"""
import time
from dataclasses import dataclass, field

import numpy as np
from skfem import Basis, BilinearForm, ElementHex1, ElementVector, LinearForm, condense, solve
from skfem.helpers import ddot, det, grad, inv, mul, trace, transpose

I3 = np.eye(3)


@LinearForm
def _internal_force(v, w):
    return ddot(w.P, grad(v))


@BilinearForm
def _tangent_form(u, v, w):
    return ddot(np.einsum("ijkl...,kl...->ij...", w.A, grad(u)), grad(v))


@dataclass
class Problem:
    """A macroscopic boundary-value problem.

    `dirichlet(lam)` gives the prescribed displacement (mm) of every dof in `fixed` at load factor
    lam; `reaction_dofs` maps a name to the dofs whose internal forces sum to a reported reaction
    (µN); `load(t)` is the load factor at time t (s), piecewise linear through `breakpoints`.
    """

    name: str
    basis: Basis
    fixed: np.ndarray
    dirichlet: object
    reaction_dofs: dict
    load_times: list
    load_factors: list
    info: dict = field(default_factory=dict)

    @property
    def mesh(self):
        return self.basis.mesh

    @property
    def n_points(self):
        return self.basis.nelems * self.basis.X.shape[1]

    @property
    def free(self):
        return np.setdiff1d(np.arange(self.basis.N), self.fixed)

    def load(self, t):
        return float(np.interp(t, self.load_times, self.load_factors))

    def deformation_gradients(self, u):
        """F = I + ∇u at every quadrature point, global point order (element-major), (N, 3, 3)."""
        g = self.basis.interpolate(u).grad  # (3, 3, nelems, nqp)
        return (g.transpose(2, 3, 0, 1) + I3).reshape(-1, 3, 3)

    def to_fields(self, P, A=None):
        """Global point arrays (N, 3, 3[, 3, 3]) to scikit-fem field layout (..., nelems, nqp)."""
        ne, nq = self.basis.nelems, self.basis.X.shape[1]
        P = np.ascontiguousarray(P.reshape(ne, nq, 3, 3).transpose(2, 3, 0, 1))
        if A is None:
            return P
        return P, np.ascontiguousarray(A.reshape(ne, nq, 3, 3, 3, 3).transpose(2, 3, 4, 5, 0, 1))

    def internal_force(self, P):
        return _internal_force.assemble(self.basis, P=self.to_fields(P))

    def stiffness(self, A):
        return _tangent_form.assemble(self.basis, A=self.to_fields(np.zeros((len(A), 3, 3)), A)[1])

    def reactions(self, R):
        return {name: float(np.sum(R[dofs])) for name, dofs in self.reaction_dofs.items()}


def hex_basis(mesh, quadrature=None):
    """Vector trilinear basis, 2×2×2 Gauss points (or the given (X, W) reference quadrature)."""
    if quadrature is not None:
        return Basis(mesh, ElementVector(ElementHex1()), quadrature=quadrature)
    return Basis(mesh, ElementVector(ElementHex1()), intorder=3)


class FmuModel:
    """P and A from material points (`points`: SerialPoints or DistributedPoints, global order).

    tangent = "consistent": A from fmi2GetDirectionalDerivative at every iterate (Newton);
    tangent = "initial": the reference-state tangent A(F = I) for every iterate (modified Newton).
    """

    def __init__(self, problem, points, tangent="consistent"):
        if tangent not in ("consistent", "initial"):
            raise ValueError(f"tangent must be 'consistent' or 'initial', not {tangent!r}")
        self.problem, self.points, self.tangent = problem, points, tangent
        self.A0 = points.initial_tangent()
        self.K0 = problem.stiffness(self.A0)
        self.last_P = np.zeros((problem.n_points, 3, 3))

    def reference_stiffness(self):
        return self.K0

    def linearize(self, u, t, h):
        """R(u), K(u) of the step t -> t + h, and the material points' failures (a list)."""
        pb = self.problem
        t0 = time.perf_counter()
        P, A, failures = self.points.evaluate(pb.deformation_gradients(u), t, h)
        t1 = time.perf_counter()
        TIMERS["material"] += t1 - t0
        if failures:
            return None, None, failures
        self.last_P, self.last_A = P, A
        R = pb.internal_force(P)
        K = self.K0 if self.tangent == "initial" else pb.stiffness(A)
        TIMERS["assembly"] += time.perf_counter() - t1
        return R, K, []

    def commit(self):
        self.points.commit()


@dataclass
class _Failure:
    index: int
    message: str

    def __repr__(self):
        return f"point {self.index}: {self.message}"


class DirectNeoHookean:
    """The compressible neo-Hookean law W = μ/2 (tr C − 3) − μ ln J + λ/2 (ln J)² in scikit-fem
    forms (μ, λ in Pa), independent of the FMU: P = μ (F − F⁻ᵀ) + λ ln J F⁻ᵀ and its linearisation
    dP[H] = μ H + (μ − λ ln J) F⁻ᵀ Hᵀ F⁻ᵀ + λ tr(F⁻¹ H) F⁻ᵀ."""

    def __init__(self, problem, mu, lam):
        self.problem, self.mu, self.lam = problem, float(mu), float(lam)
        mu_, lam_ = self.mu, self.lam

        @LinearForm
        def residual(v, w):
            P = mu_ * (w.F - w.FinvT) + lam_ * w.lnJ * w.FinvT
            return ddot(P, grad(v))

        @BilinearForm
        def tangent(du, v, w):
            H = grad(du)
            dP = (mu_ * H + (mu_ - lam_ * w.lnJ) * mul(w.FinvT, mul(transpose(H), w.FinvT))
                  + lam_ * trace(mul(w.Finv, H)) * w.FinvT)
            return ddot(dP, grad(v))

        self._residual, self._tangent = residual, tangent
        self.last_P = np.zeros((problem.n_points, 3, 3))
        self.K0 = self._linearize(np.zeros(problem.basis.N))[1]

    def _fields(self, u):
        F = grad(self.problem.basis.interpolate(u)) + I3[:, :, None, None]
        J = det(F)
        if not np.all(J > 0):
            return None, J
        Finv = inv(F)
        return {"F": F, "Finv": Finv, "FinvT": transpose(Finv), "lnJ": np.log(J)}, J

    def _linearize(self, u):
        t0 = time.perf_counter()
        try:
            return self._linearize_fields(u)
        finally:
            TIMERS["assembly"] += time.perf_counter() - t0

    def _linearize_fields(self, u):
        fields, J = self._fields(u)
        if fields is None:
            bad = int(np.flatnonzero(J.ravel() <= 0)[0])
            return None, None, [_Failure(bad, f"det F = {J.ravel()[bad]:.3g} <= 0")]
        b = self.problem.basis
        R = self._residual.assemble(b, **fields)
        K = self._tangent.assemble(b, **fields)
        Ff = fields["F"]
        P = self.mu * (Ff - fields["FinvT"]) + self.lam * fields["lnJ"] * fields["FinvT"]
        self.last_P = P.transpose(2, 3, 0, 1).reshape(-1, 3, 3)
        return R, K, []

    def reference_stiffness(self):
        return self.K0

    def linearize(self, u, t, h):
        return self._linearize(u)

    def commit(self):
        pass


@dataclass
class Settings:
    """Macroscopic solver settings. Convergence: ‖R_free‖ ≤ rtol · max(‖R_fixed‖, ‖R_free⁽⁰⁾‖)
    or ‖R_free‖ ≤ atol (µN)."""

    dt: float = 1.0
    rtol: float = 1e-10
    atol: float = 1e-14
    max_iterations: int = 12
    max_cuts: int = 8
    max_total_cuts: int = 64
    min_dt: float = 1e-6
    print_iterations: bool = True
    # a Newton increment at which a material point fails (fmi2Discard/fmi2Error) is halved up to
    # this many times before the step is cut: the failure is often the increment's, not the
    # step's (an RVE with cells can reject an overshooting iterate at any time step)
    max_backtracks: int = 4


class StepFailed(RuntimeError):
    """A step that could not be completed after the allowed cuts; `partial` holds what run()
    had converged until then (the dict run() returns), so that a caller can still write it."""

    def __init__(self, message, partial=None):
        super().__init__(message)
        self.partial = partial


TIMERS = {"material": 0.0, "assembly": 0.0, "linear_solve": 0.0}


def _timed_solve(*args):
    t0 = time.perf_counter()
    x = solve(*args)
    TIMERS["linear_solve"] += time.perf_counter() - t0
    return x


def _solve_step(problem, model, u_n, K_n, t, h, s, log):
    """Newton iterations of one macroscopic step t -> t + h from the converged u_n.

    Returns (u, K, record) on convergence, or (None, None, record) with record['reason']."""
    D, I = problem.fixed, problem.free
    lam = problem.load(t + h)
    du = np.zeros(problem.basis.N)
    du[D] = problem.dirichlet(lam) - u_n[D]
    # tangent predictor: the prescribed increment spread by the converged tangent
    if len(I):
        du = _timed_solve(*condense(K_n, np.zeros(problem.basis.N), x=du, D=D))
    u = u_n + du
    residuals = []
    ref = None
    backtracks = 0
    R, K, failures = model.linearize(u, t, h)
    for k in range(s.max_iterations + 1):
        if failures:
            reason = f"material point failure at iterate {k}: {failures[0]!r}" + (
                f" (and {len(failures) - 1} more)" if len(failures) > 1 else "")
            return None, None, {"residuals": residuals, "reason": reason, "backtracks": backtracks}
        r = float(np.linalg.norm(R[I])) if len(I) else 0.0
        if ref is None:
            ref = max(float(np.linalg.norm(R[D])), r)
        residuals.append(r)
        if s.print_iterations:
            log(f"    iter {k:2d}  |R_free| = {r:.6e} µN   |R_free|/ref = {r / ref if ref else 0.0:.3e}")
        if not np.isfinite(r):
            return None, None, {"residuals": residuals, "reason": f"non-finite residual at iterate {k}"}
        if r <= max(s.rtol * ref, s.atol):
            return u, K, {"residuals": residuals, "reference": ref, "lambda": lam, "R": R,
                          "backtracks": backtracks}
        if k == s.max_iterations:
            break
        du = _timed_solve(*condense(K, -R, D=D))
        alpha = 1.0
        for back in range(s.max_backtracks + 1):
            R, K, failures = model.linearize(u + alpha * du, t, h)
            if not failures or back == s.max_backtracks:
                break
            alpha *= 0.5
            backtracks += 1
            if s.print_iterations:
                log(f"    iter {k + 1:2d}  {len(failures)} material point(s) failed: increment halved to {alpha:g}")
        u = u + alpha * du
    return None, None, {"residuals": residuals, "backtracks": backtracks,
                        "reason": f"no convergence in {s.max_iterations} iterations (|R| = {residuals[-1]:.3e})"}


def newton_study(problem, model, settings, log=print):
    """The Newton iterations of one step from the reference state to the first load time,
    without step cutting: returns the residual norms relative to the reference, and whether the
    step converged (or the reason it did not)."""
    t1 = float(problem.load_times[1])
    u, _, rec = _solve_step(problem, model, np.zeros(problem.basis.N), model.reference_stiffness(),
                            0.0, t1, settings, log)
    ref = rec.get("reference") or (rec["residuals"][0] if rec["residuals"] else 1.0)
    return [r / ref for r in rec["residuals"]], rec.get("reason", "converged")


def run(problem, model, settings, log=print, on_step=None):
    """Load stepping from t = 0 to the last load time with step cutting.

    A step whose Newton iterations fail (a material point reports Discard or Error, or no
    convergence) is retried with half the step from the same converged state (the material points
    restore theirs at the next evaluation); after two consecutive successes the step grows back
    (×2, up to settings.dt). The step never jumps over a load breakpoint.

    Returns dict(u, history) where history has one entry per converged step."""
    s = settings
    u = np.zeros(problem.basis.N)
    K = model.reference_stiffness()
    t, t_end = 0.0, float(problem.load_times[-1])
    h = s.dt
    history = []
    cuts_in_a_row, successes, total_cuts = 0, 0, 0
    cut_reasons = []
    step = 0
    if on_step is not None:
        on_step(0, 0.0, u, None, model)
    eps = 1e-12 * max(1.0, t_end)
    step_start = time.perf_counter()
    while t < t_end - eps:
        nxt = min([b for b in problem.load_times if b > t + eps] + [t_end])
        h_try = min(h, nxt - t)
        if nxt - (t + h_try) < 1e-9 * h_try:
            h_try = nxt - t
        log(f"step {step + 1}: t = {t:.6g} -> {t + h_try:.6g} s (lambda = {problem.load(t + h_try):.6g})")
        u_new, K_new, rec = _solve_step(problem, model, u, K, t, h_try, s, log)
        if u_new is None:
            total_cuts += 1
            cuts_in_a_row += 1
            successes = 0
            log(f"  cut: {rec['reason']}; retrying with dt = {h_try / 2:.6g} s")
            cut_reasons.append({"time": t, "dt": h_try, "reason": rec["reason"]})
            if cuts_in_a_row > s.max_cuts or total_cuts > s.max_total_cuts or h_try / 2 < s.min_dt:
                raise StepFailed(f"step from t = {t} s failed after {cuts_in_a_row} cuts: {rec['reason']}",
                                 {"u": u, "history": history, "cuts": total_cuts, "cut_reasons": cut_reasons})
            h = h_try / 2
            continue
        model.commit()
        cuts_in_a_row = 0
        successes += 1
        step += 1
        t += h_try
        u = u_new
        K = K_new
        now = time.perf_counter()
        rec.update(step=step, time=t, dt=h_try, iterations=len(rec["residuals"]) - 1,
                   reactions=problem.reactions(rec.pop("R")), cuts_so_far=total_cuts,
                   wall_s=now - step_start)
        step_start = now
        history.append(rec)
        if on_step is not None:
            on_step(step, t, u, rec, model)
        if successes >= 2 and h < s.dt:
            h = min(2 * h, s.dt)
            successes = 0
    return {"u": u, "history": history, "cuts": total_cuts, "cut_reasons": cut_reasons}
