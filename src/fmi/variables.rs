//! The single source of truth of the FMU's variables: value references, names, types, causality,
//! variability, units and start values. `modelDescription/modelDescription.xml` is generated from
//! this table by [`model_description_xml`]; a test fails when the checked-in file and the table
//! differ (regenerate with `HOMEOSTAT_BLESS=1 cargo test --test fmi_model_description`).
//!
//! Naming convention "structured": `F[i,j]` with 1-based indices, row i, column j (F_iJ).

use std::fmt::Write as _;
use std::path::PathBuf;
use std::sync::OnceLock;

use quick_xml::escape::escape;

use super::model::{ModelParameters, EFFECT_COUNTERS};

/// FMI base type of a variable.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum VarType {
    /// fmi2Real.
    Real,
    /// fmi2Integer.
    Integer,
    /// fmi2Boolean.
    Boolean,
    /// fmi2String.
    String,
}

/// FMI causality.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Causality {
    /// Set by the host before the simulation (variability fixed here).
    Parameter,
    /// Set by the host at each communication point.
    Input,
    /// Computed by the FMU.
    Output,
}

/// FMI variability.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Variability {
    /// Fixed after initialisation.
    Fixed,
    /// Real, changes continuously.
    Continuous,
    /// Changes only at communication points.
    Discrete,
}

/// The parameters, each one variable of the table.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Param {
    /// `model`: which material point.
    Model,
    /// `scene`: preset name or scene file.
    Scene,
    /// `network_file`: optional network file.
    NetworkFile,
    /// `edge_length`, µm.
    EdgeLength,
    /// `concentration`, mg/ml.
    Concentration,
    /// `internal_time_step`, s.
    InternalTimeStep,
    /// `residual_tolerance`, pN.
    ResidualTolerance,
    /// `increment_tolerance`, µm.
    IncrementTolerance,
    /// `neo_hookean.mu`, Pa.
    NeoHookeanMu,
    /// `neo_hookean.lambda`, Pa.
    NeoHookeanLambda,
    /// `seed`.
    Seed,
    /// `elements_per_fiber`.
    ElementsPerFiber,
    /// `strain_input`: inputs are E instead of F.
    StrainInput,
}

/// What a variable stands for, so the instance can route get/set without string matching.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    /// Input F_iJ (zero-based i, J), dimensionless.
    F(usize, usize),
    /// Input Green–Lagrange strain E_IJ (zero-based), dimensionless.
    E(usize, usize),
    /// Output first Piola–Kirchhoff stress P_iJ, Pa.
    P(usize, usize),
    /// Output Cauchy stress σ_ij, Pa.
    Sigma(usize, usize),
    /// Output strain-energy density per reference volume, Pa.
    EnergyDensity,
    /// Output Newton iterations of the last step.
    NewtonIterations,
    /// Output step cuts of the last step.
    StepCuts,
    /// Output internal time steps of the last step.
    InternalSteps,
    /// Output effect count, index into [`EFFECT_COUNTERS`].
    Counter(usize),
    /// A parameter.
    Param(Param),
}

/// A start value.
#[derive(Clone, Debug, PartialEq)]
pub enum Start {
    /// No start value (calculated outputs).
    None,
    /// Real start.
    Real(f64),
    /// Integer start.
    Integer(i32),
    /// Boolean start.
    Boolean(bool),
    /// String start.
    String(&'static str),
}

/// One row of the variables table.
#[derive(Clone, Debug)]
pub struct Variable {
    /// FMI name (structured convention).
    pub name: String,
    /// FMI value reference, unique over all types.
    pub value_reference: u32,
    /// Base type.
    pub var_type: VarType,
    /// Causality.
    pub causality: Causality,
    /// Variability.
    pub variability: Variability,
    /// Start value.
    pub start: Start,
    /// Unit name from [`UNITS`], if dimensional.
    pub unit: Option<&'static str>,
    /// Description.
    pub description: String,
    /// What it stands for.
    pub role: Role,
}

/// Unit definitions: name, SI base-unit exponents (kg, m, s) and factor to SI.
pub const UNITS: &[(&str, [i32; 3], f64)] = &[
    ("1", [0, 0, 0], 1.0),
    ("Pa", [1, -1, -2], 1.0),
    ("um", [0, 1, 0], 1e-6),
    ("s", [0, 0, 1], 1.0),
    ("mg/ml", [1, -3, 0], 1.0),
    ("pN", [1, 1, -2], 1e-12),
];

/// The FMU's GUID, fixed: it changes only when the variables table changes incompatibly.
pub const GUID: &str = "{5a8c2f0e-3b1d-4c7a-9e64-0d2f8b7c1a93}";

/// The model identifier: the shared library is `binaries/linux64/homeostat.so`.
pub const MODEL_IDENTIFIER: &str = "homeostat";

/// Log categories the FMU declares (fmi2SetDebugLogging switches them).
pub const LOG_CATEGORIES: &[(&str, &str)] = &[
    ("logStatusWarning", "Warnings"),
    (
        "logStatusDiscard",
        "Steps that could not be completed (fmi2Discard)",
    ),
    (
        "logStatusError",
        "Errors: rejected calls, invalid inputs or parameters",
    ),
    (
        "logStatusFatal",
        "Fatal errors (internal panics caught at the C boundary)",
    ),
    ("logCalls", "Every fmi2 call with its arguments"),
];

const IJ: [(usize, usize); 9] = [
    (0, 0),
    (0, 1),
    (0, 2),
    (1, 0),
    (1, 1),
    (1, 2),
    (2, 0),
    (2, 1),
    (2, 2),
];

fn real_param(vr: u32, name: &str, p: Param, start: f64, unit: &'static str, d: &str) -> Variable {
    Variable {
        name: name.into(),
        value_reference: vr,
        var_type: VarType::Real,
        causality: Causality::Parameter,
        variability: Variability::Fixed,
        start: Start::Real(start),
        unit: Some(unit),
        description: d.into(),
        role: Role::Param(p),
    }
}

fn build_table() -> Vec<Variable> {
    let mut v = Vec::new();
    for (n, &(i, j)) in IJ.iter().enumerate() {
        v.push(Variable {
            name: format!("F[{},{}]", i + 1, j + 1),
            value_reference: 100 + n as u32,
            var_type: VarType::Real,
            causality: Causality::Input,
            variability: Variability::Continuous,
            start: Start::Real(if i == j { 1.0 } else { 0.0 }),
            unit: Some("1"),
            description: "Macroscopic deformation gradient F_iJ, held over each step (used unless strain_input)".into(),
            role: Role::F(i, j),
        });
    }
    for (n, &(i, j)) in IJ.iter().enumerate() {
        v.push(Variable {
            name: format!("E[{},{}]", i + 1, j + 1),
            value_reference: 200 + n as u32,
            var_type: VarType::Real,
            causality: Causality::Input,
            variability: Variability::Continuous,
            start: Start::Real(0.0),
            unit: Some("1"),
            description: "Green-Lagrange strain E_IJ (used if strain_input; symmetric part taken, F = U = sqrt(2E + I))"
                .into(),
            role: Role::E(i, j),
        });
    }
    for (n, &(i, j)) in IJ.iter().enumerate() {
        v.push(Variable {
            name: format!("P[{},{}]", i + 1, j + 1),
            value_reference: 300 + n as u32,
            var_type: VarType::Real,
            causality: Causality::Output,
            variability: Variability::Continuous,
            start: Start::None,
            unit: Some("Pa"),
            description: "Homogenised first Piola-Kirchhoff stress P_iJ".into(),
            role: Role::P(i, j),
        });
    }
    for (n, &(i, j)) in IJ.iter().enumerate() {
        v.push(Variable {
            name: format!("sigma[{},{}]", i + 1, j + 1),
            value_reference: 400 + n as u32,
            var_type: VarType::Real,
            causality: Causality::Output,
            variability: Variability::Continuous,
            start: Start::None,
            unit: Some("Pa"),
            description: "Homogenised Cauchy stress sigma_ij = P F^T / det F".into(),
            role: Role::Sigma(i, j),
        });
    }
    v.push(Variable {
        name: "strain_energy_density".into(),
        value_reference: 500,
        var_type: VarType::Real,
        causality: Causality::Output,
        variability: Variability::Continuous,
        start: Start::None,
        unit: Some("Pa"),
        description: "Stored strain energy per reference volume".into(),
        role: Role::EnergyDensity,
    });
    let int_out = |vr: u32, name: &str, d: &str, role: Role| Variable {
        name: name.into(),
        value_reference: vr,
        var_type: VarType::Integer,
        causality: Causality::Output,
        variability: Variability::Discrete,
        start: Start::None,
        unit: None,
        description: d.into(),
        role,
    };
    v.push(int_out(
        700,
        "newton_iterations",
        "Newton iterations of the last step",
        Role::NewtonIterations,
    ));
    v.push(int_out(
        701,
        "step_cuts",
        "Internal time-step cuts of the last step",
        Role::StepCuts,
    ));
    v.push(int_out(
        702,
        "internal_steps",
        "Internal time steps of the last step",
        Role::InternalSteps,
    ));
    for (n, c) in EFFECT_COUNTERS.iter().enumerate() {
        v.push(int_out(
            710 + n as u32,
            c.name,
            c.description,
            Role::Counter(n),
        ));
    }
    let str_param = |vr: u32, name: &str, p: Param, start: &'static str, d: &str| Variable {
        name: name.into(),
        value_reference: vr,
        var_type: VarType::String,
        causality: Causality::Parameter,
        variability: Variability::Fixed,
        start: Start::String(start),
        unit: None,
        description: d.into(),
        role: Role::Param(p),
    };
    v.push(str_param(
        1000,
        "model",
        Param::Model,
        "rve",
        "Material point model: rve (periodic collagen RVE, default) or neo-hookean (analytic test model, not collagen)",
    ));
    v.push(str_param(
        1001,
        "scene",
        Param::Scene,
        "default",
        "Scene: preset name (resources/scenes/NAME.toml) or path to a scene file (relative to resources/)",
    ));
    v.push(str_param(
        1002,
        "network_file",
        Param::NetworkFile,
        "",
        "Network file to load instead of generating one (relative to resources/); empty: generate",
    ));
    v.push(real_param(
        600,
        "edge_length",
        Param::EdgeLength,
        100.0,
        "um",
        "Edge length of the cubic RVE",
    ));
    v.push(real_param(
        601,
        "concentration",
        Param::Concentration,
        1.5,
        "mg/ml",
        "Collagen concentration (paper Eq. 1)",
    ));
    v.push(real_param(
        602,
        "internal_time_step",
        Param::InternalTimeStep,
        0.5,
        "s",
        "Internal time step of the RVE",
    ));
    v.push(real_param(
        603,
        "residual_tolerance",
        Param::ResidualTolerance,
        1e-8,
        "pN",
        "Newton tolerance on the residual force (absolute)",
    ));
    v.push(real_param(
        604,
        "increment_tolerance",
        Param::IncrementTolerance,
        1e-10,
        "um",
        "Newton tolerance on the displacement increment (absolute)",
    ));
    v.push(real_param(
        605,
        "neo_hookean.mu",
        Param::NeoHookeanMu,
        1000.0,
        "Pa",
        "Shear modulus of the neo-Hookean test model",
    ));
    v.push(real_param(
        606,
        "neo_hookean.lambda",
        Param::NeoHookeanLambda,
        2000.0,
        "Pa",
        "Lame constant lambda of the neo-Hookean test model",
    ));
    let int_param = |vr: u32, name: &str, p: Param, start: i32, d: &str| Variable {
        name: name.into(),
        value_reference: vr,
        var_type: VarType::Integer,
        causality: Causality::Parameter,
        variability: Variability::Fixed,
        start: Start::Integer(start),
        unit: None,
        description: d.into(),
        role: Role::Param(p),
    };
    v.push(int_param(
        800,
        "seed",
        Param::Seed,
        1,
        "Seed of the random streams (network generation, stochastic effects)",
    ));
    v.push(int_param(
        801,
        "elements_per_fiber",
        Param::ElementsPerFiber,
        1,
        "Beam elements per fiber (3-node Simo-Reissner elements)",
    ));
    v.push(Variable {
        name: "strain_input".into(),
        value_reference: 900,
        var_type: VarType::Boolean,
        causality: Causality::Parameter,
        variability: Variability::Fixed,
        start: Start::Boolean(false),
        unit: None,
        description: "Inputs are the Green-Lagrange strain E[i,j] instead of F[i,j]".into(),
        role: Role::Param(Param::StrainInput),
    });
    v
}

/// The variables table, in ModelVariables order.
pub fn variables() -> &'static [Variable] {
    static TABLE: OnceLock<Vec<Variable>> = OnceLock::new();
    TABLE.get_or_init(build_table)
}

/// The variable with value reference `vr` (value references are unique over all types here).
/// O(1): hosts call this for every value of every fmi2Get/Set.
pub fn by_value_reference(vr: u32) -> Option<&'static Variable> {
    static INDEX: OnceLock<Vec<Option<u16>>> = OnceLock::new();
    let index = INDEX.get_or_init(|| {
        let max = variables()
            .iter()
            .map(|v| v.value_reference)
            .max()
            .unwrap_or(0) as usize;
        let mut idx = vec![None; max + 1];
        for (i, v) in variables().iter().enumerate() {
            idx[v.value_reference as usize] = Some(i as u16);
        }
        idx
    });
    let i = (*index.get(vr as usize)?)?;
    Some(&variables()[i as usize])
}

/// The variable called `name`.
pub fn by_name(name: &str) -> Option<&'static Variable> {
    variables().iter().find(|v| v.name == name)
}

/// The value reference of `role`.
pub fn value_reference_of(role: Role) -> u32 {
    variables()
        .iter()
        .find(|v| v.role == role)
        .map(|v| v.value_reference)
        .expect("every role is in the table")
}

/// A parameter value.
#[derive(Clone, Debug, PartialEq)]
pub enum Value {
    /// Real.
    Real(f64),
    /// Integer.
    Integer(i32),
    /// Boolean.
    Boolean(bool),
    /// String.
    String(String),
}

/// Current values of all parameters (start values from the table until the host sets them).
#[derive(Clone, Debug, PartialEq)]
pub struct ParameterValues {
    values: Vec<(Param, Value)>,
}

impl ParameterValues {
    /// All parameters at their start values.
    pub fn start() -> Self {
        let values = variables()
            .iter()
            .filter_map(|v| match v.role {
                Role::Param(p) => Some((
                    p,
                    match &v.start {
                        Start::Real(x) => Value::Real(*x),
                        Start::Integer(x) => Value::Integer(*x),
                        Start::Boolean(x) => Value::Boolean(*x),
                        Start::String(x) => Value::String((*x).to_string()),
                        Start::None => unreachable!("parameters have start values"),
                    },
                )),
                _ => None,
            })
            .collect();
        Self { values }
    }

    /// The value of `p`.
    pub fn get(&self, p: Param) -> &Value {
        &self
            .values
            .iter()
            .find(|(q, _)| *q == p)
            .expect("all parameters present")
            .1
    }

    /// Sets `p`; the caller guarantees the value's type matches the table.
    pub fn set(&mut self, p: Param, value: Value) {
        if let Some(slot) = self.values.iter_mut().find(|(q, _)| *q == p) {
            slot.1 = value;
        }
    }

    fn real(&self, p: Param) -> f64 {
        match self.get(p) {
            Value::Real(x) => *x,
            _ => f64::NAN,
        }
    }
    fn integer(&self, p: Param) -> i32 {
        match self.get(p) {
            Value::Integer(x) => *x,
            _ => 0,
        }
    }
    fn string(&self, p: Param) -> String {
        match self.get(p) {
            Value::String(x) => x.clone(),
            _ => String::new(),
        }
    }

    /// Whether the inputs are the Green–Lagrange strain E (else F).
    pub fn strain_input(&self) -> bool {
        matches!(self.get(Param::StrainInput), Value::Boolean(true))
    }

    /// The model name.
    pub fn model(&self) -> String {
        self.string(Param::Model)
    }

    /// Range-checks the values and converts them for a [`super::model::ModelFactory`].
    pub fn to_model_parameters(
        &self,
        resource_dir: Option<PathBuf>,
    ) -> Result<ModelParameters, String> {
        let positive = |p: Param, name: &str| -> Result<f64, String> {
            let x = self.real(p);
            if x.is_finite() && x > 0.0 {
                Ok(x)
            } else {
                Err(format!("parameter {name} = {x}: must be finite and > 0"))
            }
        };
        let seed = self.integer(Param::Seed);
        if seed < 0 {
            return Err(format!("parameter seed = {seed}: must be ≥ 0"));
        }
        let elements = self.integer(Param::ElementsPerFiber);
        if elements < 1 {
            return Err(format!(
                "parameter elements_per_fiber = {elements}: must be ≥ 1"
            ));
        }
        let network = self.string(Param::NetworkFile);
        Ok(ModelParameters {
            model: self.string(Param::Model),
            scene: self.string(Param::Scene),
            resource_dir,
            edge_length: positive(Param::EdgeLength, "edge_length")?,
            concentration: positive(Param::Concentration, "concentration")?,
            seed: seed as u64,
            elements_per_fiber: elements as u32,
            internal_time_step: positive(Param::InternalTimeStep, "internal_time_step")?,
            residual_tolerance: positive(Param::ResidualTolerance, "residual_tolerance")?,
            increment_tolerance: positive(Param::IncrementTolerance, "increment_tolerance")?,
            network_file: if network.trim().is_empty() {
                None
            } else {
                Some(PathBuf::from(network.trim()))
            },
            neo_hookean_mu: self.real(Param::NeoHookeanMu),
            neo_hookean_lambda: self.real(Param::NeoHookeanLambda),
        })
    }
}

fn causality_str(c: Causality) -> &'static str {
    match c {
        Causality::Parameter => "parameter",
        Causality::Input => "input",
        Causality::Output => "output",
    }
}

fn variability_str(v: Variability) -> &'static str {
    match v {
        Variability::Fixed => "fixed",
        Variability::Continuous => "continuous",
        Variability::Discrete => "discrete",
    }
}

/// Formats a real so that it parses back to the same f64 (Rust's shortest round-trip form).
fn real_str(x: f64) -> String {
    let s = format!("{x:?}");
    s.strip_suffix(".0").map(str::to_string).unwrap_or(s)
}

/// The complete `modelDescription.xml`, generated from [`variables`].
pub fn model_description_xml() -> String {
    let vars = variables();
    let mut x = String::new();
    let e = |s: &str| escape(s).into_owned();
    x.push_str("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n");
    x.push_str(
        "<!-- Generated by homeostat::fmi::variables::model_description_xml(); do not edit. -->\n",
    );
    let _ = writeln!(
        x,
        "<fmiModelDescription fmiVersion=\"2.0\" modelName=\"Homeostat\" guid=\"{GUID}\" description=\"{}\" \
         version=\"{}\" generationTool=\"homeostat {}\" variableNamingConvention=\"structured\" numberOfEventIndicators=\"0\">",
        e("Material point of cell-seeded collagen: periodic RVE of Simo-Reissner beam fibers driven by the \
           macroscopic deformation gradient (model=rve), or an analytic neo-Hookean test model (model=neo-hookean)"),
        env!("CARGO_PKG_VERSION"),
        env!("CARGO_PKG_VERSION"),
    );
    let _ = writeln!(
        x,
        "  <CoSimulation modelIdentifier=\"{MODEL_IDENTIFIER}\" needsExecutionTool=\"false\" \
         canHandleVariableCommunicationStepSize=\"true\" canInterpolateInputs=\"false\" maxOutputDerivativeOrder=\"0\" \
         canRunAsynchronuously=\"false\" canBeInstantiatedOnlyOncePerProcess=\"false\" \
         canNotUseMemoryManagementFunctions=\"true\" canGetAndSetFMUstate=\"true\" canSerializeFMUstate=\"true\" \
         providesDirectionalDerivative=\"true\"/>"
    );
    x.push_str("  <UnitDefinitions>\n");
    for (name, [kg, m, s], factor) in UNITS {
        let mut attrs = String::new();
        for (label, exp) in [("kg", kg), ("m", m), ("s", s)] {
            if *exp != 0 {
                let _ = write!(attrs, " {label}=\"{exp}\"");
            }
        }
        if *factor != 1.0 {
            let _ = write!(attrs, " factor=\"{}\"", real_str(*factor));
        }
        let _ = writeln!(
            x,
            "    <Unit name=\"{}\">\n      <BaseUnit{attrs}/>\n    </Unit>",
            e(name)
        );
    }
    x.push_str("  </UnitDefinitions>\n");
    x.push_str("  <LogCategories>\n");
    for (name, d) in LOG_CATEGORIES {
        let _ = writeln!(
            x,
            "    <Category name=\"{name}\" description=\"{}\"/>",
            e(d)
        );
    }
    x.push_str("  </LogCategories>\n");
    x.push_str("  <DefaultExperiment startTime=\"0\" stopTime=\"1\" stepSize=\"0.1\"/>\n");
    x.push_str("  <ModelVariables>\n");
    for (index, v) in vars.iter().enumerate() {
        let _ = write!(
            x,
            "    <!-- index {} -->\n    <ScalarVariable name=\"{}\" valueReference=\"{}\" description=\"{}\" causality=\"{}\" variability=\"{}\"",
            index + 1,
            e(&v.name),
            v.value_reference,
            e(&v.description),
            causality_str(v.causality),
            variability_str(v.variability)
        );
        if v.causality == Causality::Parameter {
            x.push_str(" initial=\"exact\"");
        }
        x.push_str(">\n");
        let tag = match v.var_type {
            VarType::Real => "Real",
            VarType::Integer => "Integer",
            VarType::Boolean => "Boolean",
            VarType::String => "String",
        };
        let mut attrs = String::new();
        if let Some(u) = v.unit {
            let _ = write!(attrs, " unit=\"{}\"", e(u));
        }
        match &v.start {
            Start::None => {}
            Start::Real(s) => {
                let _ = write!(attrs, " start=\"{}\"", real_str(*s));
            }
            Start::Integer(s) => {
                let _ = write!(attrs, " start=\"{s}\"");
            }
            Start::Boolean(s) => {
                let _ = write!(attrs, " start=\"{s}\"");
            }
            Start::String(s) => {
                let _ = write!(attrs, " start=\"{}\"", e(s));
            }
        }
        let _ = writeln!(x, "      <{tag}{attrs}/>\n    </ScalarVariable>");
    }
    x.push_str("  </ModelVariables>\n");
    let indices = |pred: &dyn Fn(&Variable) -> bool| -> Vec<String> {
        vars.iter()
            .enumerate()
            .filter(|(_, v)| pred(v))
            .map(|(i, _)| (i + 1).to_string())
            .collect()
    };
    let inputs = indices(&|v| v.causality == Causality::Input).join(" ");
    let params = indices(&|v| v.causality == Causality::Parameter).join(" ");
    let outputs = indices(&|v| v.causality == Causality::Output);
    x.push_str("  <ModelStructure>\n    <Outputs>\n");
    for o in &outputs {
        let _ = writeln!(
            x,
            "      <Unknown index=\"{o}\" dependencies=\"{inputs}\"/>"
        );
    }
    x.push_str("    </Outputs>\n    <InitialUnknowns>\n");
    // At the start time the outputs are those of the model built from the parameters in its
    // reference configuration; the inputs act from the first fmi2DoStep on.
    for o in &outputs {
        let _ = writeln!(
            x,
            "      <Unknown index=\"{o}\" dependencies=\"{params}\"/>"
        );
    }
    x.push_str("    </InitialUnknowns>\n  </ModelStructure>\n</fmiModelDescription>\n");
    x
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashSet;

    #[test]
    fn names_and_references_are_unique() {
        let v = variables();
        let names: HashSet<_> = v.iter().map(|x| x.name.as_str()).collect();
        let vrs: HashSet<_> = v.iter().map(|x| x.value_reference).collect();
        assert_eq!(names.len(), v.len());
        assert_eq!(vrs.len(), v.len());
        assert_eq!(
            v.iter().filter(|x| x.causality == Causality::Input).count(),
            18
        );
        assert_eq!(by_name("F[2,3]").unwrap().role, Role::F(1, 2));
        assert_eq!(
            by_value_reference(value_reference_of(Role::Sigma(2, 0)))
                .unwrap()
                .name,
            "sigma[3,1]"
        );
    }

    #[test]
    fn units_are_declared_and_typed_consistently() {
        for v in variables() {
            if let Some(u) = v.unit {
                assert!(
                    UNITS.iter().any(|(n, _, _)| *n == u),
                    "{} uses undeclared unit {u}",
                    v.name
                );
                assert_eq!(v.var_type, VarType::Real);
            }
            let ok = matches!(
                (&v.start, v.var_type),
                (Start::None, _)
                    | (Start::Real(_), VarType::Real)
                    | (Start::Integer(_), VarType::Integer)
                    | (Start::Boolean(_), VarType::Boolean)
                    | (Start::String(_), VarType::String)
            );
            assert!(ok, "{}", v.name);
            assert_eq!(
                v.causality == Causality::Output,
                v.start == Start::None,
                "{}",
                v.name
            );
        }
    }

    #[test]
    fn start_parameters_convert() {
        let p = ParameterValues::start().to_model_parameters(None).unwrap();
        assert_eq!(p.model, "rve");
        assert_eq!(p.network_file, None);
        let mut bad = ParameterValues::start();
        bad.set(Param::Seed, Value::Integer(-1));
        assert!(bad.to_model_parameters(None).is_err());
        bad = ParameterValues::start();
        bad.set(Param::EdgeLength, Value::Real(f64::NAN));
        assert!(bad.to_model_parameters(None).is_err());
    }

    #[test]
    fn reals_round_trip_in_xml() {
        for x in [1.0, 0.0, 1e-8, 1e-10, 30.0, 0.01, 1e-12, 2000.0] {
            assert_eq!(real_str(x).parse::<f64>().unwrap(), x);
        }
        assert_eq!(real_str(1.0), "1");
    }
}
