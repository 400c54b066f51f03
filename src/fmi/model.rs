//! The boundary between the FMU and the physics: a material point model.
//!
//! The FMI layer knows nothing of beams. It drives any [`MaterialPoint`]: a model that, given the
//! macroscopic deformation gradient F held over a communication step, advances its hidden state and
//! reports the homogenised stresses and their consistent tangent. The real model is the periodic
//! RVE of collagen fibers; it is registered in exactly one place, [`rve_material_point`].
//!
//! A second, clearly non-default model ships for FMI hosts that want to test their coupling: the
//! compressible neo-Hookean material point [`NeoHookean`] (`model = "neo-hookean"`), an analytic
//! hyperelastic law with an analytic tangent.

use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, SMatrix};

/// The 9×9 tangent dP/dF, flattened row-major in both index pairs: entry `(3·i + J, 3·k + L)`
/// is ∂P_iJ/∂F_kL (zero-based indices), unit Pa.
pub type Tangent = SMatrix<f64, 9, 9>;

/// Work counters of one `do_step` call.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct StepInfo {
    /// Newton iterations summed over the internal time steps of the communication step.
    pub newton_iterations: u32,
    /// Times an internal time step was cut (halved) after a failed Newton solve.
    pub step_cuts: u32,
    /// Internal time steps taken (successful ones).
    pub internal_steps: u32,
}

/// Why a model could not be built, stepped or restored.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum ModelError {
    /// The requested model is not available in this build (e.g. the RVE before it is registered).
    #[error("model not available: {0}")]
    NotAvailable(String),
    /// A parameter is out of its admissible range or cannot be resolved (file not found, ...).
    #[error("invalid parameter {name}: {reason}")]
    InvalidParameter {
        /// The FMI name of the parameter.
        name: String,
        /// Why it was rejected.
        reason: String,
    },
    /// The step could not be completed: the model stopped at the last converged internal time
    /// `reached` (s), t ≤ reached < t + h, and its state is the converged state at that time.
    #[error("step incomplete at t = {reached} s: {reason}")]
    StepIncomplete {
        /// Last successfully reached time, s.
        reached: f64,
        /// Why the step could not go further.
        reason: String,
    },
    /// An input the model cannot accept (the FMU checks det F > 0 before calling the model).
    #[error("invalid input: {0}")]
    InvalidInput(String),
    /// Saved state bytes that do not belong to this model or are corrupt.
    #[error("invalid model state: {0}")]
    InvalidState(String),
}

/// What the FMU needs from a material point model.
///
/// Contract:
/// - after construction the model is in its reference configuration F = I, and every query
///   (stresses, energy, tangent, counters) is valid;
/// - `do_step` holds F constant over [t, t + h] (a step change of F at t, not a ramp) and integrates
///   with the model's own internal time steps; on `Ok` the state is the state at t + h; on
///   `Err(StepIncomplete { reached, .. })` it is the converged state at `reached`; on any other
///   `Err` the state is unchanged;
/// - `restore_state(save_state())` reproduces every later output bit for bit;
/// - `stress_cauchy() = stress_pk1() · Fᵀ / det F` for the F of the last step.
pub trait MaterialPoint: Send {
    /// Advances from t to t + h (s) with the macroscopic deformation gradient held at `f` over the
    /// step; returns the step's work counters.
    fn do_step(&mut self, f: &Matrix3<f64>, t: f64, h: f64) -> Result<StepInfo, ModelError>;
    /// Homogenised first Piola–Kirchhoff stress P, Pa.
    fn stress_pk1(&self) -> Matrix3<f64>;
    /// Homogenised Cauchy stress σ = P Fᵀ / det F, Pa.
    fn stress_cauchy(&self) -> Matrix3<f64>;
    /// Stored strain-energy density per reference volume, Pa (= pN·µm/µm³).
    fn energy_density(&self) -> f64;
    /// dP/dF, the consistent algorithmic tangent of the last communication step (the derivative
    /// of its map F ↦ P with its start state fixed; of the reference state before any step), Pa,
    /// layout of [`Tangent`].
    fn tangent(&self) -> Tangent;
    /// Effect counts (name, value) of the current state or the last step; names are those of
    /// [`EFFECT_COUNTERS`], unlisted names are not exposed by the FMU.
    fn counters(&self) -> Vec<(String, f64)>;
    /// The full hidden state in the model's own versioned byte format.
    fn save_state(&self) -> Vec<u8>;
    /// Replaces the hidden state by one produced by `save_state` of a model built from the same
    /// parameters; rejects foreign or corrupt bytes without changing the state.
    fn restore_state(&mut self, bytes: &[u8]) -> Result<(), ModelError>;
}

/// Builds a material point from the FMU parameters.
pub type ModelFactory = fn(&ModelParameters) -> Result<Box<dyn MaterialPoint>, ModelError>;

/// An effect count the FMU exposes as an Integer output (FMI name, description).
#[derive(Clone, Copy, Debug)]
pub struct CounterSpec {
    /// FMI variable name, also the key in [`MaterialPoint::counters`].
    pub name: &'static str,
    /// Human description for the model description.
    pub description: &'static str,
}

/// Effect counts exposed as outputs, for the effects Homeostat implements. A model that does not
/// run an effect (a scene without it, the neo-Hookean model) reports nothing for it and the output
/// reads 0.
pub const EFFECT_COUNTERS: &[CounterSpec] = &[
    CounterSpec {
        name: "drag.steps",
        description: "Time steps begun by the viscous background since instantiation",
    },
    CounterSpec {
        name: "drag.evaluations",
        description: "Residual evaluations of the viscous background since instantiation",
    },
];

/// Everything a factory may use to build a model, from the FMU parameters (already range-checked by
/// the FMU: lengths, times and tolerances positive, counts ≥ 1).
#[derive(Clone, Debug, PartialEq)]
pub struct ModelParameters {
    /// Model name: `"rve"` (the default) or `"neo-hookean"` (the analytic test model).
    pub model: String,
    /// Scene: the name of a preset shipped in `resources/scenes/NAME.toml`, or a path to a scene
    /// file (relative paths are taken relative to the resource directory).
    pub scene: String,
    /// The FMU's resource directory, if the host gave one.
    pub resource_dir: Option<PathBuf>,
    /// Edge length of the cubic RVE, µm.
    pub edge_length: f64,
    /// Collagen concentration, mg/ml (paper Eq. 1).
    pub concentration: f64,
    /// Seed of the random streams (network generation and stochastic effects).
    pub seed: u64,
    /// Beam elements per fiber.
    pub elements_per_fiber: u32,
    /// Internal time step, s.
    pub internal_time_step: f64,
    /// Absolute Newton tolerance on the residual force, pN.
    pub residual_tolerance: f64,
    /// Absolute Newton tolerance on the displacement increment, µm.
    pub increment_tolerance: f64,
    /// A network file to load instead of generating one (relative to the resource directory).
    pub network_file: Option<PathBuf>,
    /// Shear modulus μ of the neo-Hookean test model, Pa.
    pub neo_hookean_mu: f64,
    /// Lamé constant λ of the neo-Hookean test model, Pa.
    pub neo_hookean_lambda: f64,
}

impl ModelParameters {
    /// Resolves a file parameter: absolute paths as given, relative ones inside the resource dir.
    pub fn resolve_path(&self, name: &str, path: &Path) -> Result<PathBuf, ModelError> {
        let full = if path.is_absolute() {
            path.to_path_buf()
        } else {
            match &self.resource_dir {
                Some(dir) => dir.join(path),
                None => {
                    return Err(ModelError::InvalidParameter {
                        name: name.into(),
                        reason: format!(
                            "relative path {} but the host gave no resource location",
                            path.display()
                        ),
                    })
                }
            }
        };
        if full.is_file() {
            Ok(full)
        } else {
            Err(ModelError::InvalidParameter {
                name: name.into(),
                reason: format!("{} is not a file", full.display()),
            })
        }
    }

    /// The scene file: a preset name (no `/`, no extension) maps to `resources/scenes/NAME.toml`,
    /// anything else is a path resolved by [`Self::resolve_path`].
    pub fn scene_path(&self) -> Result<PathBuf, ModelError> {
        let s = self.scene.trim();
        if s.is_empty() {
            return Err(ModelError::InvalidParameter {
                name: "scene".into(),
                reason: "empty".into(),
            });
        }
        let is_preset = !s.contains('/') && !s.contains('.');
        let p = if is_preset {
            PathBuf::from("scenes").join(format!("{s}.toml"))
        } else {
            PathBuf::from(s)
        };
        self.resolve_path("scene", &p)
    }
}

/// The factory of the default model, the periodic RVE. The one place where the RVE is registered.
pub fn default_factory() -> ModelFactory {
    rve_material_point
}

/// Builds the RVE material point ([`crate::material_point::RveMaterialPoint`]).
pub fn rve_material_point(p: &ModelParameters) -> Result<Box<dyn MaterialPoint>, ModelError> {
    crate::material_point::build(p)
}

/// Builds the neo-Hookean test model from `neo_hookean.mu` and `neo_hookean.lambda`.
pub fn neo_hookean_material_point(
    p: &ModelParameters,
) -> Result<Box<dyn MaterialPoint>, ModelError> {
    Ok(Box::new(NeoHookean::new(
        p.neo_hookean_mu,
        p.neo_hookean_lambda,
    )?))
}

/// The factory for a `model` parameter value, `None` for an unknown name.
pub fn factory_for(model: &str) -> Option<ModelFactory> {
    match model {
        "rve" => Some(default_factory()),
        "neo-hookean" => Some(neo_hookean_material_point),
        _ => None,
    }
}

/// Compressible neo-Hookean material point, a test double for FMI couplings (not collagen physics):
/// W = μ/2 (tr C − 3) − μ ln J + λ/2 (ln J)², P = μ (F − F⁻ᵀ) + λ ln J F⁻ᵀ (Ogden's form, e.g.
/// Holzapfel, *Nonlinear Solid Mechanics*, Eq. 6.148). Rate-independent: a step takes no internal
/// time steps and its result does not depend on h.
#[derive(Clone, Debug)]
pub struct NeoHookean {
    /// Shear modulus μ, Pa.
    mu: f64,
    /// Lamé constant λ, Pa.
    lambda: f64,
    /// Deformation gradient of the last step.
    f: Matrix3<f64>,
}

const NEO_HOOKEAN_MAGIC: &[u8; 8] = b"HSNHK\x00\x01\x00";

impl NeoHookean {
    /// A neo-Hookean point in its reference state; requires μ > 0 and λ ≥ 0 (Pa), both finite.
    pub fn new(mu: f64, lambda: f64) -> Result<Self, ModelError> {
        if !(mu.is_finite() && mu > 0.0) {
            return Err(ModelError::InvalidParameter {
                name: "neo_hookean.mu".into(),
                reason: format!("{mu} Pa, must be > 0"),
            });
        }
        if !(lambda.is_finite() && lambda >= 0.0) {
            return Err(ModelError::InvalidParameter {
                name: "neo_hookean.lambda".into(),
                reason: format!("{lambda} Pa, must be ≥ 0"),
            });
        }
        Ok(Self {
            mu,
            lambda,
            f: Matrix3::identity(),
        })
    }

    /// The deformation gradient of the last step (dimensionless).
    pub fn deformation_gradient(&self) -> Matrix3<f64> {
        self.f
    }

    fn inverse_and_log_j(&self) -> (Matrix3<f64>, f64) {
        let j = self.f.determinant();
        // det F > 0 is an invariant of do_step, so the inverse exists.
        let inv = self.f.try_inverse().unwrap_or_else(Matrix3::identity);
        (inv, j.ln())
    }
}

impl MaterialPoint for NeoHookean {
    fn do_step(&mut self, f: &Matrix3<f64>, _t: f64, _h: f64) -> Result<StepInfo, ModelError> {
        let j = f.determinant();
        if !(j.is_finite() && j > 0.0) || f.iter().any(|x| !x.is_finite()) {
            return Err(ModelError::InvalidInput(format!(
                "det F = {j}, must be finite and > 0"
            )));
        }
        self.f = *f;
        Ok(StepInfo {
            newton_iterations: 0,
            step_cuts: 0,
            internal_steps: 1,
        })
    }

    fn stress_pk1(&self) -> Matrix3<f64> {
        let (inv, ln_j) = self.inverse_and_log_j();
        let inv_t = inv.transpose();
        self.f * self.mu + inv_t * (self.lambda * ln_j - self.mu)
    }

    fn stress_cauchy(&self) -> Matrix3<f64> {
        self.stress_pk1() * self.f.transpose() / self.f.determinant()
    }

    fn energy_density(&self) -> f64 {
        let (_, ln_j) = self.inverse_and_log_j();
        let tr_c = (self.f.transpose() * self.f).trace();
        0.5 * self.mu * (tr_c - 3.0) - self.mu * ln_j + 0.5 * self.lambda * ln_j * ln_j
    }

    fn tangent(&self) -> Tangent {
        // A_iJkL = μ δ_ik δ_JL + λ F⁻¹_Ji F⁻¹_Lk + (μ − λ ln J) F⁻¹_Jk F⁻¹_Li
        let (g, ln_j) = self.inverse_and_log_j();
        let c = self.mu - self.lambda * ln_j;
        let mut a = Tangent::zeros();
        for i in 0..3 {
            for jj in 0..3 {
                for k in 0..3 {
                    for l in 0..3 {
                        let delta = if i == k && jj == l { self.mu } else { 0.0 };
                        a[(3 * i + jj, 3 * k + l)] = delta
                            + self.lambda * g[(jj, i)] * g[(l, k)]
                            + c * g[(jj, k)] * g[(l, i)];
                    }
                }
            }
        }
        a
    }

    fn counters(&self) -> Vec<(String, f64)> {
        Vec::new()
    }

    fn save_state(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(8 + 11 * 8);
        out.extend_from_slice(NEO_HOOKEAN_MAGIC);
        for x in [self.mu, self.lambda].iter().chain(self.f.iter()) {
            out.extend_from_slice(&x.to_le_bytes());
        }
        out
    }

    fn restore_state(&mut self, bytes: &[u8]) -> Result<(), ModelError> {
        if bytes.len() != 8 + 11 * 8 || &bytes[..8] != NEO_HOOKEAN_MAGIC {
            return Err(ModelError::InvalidState(
                "not a neo-Hookean state (magic, version or length)".into(),
            ));
        }
        let v: Vec<f64> = bytes[8..]
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
            .collect();
        if v[0].to_bits() != self.mu.to_bits() || v[1].to_bits() != self.lambda.to_bits() {
            return Err(ModelError::InvalidState(
                "state saved with different μ, λ".into(),
            ));
        }
        let f = Matrix3::from_column_slice(&v[2..]);
        let j = f.determinant();
        if j.is_nan() || j <= 0.0 {
            return Err(ModelError::InvalidState("saved F has det F ≤ 0".into()));
        }
        self.f = f;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample_f() -> Matrix3<f64> {
        Matrix3::new(1.1, 0.05, -0.02, 0.03, 0.95, 0.07, -0.04, 0.01, 1.2)
    }

    #[test]
    fn reference_state_is_stress_free() {
        let m = NeoHookean::new(1000.0, 2000.0).unwrap();
        assert!(m.stress_pk1().norm() < 1e-12);
        assert!(m.energy_density().abs() < 1e-12);
    }

    #[test]
    fn stress_is_energy_gradient() {
        let mut m = NeoHookean::new(1000.0, 2000.0).unwrap();
        let f = sample_f();
        m.do_step(&f, 0.0, 1.0).unwrap();
        let p = m.stress_pk1();
        let eps = 1e-6;
        for k in 0..3 {
            for l in 0..3 {
                let mut e = NeoHookean::new(1000.0, 2000.0).unwrap();
                let mut fp = f;
                fp[(k, l)] += eps;
                e.do_step(&fp, 0.0, 1.0).unwrap();
                let wp = e.energy_density();
                fp[(k, l)] -= 2.0 * eps;
                e.do_step(&fp, 0.0, 1.0).unwrap();
                let wm = e.energy_density();
                let fd = (wp - wm) / (2.0 * eps);
                assert!(
                    (fd - p[(k, l)]).abs() < 1e-5 * p.norm(),
                    "dW/dF[{k},{l}] = {fd} vs P = {}",
                    p[(k, l)]
                );
            }
        }
    }

    #[test]
    fn tangent_matches_finite_differences() {
        let mut m = NeoHookean::new(1000.0, 2000.0).unwrap();
        let f = sample_f();
        m.do_step(&f, 0.0, 1.0).unwrap();
        let a = m.tangent();
        let eps = 1e-6;
        let mut e = m.clone();
        for k in 0..3 {
            for l in 0..3 {
                let mut fp = f;
                fp[(k, l)] += eps;
                e.do_step(&fp, 0.0, 1.0).unwrap();
                let pp = e.stress_pk1();
                fp[(k, l)] -= 2.0 * eps;
                e.do_step(&fp, 0.0, 1.0).unwrap();
                let pm = e.stress_pk1();
                let col = (pp - pm) / (2.0 * eps);
                for i in 0..3 {
                    for jj in 0..3 {
                        let an = a[(3 * i + jj, 3 * k + l)];
                        assert!(
                            (col[(i, jj)] - an).abs() < 1e-6 * a.norm(),
                            "A[{i}{jj},{k}{l}] {an} vs fd {}",
                            col[(i, jj)]
                        );
                    }
                }
            }
        }
        // major symmetry of a hyperelastic tangent
        assert!((a - a.transpose()).norm() < 1e-10 * a.norm());
    }

    #[test]
    fn small_strain_limit_is_linear_elasticity() {
        // P ≈ 2μ ε + λ tr ε I for F = I + ε, ε small and symmetric.
        let (mu, lambda) = (1000.0, 2000.0);
        let mut m = NeoHookean::new(mu, lambda).unwrap();
        let eps = Matrix3::new(1.0, 0.3, 0.0, 0.3, -0.5, 0.2, 0.0, 0.2, 0.4) * 1e-7;
        m.do_step(&(Matrix3::identity() + eps), 0.0, 1.0).unwrap();
        let lin = eps * (2.0 * mu) + Matrix3::identity() * (lambda * eps.trace());
        assert!((m.stress_pk1() - lin).norm() < 1e-6 * lin.norm());
    }

    #[test]
    fn cauchy_is_symmetric_and_consistent() {
        let mut m = NeoHookean::new(1000.0, 2000.0).unwrap();
        let f = sample_f();
        m.do_step(&f, 0.0, 1.0).unwrap();
        let s = m.stress_cauchy();
        assert!((s - s.transpose()).norm() < 1e-10 * s.norm());
        // σ = μ/J (B − I) + λ ln J / J I
        let j = f.determinant();
        let b = f * f.transpose();
        let expect =
            (b - Matrix3::identity()) * (1000.0 / j) + Matrix3::identity() * (2000.0 * j.ln() / j);
        assert!((s - expect).norm() < 1e-10 * s.norm());
    }

    #[test]
    fn state_roundtrip_and_rejection() {
        let mut m = NeoHookean::new(1000.0, 2000.0).unwrap();
        m.do_step(&sample_f(), 0.0, 1.0).unwrap();
        let bytes = m.save_state();
        let mut n = NeoHookean::new(1000.0, 2000.0).unwrap();
        n.restore_state(&bytes).unwrap();
        assert_eq!(m.stress_pk1(), n.stress_pk1());
        assert!(n.restore_state(&bytes[1..]).is_err());
        let mut other = NeoHookean::new(999.0, 2000.0).unwrap();
        assert!(other.restore_state(&bytes).is_err());
        assert!(m
            .do_step(&Matrix3::from_diagonal_element(-1.0), 0.0, 1.0)
            .is_err());
        assert!(NeoHookean::new(0.0, 1.0).is_err());
        assert!(NeoHookean::new(1.0, f64::NAN).is_err());
    }

    #[test]
    fn scene_presets_and_paths_resolve_in_the_resource_dir() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(dir.path().join("scenes")).unwrap();
        std::fs::write(dir.path().join("scenes/gel.toml"), "").unwrap();
        std::fs::write(dir.path().join("net.json"), "").unwrap();
        let mut p = crate::fmi::variables::ParameterValues::start()
            .to_model_parameters(Some(dir.path().to_path_buf()))
            .unwrap();
        p.scene = "gel".into();
        assert_eq!(p.scene_path().unwrap(), dir.path().join("scenes/gel.toml"));
        p.scene = "scenes/gel.toml".into();
        assert_eq!(p.scene_path().unwrap(), dir.path().join("scenes/gel.toml"));
        p.scene = "missing".into();
        assert!(matches!(p.scene_path(), Err(ModelError::InvalidParameter { .. })));
        assert_eq!(p.resolve_path("network_file", Path::new("net.json")).unwrap(), dir.path().join("net.json"));
        p.resource_dir = None;
        assert!(p.resolve_path("network_file", Path::new("net.json")).is_err());
    }

    #[test]
    fn rve_factory_rejects_an_unknown_scene() {
        let f = factory_for("rve").unwrap();
        let mut p = crate::fmi::variables::ParameterValues::start()
            .to_model_parameters(None)
            .unwrap();
        p.scene = "no-such-scene".into();
        match f(&p) {
            Err(ModelError::InvalidParameter { name, .. }) => assert_eq!(name, "scene"),
            Err(e) => panic!("wrong error: {e}"),
            Ok(_) => panic!("an unknown scene was accepted"),
        }
        assert!(factory_for("nonsense").is_none());
    }
}
