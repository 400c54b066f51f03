//! Scene files: what to simulate (TOML; reference: `docs/SCENES.md`).
//!
//! A scene names the RVE (a generated network or a network file), the fiber material, the
//! effects that are on (`[effects.<name>]`, see [`crate::effects::REGISTRY`]), the loading
//! protocol, the solver settings and the outputs. Every table rejects unknown keys; errors
//! name the file, the line and the key.

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::control::MixedControlConfig;

/// A complete scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scene {
    /// Free text shown in logs and plots.
    #[serde(default)]
    pub description: String,
    /// The representative volume element.
    #[serde(default)]
    pub rve: RveConfig,
    /// Fiber cross-section and material.
    #[serde(default)]
    pub fibers: FiberConfig,
    /// Enabled effects: `[effects.<name>]` tables, keyed by registry name, with that effect's
    /// parameters. An effect not listed is not simulated at all.
    #[serde(default)]
    pub effects: BTreeMap<String, toml::Table>,
    /// Macroscopic loading.
    #[serde(default)]
    pub protocol: Protocol,
    /// Time stepping and nonlinear/linear solver settings.
    #[serde(default)]
    pub solver: SolverConfig,
    /// What a run writes.
    #[serde(default)]
    pub output: OutputConfig,
}

impl Default for Scene {
    fn default() -> Self {
        Self {
            description: String::new(),
            rve: RveConfig::default(),
            fibers: FiberConfig::default(),
            effects: BTreeMap::new(),
            protocol: Protocol::default(),
            solver: SolverConfig::default(),
            output: OutputConfig::default(),
        }
    }
}

/// `[rve]`: the network and its discretisation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RveConfig {
    /// Edge length of the cubic box of a generated network (µm). Default 100.
    pub edge_length: f64,
    /// Collagen concentration of a generated network (mg/ml, paper Eq. 1). Default 1.5.
    pub concentration: f64,
    /// Seed of the network generator. Default 1.
    pub seed: u64,
    /// A network file (JSON, `docs/NETWORK.md`) instead of generating one; relative paths are
    /// resolved against the scene file's directory. Default: none (generate).
    pub network_file: Option<PathBuf>,
    /// Beam elements per fiber (≥ 1). Default 1.
    pub elements_per_fiber: usize,
    /// Element interpolation: `"quadratic"` (3-node, default) or `"linear"` (2-node).
    pub element: ElementKind,
}

impl Default for RveConfig {
    fn default() -> Self {
        Self {
            edge_length: 100.0,
            concentration: 1.5,
            seed: 1,
            network_file: None,
            elements_per_fiber: 1,
            element: ElementKind::Quadratic,
        }
    }
}

/// Beam element interpolation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ElementKind {
    /// 2-node element, one Gauss point.
    Linear,
    /// 3-node element, two Gauss points.
    Quadratic,
}

/// `[fibers]`: the collagen fibers' circular cross-section (MODEL.md, Units).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FiberConfig {
    /// Fiber diameter D_f (µm). Default 0.18.
    pub diameter: f64,
    /// Young's modulus E_f (Pa). Default 1.1e6.
    pub youngs_modulus: f64,
    /// Poisson ratio ν_f (−1 < ν < 0.5). Default 0.3.
    pub poisson_ratio: f64,
}

impl Default for FiberConfig {
    fn default() -> Self {
        Self { diameter: 0.18, youngs_modulus: 1.1e6, poisson_ratio: 0.3 }
    }
}

/// A tensor component (i, j), 1-based as in the FMI variable names (`[1, 1]` … `[3, 3]`).
pub type Component = [usize; 2];

/// `[protocol]`: the macroscopic loading, `kind` selects it. Ramps are linear in time from the
/// identity; after `duration` the last F is held until the run's `stop_time`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Protocol {
    /// F = I held for `duration` seconds (relaxation, homeostasis).
    Hold {
        /// Duration (s).
        duration: f64,
    },
    /// Uniaxial stress: F_aa ramps from 1 to 1 + `strain`; all other P components are held at
    /// zero by mixed control (lateral faces traction-free, no shear).
    UniaxialStress {
        /// Loading axis a (1, 2 or 3). Default 3.
        #[serde(default = "default_axis")]
        axis: usize,
        /// Final engineering strain F_aa − 1 (may be negative).
        strain: f64,
        /// Ramp duration (s).
        duration: f64,
    },
    /// Uniaxial strain: F = I + ε e_a ⊗ e_a, ε ramping from 0 to `strain`; lateral strains zero.
    UniaxialStrain {
        /// Loading axis a (1, 2 or 3). Default 3.
        #[serde(default = "default_axis")]
        axis: usize,
        /// Final engineering strain.
        strain: f64,
        /// Ramp duration (s).
        duration: f64,
    },
    /// Simple shear: F = I + γ e_i ⊗ e_j, γ ramping from 0 to `amount`.
    SimpleShear {
        /// The sheared component [i, j] (i ≠ j, 1-based). Default [1, 3].
        #[serde(default = "default_shear_plane")]
        component: Component,
        /// Final shear γ.
        amount: f64,
        /// Ramp duration (s).
        duration: f64,
    },
    /// A piecewise-linear F(t) table: `times` (s, increasing, starting at 0) and one row-major
    /// F per time (`f = [[F11, F12, F13, F21, …, F33], …]`; the first must be the identity).
    /// Components listed in `stress_free` are not prescribed: their P is held at zero by mixed
    /// control instead.
    Table {
        /// Times (s).
        times: Vec<f64>,
        /// F at each time, row-major 9 values.
        f: Vec<[f64; 9]>,
        /// Components whose P is zero instead of their F being prescribed. Default none.
        #[serde(default)]
        stress_free: Vec<Component>,
    },
}

fn default_axis() -> usize {
    3
}

fn default_shear_plane() -> Component {
    [1, 3]
}

impl Default for Protocol {
    fn default() -> Self {
        Protocol::Hold { duration: 1.0 }
    }
}

/// Linear solver of the Newton iterations.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LinearSolverKind {
    /// LDLᵀ of the symmetric part preconditioning GMRES on the tangent (default; networks).
    LdltGmres,
    /// Sparse LU of the full tangent (small problems, robust).
    Lu,
}

/// `[solver]`: time stepping and solver settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SolverConfig {
    /// Internal time step Δt (s). Default 1.
    pub time_step: f64,
    /// End of the run (s). Default: the protocol's duration.
    pub stop_time: Option<f64>,
    /// Newton: absolute residual tolerance (pN, pN·µm). Default 1e-8 (MODEL.md §4).
    pub residual_tolerance: f64,
    /// Newton: absolute increment tolerance (µm, rad). Default 1e-10 (MODEL.md §4).
    pub increment_tolerance: f64,
    /// Newton iterations per step before the step is cut. Default 25.
    pub max_iterations: usize,
    /// Linear solver: `"ldlt_gmres"` (default) or `"lu"`.
    pub linear_solver: LinearSolverKind,
    /// Mixed (stress) control: tolerances and outer iterations.
    pub mixed: MixedControlConfig,
}

impl Default for SolverConfig {
    fn default() -> Self {
        Self {
            time_step: 1.0,
            stop_time: None,
            residual_tolerance: 1e-8,
            increment_tolerance: 1e-10,
            max_iterations: 25,
            linear_solver: LinearSolverKind::LdltGmres,
            mixed: MixedControlConfig::default(),
        }
    }
}

/// `[output]`: what `homeostat run` writes into its output directory.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OutputConfig {
    /// A CSV row every this many internal steps (≥ 1; the first and last step always). Default 1.
    pub csv_every: u64,
    /// A VTK snapshot every this many internal steps (0: only the initial and final state).
    /// Default 0.
    pub vtk_every: u64,
    /// PNG plots of stress against time and strain at the end. Default true.
    pub plots: bool,
    /// A checkpoint every this many internal steps (0: only at the end and on Ctrl-C).
    /// Default 0.
    pub checkpoint_every: u64,
}

impl Default for OutputConfig {
    fn default() -> Self {
        Self { csv_every: 1, vtk_every: 0, plots: true, checkpoint_every: 0 }
    }
}
