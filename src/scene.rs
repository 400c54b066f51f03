//! Scene files: what to simulate (TOML; reference: `docs/SCENES.md`).
//!
//! A scene names the RVE (a generated network or a network file), the fiber material, the
//! effects that are on (`[effects.<name>]`, see [`crate::effects::REGISTRY`]), the loading
//! protocol, the solver settings and the outputs. Every table rejects unknown keys; errors
//! name the file, the line and the key.
//!
//! Reading: [`Scene::from_file`] / [`Scene::from_toml_str`] parse and validate (syntax, unknown
//! keys, types, required keys, ranges, every effect's parameters), reporting the first problem
//! as `FILE:LINE:COLUMN: KEY: MESSAGE` ([`SceneError`]). The key path comes from the
//! deserializer (`serde_path_to_error`), its line from the spans of a `toml_edit` parse of the
//! same text. [`PRESETS`] are the shipped `scenes/*.toml`. Units: µm, s, pN (stress in Pa).

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::control::MixedControlConfig;

/// A complete scene. The default is an empty file: a generated 100 µm network at 1.5 mg/ml,
/// held at F = I for 1 s, quasi-static (no effects).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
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
    /// Stopping rule of the generator's annealing: the move cap per network node
    /// (dimensionless, > 0). Default [`crate::network::DEFAULT_MOVES_PER_NODE`] (200).
    pub anneal_moves_per_node: f64,
    /// Stopping rule of the generator's annealing: stop once the energy E (Eq. A5 plus the
    /// concentration term, dimensionless) falls below this (≥ 0). Default
    /// [`crate::network::DEFAULT_ENERGY_THRESHOLD`] (0: never; the move cap stops it).
    pub anneal_energy_threshold: f64,
}

impl RveConfig {
    /// The generator configuration of a generated network: the paper's targets for this cube,
    /// with the scene's annealing stopping rule.
    pub fn generator_config(&self) -> crate::network::GeneratorConfig {
        let mut cfg =
            crate::network::GeneratorConfig::cube(self.concentration, self.edge_length, self.seed);
        cfg.anneal.moves_per_node = Some(self.anneal_moves_per_node);
        cfg.anneal.energy_threshold = Some(self.anneal_energy_threshold);
        cfg
    }

    /// Whether the annealing stopping rule is the default one, so that a network generated
    /// with the defaults (a shipped one) is this scene's network.
    pub fn default_annealing(&self) -> bool {
        self.anneal_moves_per_node == crate::network::DEFAULT_MOVES_PER_NODE
            && self.anneal_energy_threshold == crate::network::DEFAULT_ENERGY_THRESHOLD
    }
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
            anneal_moves_per_node: crate::network::DEFAULT_MOVES_PER_NODE,
            anneal_energy_threshold: crate::network::DEFAULT_ENERGY_THRESHOLD,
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

/// `[fibers]`: the collagen fibers' circular cross-section (docs/MODEL.md, Units).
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
        Self {
            diameter: 0.18,
            youngs_modulus: 1.1e6,
            poisson_ratio: 0.3,
        }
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
    /// Newton: absolute residual tolerance (pN, pN·µm). Default 1e-8 (docs/MODEL.md §4).
    pub residual_tolerance: f64,
    /// Newton: absolute increment tolerance (µm, rad). Default 1e-10 (docs/MODEL.md §4).
    pub increment_tolerance: f64,
    /// Newton iterations per step before the step is cut. Default 25.
    pub max_iterations: usize,
    /// Smallest cut of an internal step, as a fraction of it (dimensionless, in (0, 1]): a
    /// failed step is halved until it would be smaller, then the step fails (the FMU returns
    /// fmi2Discard at the last converged time). Default 1e-6; 1 fails at the first failure
    /// without cutting, leaving the cut to a host that prefers to do it.
    pub min_step_fraction: f64,
    /// Linear solver: `"ldlt_gmres"` (default) or `"lu"`.
    pub linear_solver: LinearSolverKind,
    /// GMRES of `ldlt_gmres`: target relative residual ‖K·x − b‖/‖b‖ of each linear solve
    /// (dimensionless, in (0, 1)); not used by `lu`. Default 1e-10
    /// ([`crate::linear_solver::KrylovConfig`]).
    pub krylov_tolerance: f64,
    /// `ldlt_gmres`: how long a factorisation is kept as the preconditioner of the later Newton
    /// iterations of one internal time step, as the extra GMRES work it may cost before it is
    /// replaced, in factorisations (dimensionless, ≥ 0; 0: a factorisation at every Newton
    /// iteration; [`crate::linear_solver::ReuseConfig`]). Default 0.
    pub factorization_reuse: f64,
    /// `ldlt_gmres` with `factorization_reuse` > 0: keep the factorisation from one internal
    /// time step to the next (when a step starts where the last one ended), under the same
    /// budget ([`crate::linear_solver::ReuseConfig::across_solves`]). The answer is the same to
    /// the Newton tolerance; its last bits then depend on the steps before, so a step repeated
    /// from a restored state may differ from the first attempt in them. Default false.
    pub factorization_reuse_across_steps: bool,
    /// `ldlt_gmres` and `lu`: condense the fiber-interior nodes out of every linear system
    /// before the factorisation and recover them after (exact;
    /// [`crate::linear_solver::LinearSolverConfig::condense`]). Default true: measured with
    /// the second-order predictor, a step costs 5–13 % less at 40–150 µm, with the same Newton
    /// iterations (docs/BENCHMARKS.md, "Condensed fibers").
    pub condense: bool,
    /// The steps' first iterate: `"extrapolated"` (default: the last step's change of the
    /// fluctuation and rotations, scaled to the step, kept when it lowers the residual),
    /// `"second_order"` (also the last two steps' curvature, on the steps after one where that
    /// predicted better: for smooth loading) or `"affine"` (the fluctuation of the step's
    /// start) ([`crate::rve::Predictor`]).
    pub predictor: crate::rve::Predictor,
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
            min_step_fraction: crate::newton::NewtonConfig::default().min_step_fraction,
            linear_solver: LinearSolverKind::LdltGmres,
            krylov_tolerance: crate::linear_solver::KrylovConfig::default().tolerance,
            factorization_reuse: 0.0,
            factorization_reuse_across_steps: false,
            condense: true,
            predictor: crate::rve::Predictor::default(),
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
        Self {
            csv_every: 1,
            vtk_every: 0,
            plots: true,
            checkpoint_every: 0,
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Errors
// ---------------------------------------------------------------------------------------------

/// File name used in messages about a scene that was not read from a file (built in code, or
/// modified after parsing).
pub const UNNAMED_SCENE: &str = "<scene>";

/// An invalid scene or an unreadable scene file.
///
/// Display: `"{file}:{line}:{column}: {key}: {message}"`, e.g.
/// `scene.toml:12:13: solver.time_step: must be positive (s), got -1`. The key part is left out
/// when the key is empty (TOML syntax errors), the line and column when they are unknown
/// (`line == 0`: a scene checked without its source text, see [`Scene::validate`]).
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    /// A syntax error, an unknown key, a value of the wrong type, a missing required key or a
    /// value out of its allowed range.
    #[error("{}", format_invalid(file, *line, *column, key, message))]
    Invalid {
        /// The scene file as given (or the preset's `scenes/NAME.toml`, or [`UNNAMED_SCENE`]).
        file: String,
        /// 1-based line of the offending key or value; 0 when unknown.
        line: usize,
        /// 1-based column (in characters) of the offending key or value; 0 when unknown.
        column: usize,
        /// Dotted key path (`solver.time_step`, `effects.drag.viscosity`, `protocol.f[1]`);
        /// empty for syntax errors.
        key: String,
        /// What is wrong, with the unit and the value found where it helps.
        message: String,
    },
    /// The scene file could not be read.
    #[error("cannot read scene file {}: {source}", path.display())]
    Io {
        /// The path as given.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
}

fn format_invalid(file: &str, line: usize, column: usize, key: &str, message: &str) -> String {
    let mut s = String::from(file);
    if line > 0 {
        s.push_str(&format!(":{line}:{column}"));
    }
    s.push_str(": ");
    if !key.is_empty() {
        s.push_str(key);
        s.push_str(": ");
    }
    s.push_str(message);
    s
}

impl SceneError {
    /// The dotted key path of an [`SceneError::Invalid`] (empty for syntax and IO errors).
    pub fn key(&self) -> &str {
        match self {
            SceneError::Invalid { key, .. } => key,
            SceneError::Io { .. } => "",
        }
    }

    /// The 1-based line of an [`SceneError::Invalid`] (0 when unknown and for IO errors).
    pub fn line(&self) -> usize {
        match self {
            SceneError::Invalid { line, .. } => *line,
            SceneError::Io { .. } => 0,
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Key paths and locations
// ---------------------------------------------------------------------------------------------

/// One segment of a key path: a table key or an array index.
#[derive(Clone, Debug, PartialEq)]
enum Seg {
    Key(String),
    Index(usize),
}

fn key(k: &str) -> Seg {
    Seg::Key(k.to_string())
}

/// `a.b[0].c` (keys that are not bare TOML keys are quoted).
fn path_string(path: &[Seg]) -> String {
    let mut s = String::new();
    for seg in path {
        match seg {
            Seg::Key(k) => {
                if !s.is_empty() {
                    s.push('.');
                }
                let bare = !k.is_empty()
                    && k.chars()
                        .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
                if bare {
                    s.push_str(k);
                } else {
                    s.push_str(&format!("{k:?}"));
                }
            }
            Seg::Index(i) => s.push_str(&format!("[{i}]")),
        }
    }
    s
}

/// Parses a dotted path as `serde_path_to_error` prints it (`a.b[0].c`; `.` is the root).
fn parse_path(s: &str) -> Vec<Seg> {
    let mut out = Vec::new();
    if s.is_empty() || s == "." {
        return out;
    }
    for part in s.split('.') {
        let (name, mut rest) = match part.find('[') {
            Some(p) => (&part[..p], &part[p..]),
            None => (part, ""),
        };
        if !name.is_empty() {
            out.push(key(name));
        }
        while let Some(stripped) = rest.strip_prefix('[') {
            let Some(end) = stripped.find(']') else { break };
            match stripped[..end].parse::<usize>() {
                Ok(i) => out.push(Seg::Index(i)),
                Err(_) => out.push(key(&stripped[..end])),
            }
            rest = &stripped[end + 1..];
        }
    }
    out
}

fn path_from_serde(path: &serde_path_to_error::Path) -> Vec<Seg> {
    use serde_path_to_error::Segment;
    path.iter()
        .filter_map(|s| match s {
            Segment::Seq { index } => Some(Seg::Index(*index)),
            Segment::Map { key } | Segment::Enum { variant: key } => Some(Seg::Key(key.clone())),
            Segment::Unknown => None,
        })
        .collect()
}

/// What an error points at: the key itself (unknown keys) or its value (everything else).
#[derive(Clone, Copy, Debug, PartialEq)]
enum Target {
    Key,
    Value,
}

/// A problem found in a scene: where (key path) and what.
#[derive(Clone, Debug)]
struct Problem {
    path: Vec<Seg>,
    /// Key shown in the message when it differs from `path` (a missing key is shown by its
    /// name but located at its table).
    shown: Option<Vec<Seg>>,
    target: Target,
    message: String,
}

impl Problem {
    fn at(path: Vec<Seg>, message: impl Into<String>) -> Self {
        Self {
            path,
            shown: None,
            target: Target::Value,
            message: message.into(),
        }
    }

    fn at_key(path: Vec<Seg>, message: impl Into<String>) -> Self {
        Self {
            path,
            shown: None,
            target: Target::Key,
            message: message.into(),
        }
    }

    fn into_error(
        self,
        source: Option<&Source<'_>>,
        fallback: Option<std::ops::Range<usize>>,
    ) -> SceneError {
        let key = path_string(self.shown.as_ref().unwrap_or(&self.path));
        match source {
            Some(src) => {
                let span = locate(&src.doc, &self.path, self.target).or(fallback);
                let (line, column) = match span {
                    Some(r) => line_column(src.text, r.start),
                    None => (1, 1),
                };
                SceneError::Invalid {
                    file: src.origin.to_string(),
                    line,
                    column,
                    key,
                    message: self.message,
                }
            }
            None => SceneError::Invalid {
                file: UNNAMED_SCENE.to_string(),
                line: 0,
                column: 0,
                key,
                message: self.message,
            },
        }
    }
}

/// The source text of a scene, parsed with spans.
struct Source<'a> {
    text: &'a str,
    origin: &'a str,
    doc: toml_edit::Document<&'a str>,
}

/// 1-based line and column (in characters) of byte `offset` of `text`.
fn line_column(text: &str, offset: usize) -> (usize, usize) {
    let offset = offset.min(text.len());
    let mut offset = offset;
    while !text.is_char_boundary(offset) {
        offset -= 1;
    }
    let before = &text[..offset];
    let line = before.matches('\n').count() + 1;
    let line_start = before.rfind('\n').map_or(0, |p| p + 1);
    let column = text[line_start..offset].chars().count() + 1;
    (line, column)
}

/// A node of the span-carrying document.
#[derive(Clone, Copy)]
enum Node<'a> {
    Item(&'a toml_edit::Item),
    Value(&'a toml_edit::Value),
    Table(&'a toml_edit::Table),
}

impl<'a> Node<'a> {
    fn span(self) -> Option<std::ops::Range<usize>> {
        match self {
            Node::Item(i) => i.span(),
            Node::Value(v) => v.span(),
            Node::Table(t) => t.span(),
        }
    }

    /// The child `k` of a table or inline table: its key's span and its node.
    fn child_key(self, k: &str) -> Option<(Option<std::ops::Range<usize>>, Node<'a>)> {
        use toml_edit::TableLike;
        let found = match self {
            Node::Table(t) => t.get_key_value(k),
            Node::Item(toml_edit::Item::Table(t)) => t.get_key_value(k),
            Node::Item(toml_edit::Item::Value(toml_edit::Value::InlineTable(t))) => {
                t.get_key_value(k)
            }
            Node::Value(toml_edit::Value::InlineTable(t)) => TableLike::get_key_value(t, k),
            _ => None,
        };
        found.map(|(key, item)| (key.span(), Node::Item(item)))
    }

    /// The element `i` of an array or array of tables.
    fn child_index(self, i: usize) -> Option<Node<'a>> {
        match self {
            Node::Item(toml_edit::Item::Value(toml_edit::Value::Array(a)))
            | Node::Value(toml_edit::Value::Array(a)) => a.get(i).map(Node::Value),
            Node::Item(toml_edit::Item::ArrayOfTables(a)) => a.get(i).map(Node::Table),
            _ => None,
        }
    }
}

/// The span of `path` in `doc`: the key (for [`Target::Key`]) or the value; when the path is
/// not all in the document, the deepest part that is.
fn locate(
    doc: &toml_edit::Document<&str>,
    path: &[Seg],
    target: Target,
) -> Option<std::ops::Range<usize>> {
    let mut node = Node::Table(doc.as_table());
    let mut best = None;
    for (n, seg) in path.iter().enumerate() {
        let last = n + 1 == path.len();
        let (key_span, child) = match seg {
            Seg::Key(k) => match node.child_key(k) {
                Some(found) => found,
                None => return best,
            },
            Seg::Index(i) => match node.child_index(*i) {
                Some(child) => (None, child),
                None => return best,
            },
        };
        let value_span = child.span();
        let here = if last && target == Target::Key {
            key_span.clone().or(value_span)
        } else {
            value_span.or(key_span)
        };
        best = here.or(best);
        node = child;
    }
    best
}

// ---------------------------------------------------------------------------------------------
// Messages of the deserializer, in the words of a scene file
// ---------------------------------------------------------------------------------------------

/// The name inside the first pair of backticks after `prefix` (`unknown field `x``).
fn backticked_after<'m>(message: &'m str, prefix: &str) -> Option<&'m str> {
    let rest = message.strip_prefix(prefix)?;
    let rest = rest.strip_prefix('`')?;
    rest.find('`').map(|end| &rest[..end])
}

/// The allowed names of a serde "unknown field/variant" message (`expected one of `a`, `b``).
fn expected_list(message: &str) -> String {
    match message.find("expected") {
        Some(p) => {
            let names: Vec<&str> = message[p..].split('`').skip(1).step_by(2).collect();
            if names.is_empty() {
                "there are no keys here".to_string()
            } else {
                names.join(", ")
            }
        }
        None => String::new(),
    }
}

/// Serde's words for Rust types replaced by scene-file words.
fn humanize(message: &str) -> String {
    let mut m = message.to_string();
    for (rust, words) in [
        ("expected f64", "expected a number"),
        ("expected usize", "expected a non-negative integer"),
        ("expected u64", "expected a non-negative integer"),
        ("expected a sequence", "expected an array"),
        ("expected a map", "expected a table"),
        ("floating point", "number"),
        ("unknown variant", "unknown value"),
        (
            "expected an array of length 9",
            "expected an array of 9 numbers (F11, F12, F13, F21, …, F33)",
        ),
        (
            "expected an array of length 2",
            "expected a component [i, j]",
        ),
    ] {
        m = m.replace(rust, words);
    }
    m
}

/// Turns a deserializer error at `path` into a problem at the precise key.
fn deserializer_problem(mut path: Vec<Seg>, message: &str) -> Problem {
    if let Some(name) = backticked_after(message, "unknown field ") {
        // serde_path_to_error has usually recorded the unknown key already.
        if path.last() != Some(&key(name)) {
            path.push(key(name));
        }
        let table = path_string(&path[..path.len() - 1]);
        let allowed = expected_list(message);
        let place = if table.is_empty() {
            "at the top level".to_string()
        } else {
            format!("in [{table}]")
        };
        return Problem::at_key(
            path,
            format!("unknown key `{name}` {place}; allowed keys: {allowed}"),
        );
    }
    if let Some(name) = backticked_after(message, "missing field ") {
        let mut shown = path.clone();
        shown.push(key(name));
        return Problem {
            path,
            shown: Some(shown),
            target: Target::Value,
            message: format!("required key `{name}` is missing"),
        };
    }
    Problem::at(path, humanize(message))
}

/// A precise diagnosis of an error inside `[protocol]`: serde reports errors of an internally
/// tagged enum's fields at the enum itself, so the offending key is found here.
fn diagnose_protocol(whole: &toml::Table, message: &str) -> Problem {
    let root = vec![key("protocol")];
    let kinds = PROTOCOL_KINDS.join(", ");
    let Some(value) = whole.get("protocol") else {
        return deserializer_problem(root, message);
    };
    let Some(table) = value.as_table() else {
        return Problem::at(
            root,
            format!(
                "must be a table with `kind` = one of {kinds}, found {}",
                value.type_str()
            ),
        );
    };
    let Some(kind) = table.get("kind") else {
        return Problem {
            path: root.clone(),
            shown: Some(vec![key("protocol"), key("kind")]),
            target: Target::Value,
            message: format!("required key `kind` is missing (one of {kinds})"),
        };
    };
    let Some(kind_name) = kind.as_str() else {
        return Problem::at(
            vec![key("protocol"), key("kind")],
            format!(
                "must be a string, one of {kinds}; found {}",
                kind.type_str()
            ),
        );
    };
    if let Some(name) = backticked_after(message, "unknown variant ") {
        return Problem::at(
            vec![key("protocol"), key("kind")],
            format!(
                "unknown protocol kind \"{name}\"; the kinds are {}",
                expected_list(message)
            ),
        );
    }
    if let Some(name) = backticked_after(message, "unknown field ") {
        return Problem::at_key(
            vec![key("protocol"), key(name)],
            format!(
                "unknown key `{name}` for kind = \"{kind_name}\"; allowed keys: kind, {}",
                expected_list(message)
            ),
        );
    }
    if let Some(name) = backticked_after(message, "missing field ") {
        return Problem {
            path: root,
            shown: Some(vec![key("protocol"), key(name)]),
            target: Target::Value,
            message: format!("required key `{name}` is missing for kind = \"{kind_name}\""),
        };
    }
    // A wrong type or value: find the key (and the array element) that fails on its own.
    let fails = |k: &str, v: &toml::Value| -> Option<String> {
        let mut t = toml::Table::new();
        t.insert("kind".into(), kind.clone());
        t.insert(k.to_string(), v.clone());
        match t.try_into::<Protocol>() {
            Ok(_) => None,
            Err(e) => {
                let m = e.message().to_string();
                (!m.starts_with("missing field")).then_some(m)
            }
        }
    };
    for (k, v) in table.iter().filter(|(k, _)| k.as_str() != "kind") {
        let Some(m) = fails(k, v) else { continue };
        let mut path = vec![key("protocol"), key(k)];
        if let Some(items) = v.as_array() {
            for n in 1..=items.len() {
                if fails(k, &toml::Value::Array(items[..n].to_vec())).is_some() {
                    path.push(Seg::Index(n - 1));
                    break;
                }
            }
        }
        return Problem::at(path, humanize(&m));
    }
    Problem::at(root, humanize(message))
}

// ---------------------------------------------------------------------------------------------
// Parsing and validation
// ---------------------------------------------------------------------------------------------

/// Every protocol kind, as written in `kind = "..."`.
pub const PROTOCOL_KINDS: &[&str] = &[
    "hold",
    "uniaxial_stress",
    "uniaxial_strain",
    "simple_shear",
    "table",
];

fn positive(path: &[&str], value: f64, unit: &str) -> Result<(), Problem> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        let unit = if unit.is_empty() {
            String::new()
        } else {
            format!(" ({unit})")
        };
        Err(Problem::at(
            path.iter().map(|k| key(k)).collect(),
            format!("must be positive and finite{unit}, got {value}"),
        ))
    }
}

fn at_least_one(path: &[&str], value: u64, what: &str) -> Result<(), Problem> {
    if value >= 1 {
        Ok(())
    } else {
        Err(Problem::at(
            path.iter().map(|k| key(k)).collect(),
            format!("must be at least 1 ({what}), got {value}"),
        ))
    }
}

fn check_axis(axis: usize) -> Result<(), Problem> {
    if (1..=3).contains(&axis) {
        Ok(())
    } else {
        Err(Problem::at(
            vec![key("protocol"), key("axis")],
            format!("must be 1, 2 or 3 (the loading direction e_1, e_2, e_3), got {axis}"),
        ))
    }
}

fn check_strain(strain: f64) -> Result<(), Problem> {
    if strain.is_finite() && strain > -1.0 {
        Ok(())
    } else {
        Err(Problem::at(
            vec![key("protocol"), key("strain")],
            format!("must be finite and greater than -1 (engineering strain; -1 would compress the box to zero), got {strain}"),
        ))
    }
}

fn check_component(path: Vec<Seg>, c: Component) -> Result<(), Problem> {
    for (n, &i) in c.iter().enumerate() {
        if !(1..=3).contains(&i) {
            let mut p = path.clone();
            p.push(Seg::Index(n));
            return Err(Problem::at(
                p,
                format!(
                    "tensor indices are 1, 2 or 3, got {i} in [{}, {}]",
                    c[0], c[1]
                ),
            ));
        }
    }
    Ok(())
}

fn det3(f: &[f64; 9]) -> f64 {
    f[0] * (f[4] * f[8] - f[5] * f[7]) - f[1] * (f[3] * f[8] - f[5] * f[6])
        + f[2] * (f[3] * f[7] - f[4] * f[6])
}

const IDENTITY: [f64; 9] = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];

impl Protocol {
    /// The name written in `kind = "..."`.
    pub fn kind(&self) -> &'static str {
        match self {
            Protocol::Hold { .. } => "hold",
            Protocol::UniaxialStress { .. } => "uniaxial_stress",
            Protocol::UniaxialStrain { .. } => "uniaxial_strain",
            Protocol::SimpleShear { .. } => "simple_shear",
            Protocol::Table { .. } => "table",
        }
    }

    /// The duration of the loading (s): `duration`, or the last time of a table.
    pub fn duration(&self) -> f64 {
        match self {
            Protocol::Hold { duration }
            | Protocol::UniaxialStress { duration, .. }
            | Protocol::UniaxialStrain { duration, .. }
            | Protocol::SimpleShear { duration, .. } => *duration,
            Protocol::Table { times, .. } => times.last().copied().unwrap_or(0.0),
        }
    }

    fn check(&self) -> Result<(), Problem> {
        let pk = |k: &str| vec![key("protocol"), key(k)];
        match self {
            Protocol::Hold { duration } => positive(&["protocol", "duration"], *duration, "s"),
            Protocol::UniaxialStress {
                axis,
                strain,
                duration,
            }
            | Protocol::UniaxialStrain {
                axis,
                strain,
                duration,
            } => {
                check_axis(*axis)?;
                check_strain(*strain)?;
                positive(&["protocol", "duration"], *duration, "s")
            }
            Protocol::SimpleShear {
                component,
                amount,
                duration,
            } => {
                check_component(pk("component"), *component)?;
                if component[0] == component[1] {
                    return Err(Problem::at(
                        pk("component"),
                        format!("a shear component needs i ≠ j, got [{}, {}] (use uniaxial_strain for a normal component)", component[0], component[1]),
                    ));
                }
                if !amount.is_finite() {
                    return Err(Problem::at(
                        pk("amount"),
                        format!("must be finite (shear γ), got {amount}"),
                    ));
                }
                positive(&["protocol", "duration"], *duration, "s")
            }
            Protocol::Table {
                times,
                f,
                stress_free,
            } => {
                if times.len() < 2 {
                    return Err(Problem::at(
                        pk("times"),
                        format!("needs at least 2 times (s), got {}", times.len()),
                    ));
                }
                for (i, &t) in times.iter().enumerate() {
                    let at = || vec![key("protocol"), key("times"), Seg::Index(i)];
                    if !t.is_finite() {
                        return Err(Problem::at(
                            at(),
                            format!("times must be finite (s), got {t}"),
                        ));
                    }
                    if i == 0 && t != 0.0 {
                        return Err(Problem::at(
                            at(),
                            format!("the first time must be 0 (s), got {t}"),
                        ));
                    }
                    if i > 0 && t <= times[i - 1] {
                        return Err(Problem::at(
                            at(),
                            format!(
                                "times must be strictly increasing (s): {t} follows {}",
                                times[i - 1]
                            ),
                        ));
                    }
                }
                if f.len() != times.len() {
                    return Err(Problem::at(
                        pk("f"),
                        format!(
                            "needs one F per time: {} times but {} F",
                            times.len(),
                            f.len()
                        ),
                    ));
                }
                for (i, fi) in f.iter().enumerate() {
                    if let Some(j) = fi.iter().position(|v| !v.is_finite()) {
                        let at = vec![key("protocol"), key("f"), Seg::Index(i), Seg::Index(j)];
                        return Err(Problem::at(
                            at,
                            format!(
                                "F must be finite, got F{}{} = {}",
                                j / 3 + 1,
                                j % 3 + 1,
                                fi[j]
                            ),
                        ));
                    }
                    let det = det3(fi);
                    if det.is_nan() || det <= 0.0 {
                        let at = vec![key("protocol"), key("f"), Seg::Index(i)];
                        return Err(Problem::at(at, format!("det F must be positive (no inversion of the box), got det F = {det} at t = {} s", times[i])));
                    }
                }
                if f[0]
                    .iter()
                    .zip(IDENTITY)
                    .any(|(a, b)| (a - b).abs() > 1e-12)
                {
                    let at = vec![key("protocol"), key("f"), Seg::Index(0)];
                    return Err(Problem::at(at, format!("the first F must be the identity [1, 0, 0, 0, 1, 0, 0, 0, 1] (the stress-free reference), got {:?}", f[0])));
                }
                for (n, c) in stress_free.iter().enumerate() {
                    let at = vec![key("protocol"), key("stress_free"), Seg::Index(n)];
                    check_component(at.clone(), *c)?;
                    if stress_free[..n].contains(c) {
                        return Err(Problem::at(
                            at,
                            format!("component [{}, {}] is listed twice", c[0], c[1]),
                        ));
                    }
                }
                Ok(())
            }
        }
    }
}

/// The registered effect names, for messages.
fn registered_names() -> String {
    crate::effects::REGISTRY
        .iter()
        .map(|s| s.name)
        .collect::<Vec<_>>()
        .join(", ")
}

fn effect_problem(name: &str, e: crate::effects::ParamError) -> Problem {
    let mut path = vec![key("effects"), key(name)];
    path.extend(parse_path(&e.key));
    if let Some(unknown) = backticked_after(&e.message, "unknown field ") {
        let allowed = expected_list(&e.message);
        if path.last() != Some(&key(unknown)) {
            path.push(key(unknown));
        }
        return Problem::at_key(
            path,
            format!("unknown parameter `{unknown}` of effect `{name}`; allowed: {allowed}"),
        );
    }
    if let Some(missing) = backticked_after(&e.message, "missing field ") {
        let mut shown = path.clone();
        shown.push(key(missing));
        return Problem {
            path,
            shown: Some(shown),
            target: Target::Value,
            message: format!("required parameter `{missing}` of effect `{name}` is missing"),
        };
    }
    Problem::at(path, humanize(&e.message))
}

impl Scene {
    /// Reads, parses and validates a scene file. Errors name the file (as given), the line and
    /// the key.
    pub fn from_file(path: impl AsRef<std::path::Path>) -> Result<Scene, SceneError> {
        let path = path.as_ref();
        let text = crate::text_input::read_to_string_limited(
            path,
            crate::text_input::MAX_TEXT_INPUT_BYTES,
            "scene files",
        )
        .map_err(|source| SceneError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// As [`Self::from_file`], for a run of the scene's protocol (`homeostat run`): the run's
    /// internal steps are also bounded, the error naming the key's line.
    pub fn from_file_for_run(path: impl AsRef<std::path::Path>) -> Result<Scene, SceneError> {
        let path = path.as_ref();
        let text = crate::text_input::read_to_string_limited(
            path,
            crate::text_input::MAX_TEXT_INPUT_BYTES,
            "scene files",
        )
        .map_err(|source| SceneError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml_str_for_run(&text, &path.display().to_string())
    }

    /// As [`Self::from_toml_str`], for a run of the scene's protocol (see
    /// [`Self::from_file_for_run`]).
    pub fn from_toml_str_for_run(text: &str, origin: &str) -> Result<Scene, SceneError> {
        let scene = Self::from_toml_str(text, origin)?;
        if let Err(p) = scene.check_run_length() {
            let source =
                toml_edit::Document::parse(text)
                    .ok()
                    .map(|doc| Source { text, origin, doc });
            return Err(p.into_error(source.as_ref(), None));
        }
        Ok(scene)
    }

    /// Parses and validates a scene from TOML `text`; `origin` is the file name used in
    /// messages. Unknown keys, wrong types, missing required keys and out-of-range values are
    /// errors naming the line and the key.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Scene, SceneError> {
        let doc = toml_edit::Document::parse(text).map_err(|e| {
            let (line, column) = e.span().map_or((1, 1), |r| line_column(text, r.start));
            SceneError::Invalid {
                file: origin.to_string(),
                line,
                column,
                key: String::new(),
                message: format!("TOML syntax error: {}", e.message().trim()),
            }
        })?;
        let source = Source { text, origin, doc };
        let syntax = |e: toml::de::Error| {
            let (line, column) = e.span().map_or((1, 1), |r| line_column(text, r.start));
            SceneError::Invalid {
                file: origin.to_string(),
                line,
                column,
                key: String::new(),
                message: format!("TOML syntax error: {}", e.message().trim()),
            }
        };
        let de = toml::Deserializer::parse(text).map_err(syntax)?;
        let scene: Scene = match serde_path_to_error::deserialize(de) {
            Ok(s) => s,
            Err(e) => {
                let path = path_from_serde(e.path());
                let inner = e.into_inner();
                let message = inner.message().trim().to_string();
                let problem = if path.first() == Some(&key("protocol")) {
                    let whole: toml::Table = toml::from_str(text).map_err(syntax)?;
                    diagnose_protocol(&whole, &message)
                } else {
                    deserializer_problem(path, &message)
                };
                return Err(problem.into_error(Some(&source), inner.span()));
            }
        };
        scene
            .check()
            .map_err(|p| p.into_error(Some(&source), None))?;
        Ok(scene)
    }

    /// Checks every value's range and every effect's parameters (the parsers call this). The
    /// error names the key; its line is 0 (unknown) since a scene in memory has no source text.
    pub fn validate(&self) -> Result<(), SceneError> {
        self.check().map_err(|p| p.into_error(None, None))
    }

    fn check(&self) -> Result<(), Problem> {
        let r = &self.rve;
        positive(&["rve", "edge_length"], r.edge_length, "µm")?;
        positive(&["rve", "concentration"], r.concentration, "mg/ml")?;
        at_least_one(
            &["rve", "elements_per_fiber"],
            r.elements_per_fiber as u64,
            "beam elements per fiber",
        )?;
        positive(
            &["rve", "anneal_moves_per_node"],
            r.anneal_moves_per_node,
            "annealing moves per network node",
        )?;
        if !(r.anneal_energy_threshold.is_finite() && r.anneal_energy_threshold >= 0.0) {
            return Err(Problem::at(
                vec![key("rve"), key("anneal_energy_threshold")],
                format!(
                    "must be finite and ≥ 0 (the annealing energy, dimensionless), got {}",
                    r.anneal_energy_threshold
                ),
            ));
        }
        if let Some(p) = &r.network_file {
            if p.as_os_str().is_empty() {
                return Err(Problem::at(
                    vec![key("rve"), key("network_file")],
                    "must be a path to a network file (JSON), got an empty string",
                ));
            }
        }
        let f = &self.fibers;
        positive(&["fibers", "diameter"], f.diameter, "µm")?;
        positive(&["fibers", "youngs_modulus"], f.youngs_modulus, "Pa")?;
        if !(f.poisson_ratio > -1.0 && f.poisson_ratio < 0.5) {
            return Err(Problem::at(
                vec![key("fibers"), key("poisson_ratio")],
                format!(
                    "must lie strictly between -1 and 0.5 (isotropic elasticity), got {}",
                    f.poisson_ratio
                ),
            ));
        }
        self.protocol.check()?;
        let s = &self.solver;
        positive(&["solver", "time_step"], s.time_step, "s")?;
        if let Some(t) = s.stop_time {
            positive(&["solver", "stop_time"], t, "s")?;
        }
        positive(
            &["solver", "residual_tolerance"],
            s.residual_tolerance,
            "pN, pN·µm",
        )?;
        positive(
            &["solver", "increment_tolerance"],
            s.increment_tolerance,
            "µm, rad",
        )?;
        if !(s.krylov_tolerance > 0.0 && s.krylov_tolerance < 1.0) {
            return Err(Problem::at(
                vec![key("solver"), key("krylov_tolerance")],
                format!(
                    "must lie strictly between 0 and 1 (a relative residual), got {}",
                    s.krylov_tolerance
                ),
            ));
        }
        if !(s.factorization_reuse >= 0.0 && s.factorization_reuse.is_finite()) {
            return Err(Problem::at(
                vec![key("solver"), key("factorization_reuse")],
                format!(
                    "must be a finite number ≥ 0 (extra GMRES work in factorisations; 0: refactorise every Newton iteration but the near-converged ones), got {}",
                    s.factorization_reuse
                ),
            ));
        }
        if s.factorization_reuse_across_steps && s.factorization_reuse == 0.0 {
            return Err(Problem::at(
                vec![key("solver"), key("factorization_reuse_across_steps")],
                "needs solver.factorization_reuse > 0 (the extra GMRES work a kept factorisation may cost); with 0 every step starts from a fresh factorisation".to_string(),
            ));
        }
        at_least_one(
            &["solver", "max_iterations"],
            s.max_iterations as u64,
            "Newton iterations per step",
        )?;
        if !(s.min_step_fraction > 0.0 && s.min_step_fraction <= 1.0) {
            return Err(Problem::at(
                vec![key("solver"), key("min_step_fraction")],
                format!(
                    "must lie in (0, 1] (the smallest cut step over the internal step; 1: no cut), got {}",
                    s.min_step_fraction
                ),
            ));
        }
        positive(&["solver", "mixed", "stress_abs"], s.mixed.stress_abs, "Pa")?;
        positive(
            &["solver", "mixed", "stress_rel"],
            s.mixed.stress_rel,
            "fraction of the largest |P| component",
        )?;
        at_least_one(
            &["solver", "mixed", "max_iterations"],
            s.mixed.max_iterations as u64,
            "outer iterations per step",
        )?;
        at_least_one(
            &["output", "csv_every"],
            self.output.csv_every,
            "internal steps between CSV rows",
        )?;
        for (name, table) in &self.effects {
            let Some(spec) = crate::effects::lookup(name) else {
                return Err(Problem::at_key(
                    vec![key("effects"), key(name)],
                    format!(
                        "unknown effect `{name}`; registered effects: {}",
                        registered_names()
                    ),
                ));
            };
            (spec.build)(table).map_err(|e| effect_problem(name, e))?;
            if let Some(missing) = spec
                .requires
                .iter()
                .find(|r| !self.effects.contains_key(**r))
            {
                return Err(Problem::at_key(
                    vec![key("effects"), key(name)],
                    format!("the effect `{name}` needs `[effects.{missing}]` as well"),
                ));
            }
        }
        Ok(())
    }

    /// Bounds a run of the scene's protocol (`homeostat run`): stop time / time step at most
    /// [`crate::control::MAX_INTERNAL_STEPS`] internal steps (a run of 1e300 s stepped for ever
    /// without a word). Not part of [`Self::validate`]: an FMU's host, not the scene, says how
    /// long the scene runs.
    fn check_run_length(&self) -> Result<(), Problem> {
        let s = &self.solver;
        let steps = (self.stop_time() / s.time_step - 1e-9).ceil();
        let cap = crate::control::MAX_INTERNAL_STEPS;
        if !(steps <= cap as f64) {
            let (path, what) = match (s.stop_time, &self.protocol) {
                (Some(_), _) => (vec![key("solver"), key("stop_time")], "solver.stop_time"),
                (None, Protocol::Table { times, .. }) => (
                    vec![key("protocol"), key("times"), Seg::Index(times.len() - 1)],
                    "the table's last time",
                ),
                (None, _) => (vec![key("protocol"), key("duration")], "protocol.duration"),
            };
            return Err(Problem::at(
                path,
                format!(
                    "{what} = {:e} s at solver.time_step = {:e} s asks for {steps:.3e} internal steps; \
                     at most {cap} are allowed (raise solver.time_step or shorten the run)",
                    self.stop_time(),
                    s.time_step
                ),
            ));
        }
        Ok(())
    }

    /// The network file with a relative path resolved against `scene_dir` (the directory of the
    /// scene file); `None` when the network is generated.
    pub fn resolve_network_file(&self, scene_dir: &std::path::Path) -> Option<PathBuf> {
        self.rve.network_file.as_ref().map(|p| {
            if p.is_absolute() {
                p.clone()
            } else {
                scene_dir.join(p)
            }
        })
    }

    /// Builds the enabled effects in registry order ([`crate::effects::REGISTRY`]), so the
    /// assembly order does not depend on the order of the tables in the file. An unknown effect
    /// name or a bad parameter is an error naming the key.
    pub fn build_effects(&self) -> Result<crate::effects::Effects, SceneError> {
        if let Some(name) = self
            .effects
            .keys()
            .find(|n| crate::effects::lookup(n).is_none())
        {
            return Err(Problem::at_key(
                vec![key("effects"), key(name)],
                format!(
                    "unknown effect `{name}`; registered effects: {}",
                    registered_names()
                ),
            )
            .into_error(None, None));
        }
        let mut out: crate::effects::Effects = Vec::new();
        for spec in crate::effects::REGISTRY {
            if let Some(table) = self.effects.get(spec.name) {
                out.push(
                    (spec.build)(table)
                        .map_err(|e| effect_problem(spec.name, e).into_error(None, None))?,
                );
            }
        }
        Ok(out)
    }

    /// The duration of the protocol (s): its `duration`, or the last time of a table.
    pub fn protocol_duration(&self) -> f64 {
        self.protocol.duration()
    }

    /// The end of the run (s): `solver.stop_time`, or the protocol's duration.
    pub fn stop_time(&self) -> f64 {
        self.solver
            .stop_time
            .unwrap_or_else(|| self.protocol_duration())
    }

    /// The scene as TOML text (every value explicit; parses back to an equal scene).
    pub fn to_toml_string(&self) -> Result<String, toml::ser::Error> {
        toml::to_string(self)
    }

    /// The shipped preset `name` (see [`PRESETS`]), parsed and validated.
    pub fn preset(name: &str) -> Option<Scene> {
        PRESETS.iter().find(|(n, _)| *n == name).map(|(n, text)| {
            Scene::from_toml_str(text, &format!("scenes/{n}.toml")).unwrap_or_else(|e| {
                panic!("shipped preset is invalid (tests/scene.rs checks them): {e}")
            })
        })
    }
}

/// The shipped scenes (`scenes/NAME.toml`, compiled in): name and TOML text.
///
/// - `default`: the FMU's default material point (100 µm, 1.5 mg/ml, drag of water, 1 %
///   uniaxial strain along e_3 over 5 s);
/// - `passive_stiffness`: experiment E2 (docs/MODEL.md §7), uniaxial stress at the paper's rate;
/// - `shear`: simple shear γ₁₃ = 0.1 over 10 s;
/// - `relaxation`: a table protocol, F₃₃ ramped to 1.02 in 2 s and held to 20 s, laterally
///   stress-free;
/// - `quasi_static`: no effects (quasi-static load steps), 1 % uniaxial strain;
/// - `homeostasis`: experiment E3, cells in a gel held at F = I (100 µm, 0.5·10⁶ cells/ml);
/// - `residual_tension`: experiment E5, cells disrupted at 60 s with crosslinkers (60 µm).
pub const PRESETS: &[(&str, &str)] = &[
    ("default", include_str!("../scenes/default.toml")),
    (
        "passive_stiffness",
        include_str!("../scenes/passive_stiffness.toml"),
    ),
    ("shear", include_str!("../scenes/shear.toml")),
    ("relaxation", include_str!("../scenes/relaxation.toml")),
    ("quasi_static", include_str!("../scenes/quasi_static.toml")),
    ("homeostasis", include_str!("../scenes/homeostasis.toml")),
    (
        "residual_tension",
        include_str!("../scenes/residual_tension.toml"),
    ),
];
