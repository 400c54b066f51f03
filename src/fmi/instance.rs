//! One FMU instance: the FMI 2.0 co-simulation state machine, in safe Rust.
//!
//! Modes: `Instantiated → InitializationMode → StepMode → Terminated`, plus `Error` and `Fatal`.
//! Two kinds of failure, deliberately distinguished:
//! - a **rejected call** (out of order, unknown value reference, wrong type, non-finite parameter,
//!   bad time arguments, unsupported capability) returns fmi2Error with a logged reason and has no
//!   effect: the instance stays in its mode;
//! - a **failed computation** (invalid inputs detected in fmi2DoStep, a model that cannot be built,
//!   a model error other than an incomplete step, non-finite outputs) returns fmi2Error and puts
//!   the instance in `Error`, as the FMI 2.0 standard says. The model state is the last good one
//!   (the model never sees invalid inputs), and, as the standard allows, fmi2SetFMUstate (back to
//!   the mode stored in the state, usually `StepMode`) or fmi2Reset (back to `Instantiated`) makes
//!   the instance usable again. fmi2Get* work in `Error` for diagnosis.
//!
//! An incomplete step (the model's Newton solver gives up) returns fmi2Discard: the state is the
//! converged state at the last successful internal time, reported by
//! fmi2GetRealStatus(fmi2LastSuccessfulTime); the instance stays in `StepMode` and the host may
//! continue from that time with a shorter step, or roll back with fmi2SetFMUstate.

use std::path::PathBuf;

use nalgebra::Matrix3;

use super::state::{FmuState, Outputs, SavedModel};
use super::uri;
use super::variables::{
    by_value_reference, effect_outputs, variables, Causality, ParameterValues, Role, Start, Value,
    VarType, Variable, GUID, LOG_CATEGORIES,
};
use crate::material_point::{
    factory_for, model_names, MaterialPoint, ModelError, ModelFactory, ModelParameters, StepInfo,
};

/// The mode (state) of an instance in the FMI 2.0 co-simulation state machine.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// After fmi2Instantiate or fmi2Reset.
    Instantiated,
    /// Between fmi2EnterInitializationMode and fmi2ExitInitializationMode.
    InitializationMode,
    /// After fmi2ExitInitializationMode (stepComplete/stepFailed of the standard).
    StepMode,
    /// After fmi2Terminate.
    Terminated,
    /// After a failed computation; recover with fmi2SetFMUstate or fmi2Reset.
    Error,
    /// After a panic caught at the C boundary; only fmi2FreeInstance is meaningful.
    Fatal,
}

/// fmi2Status, with the C values.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
#[repr(i32)]
pub enum Status {
    /// fmi2OK.
    Ok = 0,
    /// fmi2Warning.
    Warning = 1,
    /// fmi2Discard.
    Discard = 2,
    /// fmi2Error.
    Error = 3,
    /// fmi2Fatal.
    Fatal = 4,
    /// fmi2Pending (never returned).
    Pending = 5,
}

/// fmi2StatusKind.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StatusKind {
    /// fmi2DoStepStatus.
    DoStepStatus,
    /// fmi2PendingStatus.
    PendingStatus,
    /// fmi2LastSuccessfulTime.
    LastSuccessfulTime,
    /// fmi2Terminated.
    Terminated,
}

impl StatusKind {
    /// From the C value; `None` outside 0..=3.
    pub fn from_c(k: i32) -> Option<Self> {
        Some(match k {
            0 => Self::DoStepStatus,
            1 => Self::PendingStatus,
            2 => Self::LastSuccessfulTime,
            3 => Self::Terminated,
            _ => return None,
        })
    }
}

/// Where log messages go: (status, category, message). The C layer wraps the host's logger.
pub type LogSink = Box<dyn Fn(Status, &str, &str) + Send>;

/// Maps a `model` parameter value to its factory.
pub type FactoryResolver = fn(&str) -> Option<ModelFactory>;

/// The arguments of fmi2Instantiate, decoded.
#[derive(Clone, Debug)]
pub struct InstantiateArgs<'a> {
    /// instanceName.
    pub instance_name: &'a str,
    /// fmuType: 0 model exchange, 1 co-simulation.
    pub fmu_type: i32,
    /// fmuGUID as given by the host.
    pub guid: &'a str,
    /// fmuResourceLocation, if not NULL.
    pub resource_location: Option<&'a str>,
    /// loggingOn.
    pub logging_on: bool,
}

/// One FMU instance.
pub struct Instance {
    name: String,
    sink: LogSink,
    categories: [bool; LOG_CATEGORIES.len()],
    resource_dir: Option<PathBuf>,
    resolver: FactoryResolver,
    mode: Mode,
    parameters: ParameterValues,
    inputs: [f64; 18],
    outputs: Outputs,
    model: Option<Box<dyn MaterialPoint>>,
    model_built_from: Option<ModelParameters>,
    time: f64,
    start_time: f64,
    stop_time: Option<f64>,
    last_successful_time: f64,
    discarded: bool,
}

const MODES_GET: &[Mode] = &[
    Mode::InitializationMode,
    Mode::StepMode,
    Mode::Terminated,
    Mode::Error,
];
const MODES_SET: &[Mode] = &[Mode::Instantiated, Mode::InitializationMode, Mode::StepMode];
/// fmi2GetFMUstate (and serialising a state) is allowed in every state but `Instantiated`'s
/// predecessors, the error state included (FMI 2.0): a host keeps what it can for analysis.
const MODES_GET_STATE: &[Mode] = &[
    Mode::Instantiated,
    Mode::InitializationMode,
    Mode::StepMode,
    Mode::Terminated,
    Mode::Error,
];
const MODES_SET_STATE: &[Mode] = &[
    Mode::Instantiated,
    Mode::InitializationMode,
    Mode::StepMode,
    Mode::Terminated,
    Mode::Error,
];

fn start_inputs() -> [f64; 18] {
    let mut x = [0.0; 18];
    for v in variables() {
        let slot = match v.role {
            Role::F(i, j) => 3 * i + j,
            Role::E(i, j) => 9 + 3 * i + j,
            _ => continue,
        };
        if let Start::Real(s) = v.start {
            x[slot] = s;
        }
    }
    x
}

fn category_of(status: Status) -> &'static str {
    match status {
        Status::Ok | Status::Pending => "logCalls",
        Status::Warning => "logStatusWarning",
        Status::Discard => "logStatusDiscard",
        Status::Error => "logStatusError",
        Status::Fatal => "logStatusFatal",
    }
}

/// F = U = √(2E + I) for a Green–Lagrange strain (its symmetric part), by eigen-decomposition;
/// refuses an E that is not finite, not symmetric (beyond 1e-10 relative) or with 2E + I not
/// positive definite.
pub fn stretch_from_green_lagrange(e: &Matrix3<f64>) -> Result<Matrix3<f64>, String> {
    if e.iter().any(|x| !x.is_finite()) {
        return Err("E has a non-finite entry".into());
    }
    let scale = e.amax().max(1.0);
    let skew = (e - e.transpose()).amax();
    if skew > 1e-10 * scale {
        return Err(format!("E is not symmetric (max |E - E^T| = {skew:e})"));
    }
    let c = Matrix3::identity() + (e + e.transpose());
    let eig = c.symmetric_eigen();
    let min = eig.eigenvalues.min();
    if min.is_nan() || min <= 0.0 {
        return Err(format!(
            "2E + I is not positive definite (smallest eigenvalue {min:e})"
        ));
    }
    let q = eig.eigenvectors;
    let u = q * Matrix3::from_diagonal(&eig.eigenvalues.map(f64::sqrt)) * q.transpose();
    Ok((u + u.transpose()) * 0.5)
}

/// dU for a variation dE of the Green–Lagrange strain at the symmetric stretch U, solving
/// dU U + U dU = 2 sym(dE) in the eigenbasis of U: dU'_ab = 2 dE'_ab / (λ_a + λ_b).
pub fn stretch_variation(u: &Matrix3<f64>, de: &Matrix3<f64>) -> Matrix3<f64> {
    let eig = u.symmetric_eigen();
    let q = eig.eigenvectors;
    let des = (de + de.transpose()) * 0.5;
    let mut d = q.transpose() * des * q;
    for a in 0..3 {
        for b in 0..3 {
            d[(a, b)] *= 2.0 / (eig.eigenvalues[a] + eig.eigenvalues[b]);
        }
    }
    q * d * q.transpose()
}

impl Instance {
    /// fmi2Instantiate: checks type, GUID and resource location, logging failures through `sink`.
    pub fn instantiate(
        args: &InstantiateArgs<'_>,
        sink: LogSink,
        resolver: FactoryResolver,
    ) -> Option<Self> {
        let fail = |msg: String| {
            sink(Status::Error, "logStatusError", &msg);
            None
        };
        if args.fmu_type != 1 {
            return fail(format!(
                "fmi2Instantiate: fmuType = {} but this FMU supports only co-simulation (fmi2CoSimulation = 1)",
                args.fmu_type
            ));
        }
        if args.guid != GUID {
            return fail(format!(
                "fmi2Instantiate: GUID {:?} does not match this FMU's {GUID}",
                args.guid
            ));
        }
        let resource_dir = match args.resource_location {
            None => None,
            Some(s) if s.trim().is_empty() => None,
            Some(s) => match uri::resource_dir(s) {
                Ok(d) => Some(d),
                Err(e) => return fail(format!("fmi2Instantiate: {e}")),
            },
        };
        let inst = Self {
            name: args.instance_name.to_string(),
            sink,
            categories: [args.logging_on; LOG_CATEGORIES.len()],
            resource_dir,
            resolver,
            mode: Mode::Instantiated,
            parameters: ParameterValues::start(),
            inputs: start_inputs(),
            outputs: Outputs::empty(),
            model: None,
            model_built_from: None,
            time: 0.0,
            start_time: 0.0,
            stop_time: None,
            last_successful_time: 0.0,
            discarded: false,
        };
        match &inst.resource_dir {
            None => inst.log(
                Status::Warning,
                "fmi2Instantiate: no resource location; only the compiled-in scene presets are available and networks are generated",
            ),
            Some(d) if !d.is_dir() => {
                let msg = format!(
                    "fmi2Instantiate: resource location {} is not a directory",
                    d.display()
                );
                inst.log(Status::Warning, &msg)
            }
            Some(_) => {}
        }
        inst.trace(|| format!("fmi2Instantiate(instanceName = {:?})", args.instance_name));
        Some(inst)
    }

    /// fmi2Instantiate with the built-in model registry ([`factory_for`]).
    pub fn instantiate_default(args: &InstantiateArgs<'_>, sink: LogSink) -> Option<Self> {
        Self::instantiate(args, sink, factory_for)
    }

    /// The current mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// The instance name given by the host.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The resource directory, if the host gave one.
    pub fn resource_dir(&self) -> Option<&std::path::Path> {
        self.resource_dir.as_deref()
    }

    /// Current communication time, s.
    pub fn time(&self) -> f64 {
        self.time
    }

    /// Logs through the host's callback. Error and fatal messages always go out (a host must learn
    /// why a call failed); the other categories only when enabled by loggingOn or
    /// fmi2SetDebugLogging.
    pub fn log(&self, status: Status, msg: &str) {
        let cat = category_of(status);
        if status >= Status::Error || self.category_enabled(cat) {
            (self.sink)(status, cat, msg);
        }
    }

    fn category_enabled(&self, cat: &str) -> bool {
        LOG_CATEGORIES
            .iter()
            .position(|(n, _)| *n == cat)
            .map(|i| self.categories[i])
            .unwrap_or(false)
    }

    fn trace(&self, msg: impl FnOnce() -> String) {
        if self.category_enabled("logCalls") {
            (self.sink)(Status::Ok, "logCalls", &msg());
        }
    }

    fn reject(&self, msg: impl AsRef<str>) -> Status {
        self.log(Status::Error, msg.as_ref());
        Status::Error
    }

    fn enter_error(&mut self, msg: impl AsRef<str>) -> Status {
        self.mode = Mode::Error;
        self.log(
            Status::Error,
            &format!("{} (the instance is now in the error state; fmi2SetFMUstate or fmi2Reset recovers it)", msg.as_ref()),
        );
        Status::Error
    }

    /// Puts the instance in `Fatal` after a panic (called by the C layer).
    pub fn mark_fatal(&mut self, msg: &str) {
        self.mode = Mode::Fatal;
        self.log(Status::Fatal, msg);
    }

    fn check_mode(&self, function: &str, allowed: &[Mode]) -> Result<(), Status> {
        if allowed.contains(&self.mode) {
            return Ok(());
        }
        let list: Vec<String> = allowed.iter().map(|m| format!("{m:?}")).collect();
        Err(self.reject(format!(
            "{function} is not allowed in mode {:?} (allowed in: {})",
            self.mode,
            list.join(", ")
        )))
    }

    /// fmi2SetDebugLogging: with no categories all are switched; otherwise the listed ones.
    pub fn set_debug_logging(&mut self, on: bool, categories: &[&str]) -> Status {
        if self.mode == Mode::Fatal {
            return self.reject("fmi2SetDebugLogging: the instance is in the fatal state");
        }
        if categories.is_empty() {
            self.categories = [on; LOG_CATEGORIES.len()];
            return Status::Ok;
        }
        let mut idx = Vec::new();
        for c in categories {
            match LOG_CATEGORIES.iter().position(|(n, _)| n == c) {
                Some(i) => idx.push(i),
                None => {
                    let known: Vec<&str> = LOG_CATEGORIES.iter().map(|(n, _)| *n).collect();
                    return self.reject(format!(
                        "fmi2SetDebugLogging: unknown log category {c:?} (known: {})",
                        known.join(", ")
                    ));
                }
            }
        }
        for i in idx {
            self.categories[i] = on;
        }
        Status::Ok
    }

    /// fmi2SetupExperiment (tolerance is accepted and unused: the model has its own tolerances).
    pub fn setup_experiment(
        &mut self,
        tolerance: Option<f64>,
        start: f64,
        stop: Option<f64>,
    ) -> Status {
        self.trace(|| {
            format!(
                "fmi2SetupExperiment(tolerance = {tolerance:?}, start = {start}, stop = {stop:?})"
            )
        });
        if let Err(s) = self.check_mode("fmi2SetupExperiment", &[Mode::Instantiated]) {
            return s;
        }
        if !start.is_finite() {
            return self.reject(format!(
                "fmi2SetupExperiment: startTime = {start} is not finite"
            ));
        }
        if let Some(stop) = stop {
            if !(stop.is_finite() && stop >= start) {
                return self
                    .reject(format!("fmi2SetupExperiment: stopTime = {stop} must be finite and ≥ startTime = {start}"));
            }
        }
        if let Some(t) = tolerance {
            if !(t.is_finite() && t > 0.0) {
                return self.reject(format!(
                    "fmi2SetupExperiment: tolerance = {t} must be finite and > 0"
                ));
            }
        }
        self.start_time = start;
        self.time = start;
        self.last_successful_time = start;
        self.stop_time = stop;
        Status::Ok
    }

    /// fmi2EnterInitializationMode.
    pub fn enter_initialization_mode(&mut self) -> Status {
        self.trace(|| "fmi2EnterInitializationMode".into());
        if let Err(s) = self.check_mode("fmi2EnterInitializationMode", &[Mode::Instantiated]) {
            return s;
        }
        self.mode = Mode::InitializationMode;
        Status::Ok
    }

    /// fmi2ExitInitializationMode: builds the model from the parameters (if not already built for
    /// the same values) in its reference configuration.
    pub fn exit_initialization_mode(&mut self) -> Status {
        self.trace(|| "fmi2ExitInitializationMode".into());
        if let Err(s) = self.check_mode("fmi2ExitInitializationMode", &[Mode::InitializationMode]) {
            return s;
        }
        if let Err(msg) = self.ensure_model() {
            return self.enter_error(format!("fmi2ExitInitializationMode: {msg}"));
        }
        self.time = self.start_time;
        self.last_successful_time = self.start_time;
        self.discarded = false;
        self.mode = Mode::StepMode;
        Status::Ok
    }

    /// fmi2Terminate.
    pub fn terminate(&mut self) -> Status {
        self.trace(|| "fmi2Terminate".into());
        if let Err(s) = self.check_mode("fmi2Terminate", &[Mode::StepMode]) {
            return s;
        }
        self.mode = Mode::Terminated;
        Status::Ok
    }

    /// fmi2Reset: back to the state after fmi2Instantiate (parameters and inputs at their start
    /// values, model dropped).
    pub fn reset(&mut self) -> Status {
        self.trace(|| "fmi2Reset".into());
        if self.mode == Mode::Fatal {
            return self.reject("fmi2Reset: the instance is in the fatal state; free it");
        }
        self.mode = Mode::Instantiated;
        self.parameters = ParameterValues::start();
        self.inputs = start_inputs();
        self.outputs = Outputs::empty();
        self.model = None;
        self.model_built_from = None;
        self.time = 0.0;
        self.start_time = 0.0;
        self.stop_time = None;
        self.last_successful_time = 0.0;
        self.discarded = false;
        Status::Ok
    }

    fn ensure_model(&mut self) -> Result<(), String> {
        let mp = self
            .parameters
            .to_model_parameters(self.resource_dir.clone())?;
        if self.model.is_some() && self.model_built_from.as_ref() == Some(&mp) {
            return Ok(());
        }
        let model = self.build_model(&mp)?;
        self.model = Some(model);
        self.model_built_from = Some(mp);
        self.outputs = self
            .read_outputs(Matrix3::identity(), Default::default())
            .map_err(|e| format!("initial state: {e}"))?;
        Ok(())
    }

    fn build_model(&self, mp: &ModelParameters) -> Result<Box<dyn MaterialPoint>, String> {
        let factory = (self.resolver)(&mp.model).ok_or_else(|| {
            let known: Vec<String> = model_names().iter().map(|n| format!("{n:?}")).collect();
            format!("unknown model {:?} (known: {})", mp.model, known.join(", "))
        })?;
        factory(mp).map_err(|e| e.to_string())
    }

    fn read_outputs(&self, f: Matrix3<f64>, info: StepInfo) -> Result<Outputs, String> {
        let m = self.model.as_ref().ok_or("no model")?;
        let p = m.stress_pk1();
        let sigma = m.stress_cauchy();
        let energy_density = m.energy_density();
        if p.iter().chain(sigma.iter()).any(|x| !x.is_finite()) || !energy_density.is_finite() {
            return Err("the model produced non-finite stresses or energy".into());
        }
        let mut effects = vec![0.0; effect_outputs().len()];
        for (name, value) in m.outputs() {
            if let Some(i) = effect_outputs().iter().position(|o| o.name == name) {
                if !value.is_finite() {
                    return Err(format!("the model produced a non-finite output {name}"));
                }
                effects[i] = value;
            }
        }
        Ok(Outputs {
            p,
            sigma,
            energy_density,
            info,
            effects,
            f,
        })
    }

    fn lookup(&self, function: &str, vr: u32, ty: VarType) -> Result<&'static Variable, Status> {
        match by_value_reference(vr) {
            Some(v) if v.var_type == ty => Ok(v),
            Some(v) => Err(self.reject(format!(
                "{function}: value reference {vr} ({}) is a {:?}, not a {ty:?}",
                v.name, v.var_type
            ))),
            None => Err(self.reject(format!("{function}: unknown value reference {vr}"))),
        }
    }

    fn needs_model_for(&mut self, function: &str, vars: &[&Variable]) -> Result<(), Status> {
        if self.mode == Mode::InitializationMode
            && vars.iter().any(|v| v.causality == Causality::Output)
        {
            if let Err(msg) = self.ensure_model() {
                return Err(self.enter_error(format!("{function}: {msg}")));
            }
        }
        Ok(())
    }

    fn get_values<T>(
        &mut self,
        function: &str,
        ty: VarType,
        vrs: &[u32],
        read: impl Fn(&Self, &Variable) -> T,
    ) -> Result<Vec<T>, Status> {
        self.check_mode(function, MODES_GET)?;
        let vars = vrs
            .iter()
            .map(|&vr| self.lookup(function, vr, ty))
            .collect::<Result<Vec<_>, _>>()?;
        self.needs_model_for(function, &vars)?;
        Ok(vars.iter().map(|v| read(self, v)).collect())
    }

    /// fmi2GetReal.
    pub fn get_real(&mut self, vrs: &[u32], out: &mut [f64]) -> Status {
        let r = self.get_values("fmi2GetReal", VarType::Real, vrs, |s, v| match v.role {
            Role::F(i, j) => s.inputs[3 * i + j],
            Role::E(i, j) => s.inputs[9 + 3 * i + j],
            Role::P(i, j) => s.outputs.p[(i, j)],
            Role::Sigma(i, j) => s.outputs.sigma[(i, j)],
            Role::EnergyDensity => s.outputs.energy_density,
            Role::EffectOutput(n) => s.outputs.effects[n],
            Role::Param(p) => match s.parameters.get(p) {
                Value::Real(x) => *x,
                _ => f64::NAN,
            },
            _ => f64::NAN,
        });
        match r {
            Ok(v) => {
                out.copy_from_slice(&v);
                Status::Ok
            }
            Err(s) => s,
        }
    }

    /// fmi2GetInteger.
    pub fn get_integer(&mut self, vrs: &[u32], out: &mut [i32]) -> Status {
        let r = self.get_values("fmi2GetInteger", VarType::Integer, vrs, |s, v| {
            let sat = |x: u32| i32::try_from(x).unwrap_or(i32::MAX);
            match v.role {
                Role::NewtonIterations => sat(s.outputs.info.newton_iterations),
                Role::StepCuts => sat(s.outputs.info.step_cuts),
                Role::InternalSteps => sat(s.outputs.info.internal_steps),
                Role::EffectOutput(n) => s.outputs.effects[n]
                    .round()
                    .clamp(i32::MIN as f64, i32::MAX as f64)
                    as i32,
                Role::Param(p) => match s.parameters.get(p) {
                    Value::Integer(x) => *x,
                    _ => 0,
                },
                _ => 0,
            }
        });
        match r {
            Ok(v) => {
                out.copy_from_slice(&v);
                Status::Ok
            }
            Err(s) => s,
        }
    }

    /// fmi2GetBoolean.
    pub fn get_boolean(&mut self, vrs: &[u32], out: &mut [bool]) -> Status {
        let r = self.get_values("fmi2GetBoolean", VarType::Boolean, vrs, |s, v| {
            match v.role {
                Role::Param(p) => matches!(s.parameters.get(p), Value::Boolean(true)),
                _ => false,
            }
        });
        match r {
            Ok(v) => {
                out.copy_from_slice(&v);
                Status::Ok
            }
            Err(s) => s,
        }
    }

    /// fmi2GetString.
    pub fn get_string(&mut self, vrs: &[u32]) -> Result<Vec<String>, Status> {
        self.get_values("fmi2GetString", VarType::String, vrs, |s, v| match v.role {
            Role::Param(p) => match s.parameters.get(p) {
                Value::String(x) => x.clone(),
                _ => String::new(),
            },
            _ => String::new(),
        })
    }

    fn set_values(
        &mut self,
        function: &str,
        ty: VarType,
        vrs: &[u32],
        values: Vec<Value>,
    ) -> Status {
        self.trace(|| format!("{function}({vrs:?}, {values:?})"));
        if let Err(s) = self.check_mode(function, MODES_SET) {
            return s;
        }
        let mut plan = Vec::with_capacity(vrs.len());
        for (&vr, value) in vrs.iter().zip(values) {
            let v = match self.lookup(function, vr, ty) {
                Ok(v) => v,
                Err(s) => return s,
            };
            match v.causality {
                Causality::Output => return self.reject(format!("{function}: {} is an output and cannot be set", v.name)),
                Causality::Parameter if self.mode == Mode::StepMode => {
                    return self.reject(format!(
                        "{function}: parameter {} has variability fixed; set it before fmi2ExitInitializationMode",
                        v.name
                    ))
                }
                Causality::Parameter => {
                    if let Value::Real(x) = value {
                        if !x.is_finite() {
                            return self.reject(format!("{function}: parameter {} = {x} is not finite", v.name));
                        }
                    }
                }
                Causality::Input => {}
            }
            plan.push((v, value));
        }
        for (v, value) in plan {
            match (v.role, value) {
                (Role::F(i, j), Value::Real(x)) => self.inputs[3 * i + j] = x,
                (Role::E(i, j), Value::Real(x)) => self.inputs[9 + 3 * i + j] = x,
                (Role::Param(p), value) => self.parameters.set(p, value),
                _ => {}
            }
        }
        Status::Ok
    }

    /// fmi2SetReal: inputs any time before fmi2Terminate (validated in fmi2DoStep, since hosts set
    /// one value reference per call), parameters before fmi2ExitInitializationMode.
    pub fn set_real(&mut self, vrs: &[u32], values: &[f64]) -> Status {
        self.set_values(
            "fmi2SetReal",
            VarType::Real,
            vrs,
            values.iter().map(|x| Value::Real(*x)).collect(),
        )
    }

    /// fmi2SetInteger.
    pub fn set_integer(&mut self, vrs: &[u32], values: &[i32]) -> Status {
        self.set_values(
            "fmi2SetInteger",
            VarType::Integer,
            vrs,
            values.iter().map(|x| Value::Integer(*x)).collect(),
        )
    }

    /// fmi2SetBoolean.
    pub fn set_boolean(&mut self, vrs: &[u32], values: &[bool]) -> Status {
        self.set_values(
            "fmi2SetBoolean",
            VarType::Boolean,
            vrs,
            values.iter().map(|x| Value::Boolean(*x)).collect(),
        )
    }

    /// fmi2SetString.
    pub fn set_string(&mut self, vrs: &[u32], values: &[String]) -> Status {
        self.set_values(
            "fmi2SetString",
            VarType::String,
            vrs,
            values.iter().map(|x| Value::String(x.clone())).collect(),
        )
    }

    /// The deformation gradient the active inputs define: F itself, or U = √(2E + I).
    fn input_deformation_gradient(&self) -> Result<Matrix3<f64>, String> {
        if self.parameters.strain_input() {
            let e = Matrix3::from_row_slice(&self.inputs[9..18]);
            stretch_from_green_lagrange(&e)
        } else {
            let f = Matrix3::from_row_slice(&self.inputs[..9]);
            for (n, x) in self.inputs[..9].iter().enumerate() {
                if !x.is_finite() {
                    return Err(format!(
                        "input F[{},{}] = {x} is not finite",
                        n / 3 + 1,
                        n % 3 + 1
                    ));
                }
            }
            let j = f.determinant();
            if j.is_nan() || j <= 0.0 {
                return Err(format!("det F = {j:e} ≤ 0 (F must preserve orientation)"));
            }
            Ok(f)
        }
    }

    /// fmi2DoStep: advances from `t` (must equal the current time) to t + h with F held over the
    /// step. Returns Ok, Discard (incomplete step, see module docs) or Error.
    pub fn do_step(&mut self, t: f64, h: f64) -> Status {
        self.trace(|| format!("fmi2DoStep(t = {t}, h = {h})"));
        if let Err(s) = self.check_mode("fmi2DoStep", &[Mode::StepMode]) {
            return s;
        }
        if !(t.is_finite() && h.is_finite() && h > 0.0) {
            return self.reject(format!(
                "fmi2DoStep: currentCommunicationPoint = {t} and communicationStepSize = {h} must be finite, h > 0"
            ));
        }
        let end = t + h;
        if !(end.is_finite() && end > t) {
            return self.reject(format!(
                "fmi2DoStep: t + h = {end} for t = {t}, h = {h}: the end of the step must be finite and later than t"
            ));
        }
        if (t - self.time).abs() > communication_tolerance(self.time, h) {
            return self.reject(format!(
                "fmi2DoStep: currentCommunicationPoint = {t} differs from the instance time {} (restore a state with fmi2SetFMUstate to go back)",
                self.time
            ));
        }
        if let Some(stop) = self.stop_time {
            if t + h > stop + 1e-9 * stop.abs().max(1.0) {
                return self.reject(format!(
                    "fmi2DoStep: t + h = {} is past the stop time {stop}",
                    t + h
                ));
            }
        }
        let f = match self.input_deformation_gradient() {
            Ok(f) => f,
            Err(msg) => {
                return self.enter_error(format!("fmi2DoStep: {msg}; the step was not taken"))
            }
        };
        let Some(model) = self.model.as_mut() else {
            return self.enter_error("fmi2DoStep: no model (internal inconsistency)");
        };
        // A step whose outputs are refused (stresses that overflow for a finite F) must not
        // leave the model at the rejected F: its tangent would then be returned with fmi2OK by
        // fmi2GetDirectionalDerivative, which FMI 2.0 allows in the error state. The snapshot is
        // an in-memory copy (0.2 ms at 100 µm, against tens of ms for a step).
        let before = model.snapshot();
        let status = self.take_step(f, t, h);
        if self.mode == Mode::Error {
            if let Some(model) = self.model.as_mut() {
                if let Err(e) = model.restore(before.as_ref()) {
                    self.log(
                        Status::Error,
                        &format!("fmi2DoStep: the model could not be put back to its last accepted state: {e}"),
                    );
                }
            }
        }
        status
    }

    /// The model's step and the outputs it produced (fmi2DoStep after its argument checks).
    fn take_step(&mut self, f: Matrix3<f64>, t: f64, h: f64) -> Status {
        let Some(model) = self.model.as_mut() else {
            return self.enter_error("fmi2DoStep: no model (internal inconsistency)");
        };
        match model.do_step(&f, t, h) {
            Ok(info) => match self.read_outputs(f, info) {
                Ok(o) => {
                    self.outputs = o;
                    self.time = t + h;
                    self.last_successful_time = self.time;
                    self.discarded = false;
                    Status::Ok
                }
                Err(msg) => self.enter_error(format!("fmi2DoStep: {msg}")),
            },
            Err(ModelError::StepIncomplete { reached, reason }) => {
                let reached = reached.clamp(t, t + h);
                match self.read_outputs(f, Default::default()) {
                    Ok(o) => {
                        self.outputs = o;
                        self.time = reached;
                        self.last_successful_time = reached;
                        self.discarded = true;
                        self.log(
                            Status::Discard,
                            &format!(
                                "fmi2DoStep: step from {t} to {} incomplete, state is at the last successful time {reached}: {reason}",
                                t + h
                            ),
                        );
                        Status::Discard
                    }
                    Err(msg) => self.enter_error(format!("fmi2DoStep: {msg}")),
                }
            }
            Err(e) => self.enter_error(format!("fmi2DoStep: {e}")),
        }
    }

    /// fmi2CancelStep: steps are synchronous, so there is nothing to cancel.
    pub fn cancel_step(&mut self) -> Status {
        self.reject("fmi2CancelStep: fmi2DoStep is synchronous and never returns fmi2Pending; nothing to cancel")
    }

    /// fmi2SetRealInputDerivatives: not supported (canInterpolateInputs = false; F is held).
    pub fn set_real_input_derivatives(&mut self) -> Status {
        self.reject(
            "fmi2SetRealInputDerivatives: not supported (canInterpolateInputs=\"false\"): F is held constant over each step",
        )
    }

    /// fmi2GetRealOutputDerivatives: not supported (maxOutputDerivativeOrder = 0).
    pub fn get_real_output_derivatives(&mut self) -> Status {
        self.reject("fmi2GetRealOutputDerivatives: not supported (maxOutputDerivativeOrder=\"0\")")
    }

    /// fmi2GetStatus: no kind applies (no asynchronous steps).
    pub fn get_status(&mut self, kind: Option<StatusKind>) -> Status {
        match kind {
            Some(StatusKind::DoStepStatus) => self.reject(
                "fmi2GetStatus(fmi2DoStepStatus): only defined after fmi2DoStep returned fmi2Pending, which it never does",
            ),
            k => self.reject(format!("fmi2GetStatus: status kind {k:?} does not have an fmi2Status value")),
        }
    }

    /// fmi2GetRealStatus: fmi2LastSuccessfulTime, s.
    pub fn get_real_status(&mut self, kind: Option<StatusKind>) -> Result<f64, Status> {
        // FMI 2.0 (state table of Co-Simulation): status queries are not allowed in the
        // error state.
        self.check_mode("fmi2GetRealStatus", &[Mode::StepMode, Mode::Terminated])?;
        match kind {
            Some(StatusKind::LastSuccessfulTime) => Ok(self.last_successful_time),
            k => Err(self.reject(format!(
                "fmi2GetRealStatus: status kind {k:?} has no real value"
            ))),
        }
    }

    /// fmi2GetIntegerStatus: FMI 2.0 defines no integer status.
    pub fn get_integer_status(&mut self, kind: Option<StatusKind>) -> Result<i32, Status> {
        Err(self.reject(format!("fmi2GetIntegerStatus: status kind {kind:?} has no integer value (FMI 2.0 defines none)")))
    }

    /// fmi2GetBooleanStatus: fmi2Terminated is always false (after a discard the host may go on
    /// from the last successful time).
    pub fn get_boolean_status(&mut self, kind: Option<StatusKind>) -> Result<bool, Status> {
        // FMI 2.0 (state table of Co-Simulation): status queries are not allowed in the
        // error state.
        self.check_mode("fmi2GetBooleanStatus", &[Mode::StepMode, Mode::Terminated])?;
        match kind {
            Some(StatusKind::Terminated) => Ok(false),
            k => Err(self.reject(format!(
                "fmi2GetBooleanStatus: status kind {k:?} has no boolean value"
            ))),
        }
    }

    /// fmi2GetStringStatus: fmi2PendingStatus is undefined without asynchronous steps.
    pub fn get_string_status(&mut self, kind: Option<StatusKind>) -> Result<String, Status> {
        Err(self.reject(format!(
            "fmi2GetStringStatus: status kind {kind:?} has no string value (fmi2PendingStatus needs an fmi2Pending step, which never happens)"
        )))
    }

    /// fmi2GetFMUstate: the complete state, including the model's hidden state.
    pub fn get_fmu_state(&mut self) -> Result<FmuState, Status> {
        self.trace(|| "fmi2GetFMUstate".into());
        self.check_mode("fmi2GetFMUstate", MODES_GET_STATE)?;
        Ok(FmuState {
            mode: self.mode,
            time: self.time,
            start_time: self.start_time,
            stop_time: self.stop_time,
            last_successful_time: self.last_successful_time,
            discarded: self.discarded,
            parameters: self.parameters.clone(),
            inputs: self.inputs,
            outputs: self.outputs.clone(),
            model: self.model.as_ref().map(|m| SavedModel::Live(m.snapshot())),
        })
    }

    /// fmi2SetFMUstate: restores everything, including the mode; rebuilds the model only if its
    /// parameters differ from those of the current model. All or nothing.
    pub fn set_fmu_state(&mut self, s: &FmuState) -> Status {
        self.trace(|| format!("fmi2SetFMUstate(time = {})", s.time));
        if let Err(st) = self.check_mode("fmi2SetFMUstate", MODES_SET_STATE) {
            return st;
        }
        if !MODES_GET_STATE.contains(&s.mode) {
            return self.reject(format!(
                "fmi2SetFMUstate: a state in mode {:?} cannot be restored",
                s.mode
            ));
        }
        let (model, built_from) = match &s.model {
            None => (None, None),
            Some(saved) => {
                let mp = match s.parameters.to_model_parameters(self.resource_dir.clone()) {
                    Ok(mp) => mp,
                    Err(msg) => return self.reject(format!("fmi2SetFMUstate: {msg}")),
                };
                let reuse = self.model.is_some() && self.model_built_from.as_ref() == Some(&mp);
                let mut m = if reuse {
                    self.model.take().expect("checked")
                } else {
                    match self.build_model(&mp) {
                        Ok(m) => m,
                        Err(msg) => {
                            return self
                                .reject(format!("fmi2SetFMUstate: rebuilding the model: {msg}"))
                        }
                    }
                };
                let restored = match saved {
                    SavedModel::Live(snapshot) => m.restore(snapshot.as_ref()),
                    SavedModel::Bytes(bytes) => m
                        .decode(bytes)
                        .and_then(|snapshot| m.restore(snapshot.as_ref())),
                };
                if let Err(e) = restored {
                    if reuse {
                        self.model = Some(m);
                    }
                    return self.reject(format!("fmi2SetFMUstate: {e}"));
                }
                (Some(m), Some(mp))
            }
        };
        self.model = model;
        self.model_built_from = built_from;
        self.mode = s.mode;
        self.time = s.time;
        self.start_time = s.start_time;
        self.stop_time = s.stop_time;
        self.last_successful_time = s.last_successful_time;
        self.discarded = s.discarded;
        self.parameters = s.parameters.clone();
        self.inputs = s.inputs;
        self.outputs = s.outputs.clone();
        Status::Ok
    }

    /// Checks that the instance may handle state objects (all modes but `Fatal`).
    pub fn check_state_functions(&self, function: &str) -> Status {
        if self.mode == Mode::Fatal {
            self.reject(format!("{function}: the instance is in the fatal state"))
        } else {
            Status::Ok
        }
    }

    /// Logs a rejection of a call decoded by the C layer (null pointers, short buffers...).
    pub fn reject_call(&self, msg: impl AsRef<str>) -> Status {
        self.reject(msg)
    }

    /// fmi2GetDirectionalDerivative wherever outputs can be read (initialization mode, where it
    /// builds the model like fmi2GetReal of an output; step mode; terminated; error): the
    /// consistent algorithmic tangent of the last communication step (of the initial state
    /// before the first step). Unknowns: `P[i,j]` and
    /// `sigma[i,j]`; knowns: the active inputs (`F[i,j]`, or `E[i,j]` if `strain_input`; the chain rule through
    /// U = √(2E + I) uses the symmetric part of the seed).
    pub fn directional_derivative(
        &mut self,
        unknowns: &[u32],
        knowns: &[u32],
        dv_known: &[f64],
        dv_unknown: &mut [f64],
    ) -> Status {
        const F: &str = "fmi2GetDirectionalDerivative";
        if let Err(s) = self.check_mode(F, MODES_GET) {
            return s;
        }
        let strain = self.parameters.strain_input();
        let mut dx = Matrix3::zeros();
        for (&vr, &dv) in knowns.iter().zip(dv_known) {
            let v = match self.lookup(F, vr, VarType::Real) {
                Ok(v) => v,
                Err(s) => return s,
            };
            if !dv.is_finite() {
                return self.reject(format!("{F}: seed for {} = {dv} is not finite", v.name));
            }
            match (v.role, strain) {
                (Role::F(i, j), false) | (Role::E(i, j), true) => dx[(i, j)] += dv,
                (Role::F(..), true) => {
                    return self.reject(format!(
                        "{F}: {} is not an active input (strain_input = true); differentiate with respect to E[i,j]",
                        v.name
                    ))
                }
                (Role::E(..), false) => {
                    return self.reject(format!(
                        "{F}: {} is not an active input (strain_input = false); differentiate with respect to F[i,j]",
                        v.name
                    ))
                }
                _ => return self.reject(format!("{F}: {} is not an input; knowns must be F[i,j] or E[i,j]", v.name)),
            }
        }
        let mut roles = Vec::with_capacity(unknowns.len());
        for &vr in unknowns {
            let v = match self.lookup(F, vr, VarType::Real) {
                Ok(v) => v,
                Err(s) => return s,
            };
            match v.role {
                Role::P(..) | Role::Sigma(..) => roles.push(v.role),
                _ => {
                    return self.reject(format!(
                        "{F}: unknown {} is not supported; unknowns must be P[i,j] or sigma[i,j]",
                        v.name
                    ))
                }
            }
        }
        if self.mode == Mode::InitializationMode {
            if let Err(msg) = self.ensure_model() {
                return self.enter_error(format!("{F}: {msg}"));
            }
        }
        let Some(model) = self.model.as_mut() else {
            return self.reject(format!("{F}: no model"));
        };
        let a = match model.tangent() {
            Ok(a) => a,
            Err(e) => return self.enter_error(format!("{F}: {e}")),
        };
        let f = self.outputs.f;
        let df = if strain {
            stretch_variation(&f, &dx)
        } else {
            dx
        };
        let mut dp = Matrix3::zeros();
        for i in 0..3 {
            for jj in 0..3 {
                let mut s = 0.0;
                for k in 0..3 {
                    for l in 0..3 {
                        s += a[(3 * i + jj, 3 * k + l)] * df[(k, l)];
                    }
                }
                dp[(i, jj)] = s;
            }
        }
        let need_sigma = roles.iter().any(|r| matches!(r, Role::Sigma(..)));
        let dsigma = if need_sigma {
            // σ = P Fᵀ / J ⇒ dσ = (dP Fᵀ + P dFᵀ)/J − σ tr(F⁻¹ dF)
            let j = f.determinant();
            let p = self.outputs.p;
            let sigma = p * f.transpose() / j;
            let finv = f.try_inverse().unwrap_or_else(Matrix3::identity);
            (dp * f.transpose() + p * df.transpose()) / j - sigma * (finv * df).trace()
        } else {
            Matrix3::zeros()
        };
        for (out, role) in dv_unknown.iter_mut().zip(roles) {
            *out = match role {
                Role::P(i, j) => dp[(i, j)],
                Role::Sigma(i, j) => dsigma[(i, j)],
                _ => 0.0,
            };
        }
        Status::Ok
    }
}

/// How far the host's communication point may lie from the instance time (s): the rounding of a
/// host that sums its step sizes (a few ulps of t), but never more than 10⁻⁹ of t and never a
/// noticeable part of the step h (10⁻³·h): at t = 10¹² a host off by 1 000 s is refused.
fn communication_tolerance(time: f64, h: f64) -> f64 {
    let ulps = 8.0 * f64::EPSILON * time.abs();
    (1e-9 * time.abs().max(1.0)).min(1e-3 * h).max(ulps)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fmi::variables::{by_name, value_reference_of};
    use crate::material_point::{ModelSnapshot, Tangent};
    use std::sync::{Arc, Mutex};

    type Log = Arc<Mutex<Vec<(Status, String, String)>>>;

    fn sink(log: &Log) -> LogSink {
        let log = log.clone();
        Box::new(move |s, c, m| log.lock().unwrap().push((s, c.to_string(), m.to_string())))
    }

    /// Test double that cannot complete a step with F[1,1] > 2: it stops halfway.
    struct Fragile(Matrix3<f64>);
    impl MaterialPoint for Fragile {
        fn do_step(&mut self, f: &Matrix3<f64>, t: f64, h: f64) -> Result<StepInfo, ModelError> {
            self.0 = *f;
            if f[(0, 0)] > 2.0 {
                return Err(ModelError::StepIncomplete {
                    reached: t + 0.5 * h,
                    reason: "Newton diverged".into(),
                });
            }
            Ok(StepInfo {
                newton_iterations: 3,
                step_cuts: 0,
                internal_steps: 1,
            })
        }
        fn stress_pk1(&self) -> Matrix3<f64> {
            self.0 - Matrix3::identity()
        }
        fn stress_cauchy(&self) -> Matrix3<f64> {
            self.stress_pk1() * self.0.transpose() / self.0.determinant()
        }
        fn energy_density(&self) -> f64 {
            0.0
        }
        fn tangent(&mut self) -> Result<Tangent, ModelError> {
            Ok(Tangent::identity())
        }
        fn outputs(&self) -> Vec<(String, f64)> {
            vec![("drag.steps".into(), 5.0), ("not.declared".into(), 1.0)]
        }
        fn snapshot(&self) -> Arc<dyn ModelSnapshot> {
            Arc::new(FragileState(self.0))
        }
        fn restore(&mut self, s: &dyn ModelSnapshot) -> Result<(), ModelError> {
            let s = s
                .as_any()
                .downcast_ref::<FragileState>()
                .ok_or(ModelError::InvalidState("type".into()))?;
            self.0 = s.0;
            Ok(())
        }
        fn decode(&self, b: &[u8]) -> Result<Arc<dyn ModelSnapshot>, ModelError> {
            if b.len() != 72 {
                return Err(ModelError::InvalidState("len".into()));
            }
            Ok(Arc::new(FragileState(Matrix3::from_iterator(
                b.chunks(8)
                    .map(|c| f64::from_le_bytes(c.try_into().unwrap())),
            ))))
        }
    }

    #[derive(Debug)]
    struct FragileState(Matrix3<f64>);
    impl ModelSnapshot for FragileState {
        fn encode(&self) -> Result<Vec<u8>, String> {
            Ok(self.0.iter().flat_map(|x| x.to_le_bytes()).collect())
        }
        fn as_any(&self) -> &dyn std::any::Any {
            self
        }
    }

    fn resolver(name: &str) -> Option<ModelFactory> {
        match name {
            "fragile" => Some(|_| Ok(Box::new(Fragile(Matrix3::identity())))),
            other => factory_for(other),
        }
    }

    fn args(guid: &str) -> InstantiateArgs<'_> {
        InstantiateArgs {
            instance_name: "test",
            fmu_type: 1,
            guid,
            resource_location: Some("file:///tmp/"),
            logging_on: false,
        }
    }

    fn vr(name: &str) -> u32 {
        by_name(name).unwrap().value_reference
    }

    fn stepping(model: &str, log: &Log) -> Instance {
        let mut i = Instance::instantiate(&args(GUID), sink(log), resolver).unwrap();
        assert_eq!(i.set_string(&[vr("model")], &[model.into()]), Status::Ok);
        assert_eq!(i.setup_experiment(None, 0.0, None), Status::Ok);
        assert_eq!(i.enter_initialization_mode(), Status::Ok);
        assert_eq!(i.exit_initialization_mode(), Status::Ok);
        i
    }

    #[test]
    fn instantiation_checks() {
        let log: Log = Default::default();
        assert!(Instance::instantiate(&args("{wrong}"), sink(&log), resolver).is_none());
        assert!(log.lock().unwrap().last().unwrap().2.contains("GUID"));
        let mut a = args(GUID);
        a.fmu_type = 0;
        assert!(Instance::instantiate(&a, sink(&log), resolver).is_none());
        let mut a = args(GUID);
        a.resource_location = Some("http://example/x");
        assert!(Instance::instantiate(&a, sink(&log), resolver).is_none());
    }

    #[test]
    fn a_model_that_cannot_be_built_is_reported_and_reset_recovers() {
        // The RVE with a network file that does not exist: the build fails at
        // ExitInitializationMode with a message naming the parameter.
        let log: Log = Default::default();
        let mut i = Instance::instantiate(&args(GUID), sink(&log), resolver).unwrap();
        assert_eq!(
            i.set_string(&[vr("network_file")], &["/nonexistent/net.json".into()]),
            Status::Ok
        );
        i.enter_initialization_mode();
        assert_eq!(i.exit_initialization_mode(), Status::Error);
        assert_eq!(i.mode(), Mode::Error);
        assert!(
            log.lock()
                .unwrap()
                .iter()
                .any(|(_, _, m)| m.contains("network_file")),
            "{:?}",
            log.lock().unwrap()
        );
        assert_eq!(i.reset(), Status::Ok);
        assert_eq!(i.mode(), Mode::Instantiated);
    }

    #[test]
    fn effect_parameters_apply_only_when_set_and_only_to_scenes_that_enable_the_effect() {
        let log: Log = Default::default();
        // Set for a scene without the effect: initialisation fails naming the parameter.
        let mut i = Instance::instantiate(&args(GUID), sink(&log), resolver).unwrap();
        assert_eq!(
            i.set_string(&[vr("scene")], &["quasi_static".into()]),
            Status::Ok
        );
        assert_eq!(i.set_real(&[vr("drag.viscosity")], &[1e-3]), Status::Ok);
        i.enter_initialization_mode();
        assert_eq!(i.exit_initialization_mode(), Status::Error);
        assert!(
            log.lock()
                .unwrap()
                .iter()
                .any(|(_, _, m)| m.contains("drag.viscosity") && m.contains("does not enable")),
            "{:?}",
            log.lock().unwrap()
        );
        // Not set: the start value is only documentation, the scene builds.
        let mut p = ParameterValues::start();
        p.set_by_name("scene", Value::String("quasi_static".into()));
        assert!(
            crate::material_point::rve::scene_for(&p.to_model_parameters(None).unwrap()).is_ok()
        );
        // Set for a scene with the effect: it reaches the effect's table; a refused value names the key.
        p.set_by_name("scene", Value::String("default".into()));
        p.set_by_name("drag.viscosity", Value::Real(2e-3));
        let (scene, _) =
            crate::material_point::rve::scene_for(&p.to_model_parameters(None).unwrap()).unwrap();
        assert_eq!(scene.effects["drag"]["viscosity"].as_float(), Some(2e-3));
        p.set_by_name("drag.viscosity", Value::Real(0.0));
        let err = crate::material_point::rve::scene_for(&p.to_model_parameters(None).unwrap())
            .unwrap_err()
            .to_string();
        assert!(err.contains("viscosity"), "{err}");
    }

    #[test]
    fn directional_derivative_is_available_wherever_outputs_are() {
        // Neo-Hookean at F = I: A_iJkL = λ δ_iJ δ_kL + μ (δ_ik δ_JL + δ_iL δ_Jk).
        let (mu, lambda) = (2.0, 3.0);
        let log: Log = Default::default();
        let mut i = Instance::instantiate(&args(GUID), sink(&log), resolver).unwrap();
        i.set_string(&[vr("model")], &["neo-hookean".into()]);
        i.set_real(
            &[vr("neo_hookean.mu"), vr("neo_hookean.lambda")],
            &[mu, lambda],
        );
        let (unknowns, knowns) = (
            [vr("P[1,1]"), vr("P[2,2]"), vr("P[1,2]"), vr("P[2,1]")],
            [vr("F[1,1]"), vr("F[1,2]")],
        );
        let mut d = [0.0; 4];
        assert_eq!(
            i.directional_derivative(&unknowns, &knowns[..1], &[1.0], &mut d),
            Status::Error,
            "no model yet"
        );
        assert_eq!(i.enter_initialization_mode(), Status::Ok);
        let expected = |d: &[f64; 4], seed: usize| match seed {
            0 => [lambda + 2.0 * mu, lambda, 0.0, 0.0] == *d,
            _ => [0.0, 0.0, mu, mu] == *d,
        };
        for mode in ["initialization", "step", "terminated"] {
            for seed in 0..2 {
                assert_eq!(
                    i.directional_derivative(&unknowns, &knowns[seed..seed + 1], &[1.0], &mut d),
                    Status::Ok,
                    "{mode}"
                );
                assert!(expected(&d, seed), "{mode}, seed {seed}: {d:?}");
            }
            match mode {
                "initialization" => assert_eq!(i.exit_initialization_mode(), Status::Ok),
                "step" => assert_eq!(i.terminate(), Status::Ok),
                _ => {}
            }
        }
    }

    #[test]
    fn time_arithmetic_stays_finite_and_the_communication_point_is_checked_against_h() {
        let log: Log = Default::default();
        let mut i = Instance::instantiate(&args(GUID), sink(&log), resolver).unwrap();
        i.set_string(&[vr("model")], &["neo-hookean".into()]);
        i.enter_initialization_mode();
        assert_eq!(i.exit_initialization_mode(), Status::Ok);
        // A step to 1e308 is legal; the next would end at +inf: refused, time unchanged.
        assert_eq!(i.do_step(0.0, 1e308), Status::Ok);
        assert_eq!(i.do_step(1e308, 1e308), Status::Error);
        assert_eq!(i.time, 1e308);
        assert!(log
            .lock()
            .unwrap()
            .last()
            .unwrap()
            .2
            .contains("must be finite"));
        // A step too small to move t is refused too.
        assert_eq!(i.do_step(1e308, 1.0), Status::Error);
        assert_eq!(i.mode(), Mode::StepMode);

        let mut i = Instance::instantiate(&args(GUID), sink(&log), resolver).unwrap();
        i.set_string(&[vr("model")], &["neo-hookean".into()]);
        i.enter_initialization_mode();
        i.exit_initialization_mode();
        assert_eq!(i.do_step(0.0, 1e12), Status::Ok);
        // 1 000 s off at t = 1e12 (1e-9 of t) is far more than the step: refused.
        assert_eq!(i.do_step(1e12 + 1000.0, 1.0), Status::Error);
        assert_eq!(i.time, 1e12);
        // A host's rounding (a few ulps of t) is accepted.
        let t = 1e12 + 2.0 * f64::EPSILON * 1e12;
        assert_eq!(i.do_step(t, 1.0), Status::Ok);
        assert_eq!(i.time, t + 1.0);
    }

    #[test]
    fn in_the_error_state_status_queries_are_refused_and_the_state_can_be_taken() {
        let log: Log = Default::default();
        let mut i = Instance::instantiate(&args(GUID), sink(&log), resolver).unwrap();
        i.set_string(&[vr("model")], &["neo-hookean".into()]);
        i.enter_initialization_mode();
        i.exit_initialization_mode();
        assert_eq!(i.do_step(0.0, 0.5), Status::Ok);
        let good = i.get_fmu_state().unwrap();
        // det F < 0: the step is not taken and the instance enters the error state.
        i.set_real(&[vr("F[1,1]")], &[-1.0]);
        assert_eq!(i.do_step(0.5, 0.5), Status::Error);
        assert_eq!(i.mode(), Mode::Error);
        assert_eq!(
            i.get_real_status(Some(StatusKind::LastSuccessfulTime)),
            Err(Status::Error)
        );
        assert_eq!(
            i.get_boolean_status(Some(StatusKind::Terminated)),
            Err(Status::Error)
        );
        let failed = i
            .get_fmu_state()
            .expect("fmi2GetFMUstate is allowed in the error state");
        assert_eq!(failed.mode, Mode::Error);
        assert_eq!(failed.time, 0.5);
        // The state taken before recovers the instance.
        assert_eq!(i.set_fmu_state(&good), Status::Ok);
        assert_eq!(i.mode(), Mode::StepMode);
        assert_eq!(
            i.get_real_status(Some(StatusKind::LastSuccessfulTime)),
            Ok(0.5)
        );
    }

    #[test]
    fn out_of_order_calls_are_rejected_without_effect() {
        let log: Log = Default::default();
        let mut i = Instance::instantiate(&args(GUID), sink(&log), resolver).unwrap();
        assert_eq!(i.do_step(0.0, 0.1), Status::Error);
        assert_eq!(i.exit_initialization_mode(), Status::Error);
        let mut out = [0.0];
        assert_eq!(i.get_real(&[vr("P[1,1]")], &mut out), Status::Error);
        assert_eq!(i.mode(), Mode::Instantiated);
        assert_eq!(i.terminate(), Status::Error);
        i.set_string(&[vr("model")], &["neo-hookean".into()]);
        i.enter_initialization_mode();
        assert_eq!(i.setup_experiment(None, 0.0, None), Status::Error);
        i.exit_initialization_mode();
        assert_eq!(i.set_real(&[vr("neo_hookean.mu")], &[5.0]), Status::Error);
        assert_eq!(i.set_real(&[vr("P[1,1]")], &[5.0]), Status::Error);
        assert_eq!(i.set_integer(&[vr("F[1,1]")], &[1]), Status::Error);
        assert_eq!(i.set_real(&[99999], &[1.0]), Status::Error);
        assert_eq!(i.mode(), Mode::StepMode);
        assert_eq!(
            i.do_step(0.5, 0.1),
            Status::Error,
            "wrong communication point"
        );
        assert_eq!(i.do_step(0.0, 0.0), Status::Error, "h = 0");
        assert_eq!(i.mode(), Mode::StepMode);
        assert_eq!(i.do_step(0.0, 0.1), Status::Ok);
        assert_eq!(i.terminate(), Status::Ok);
        assert_eq!(i.do_step(0.1, 0.1), Status::Error);
        let errors = log
            .lock()
            .unwrap()
            .iter()
            .filter(|(s, _, _)| *s == Status::Error)
            .count();
        assert!(errors >= 12, "every rejection is logged ({errors})");
    }

    #[test]
    fn invalid_inputs_enter_error_and_state_restores() {
        let log: Log = Default::default();
        let mut i = stepping("neo-hookean", &log);
        let f11 = vr("F[1,1]");
        i.set_real(&[f11], &[1.2]);
        assert_eq!(i.do_step(0.0, 0.1), Status::Ok);
        let s = i.get_fmu_state().unwrap();
        let mut p = [0.0];
        i.get_real(&[vr("P[1,1]")], &mut p);
        i.set_real(&[f11], &[f64::NAN]);
        assert_eq!(i.do_step(0.1, 0.1), Status::Error);
        assert_eq!(i.mode(), Mode::Error);
        assert_eq!(i.do_step(0.1, 0.1), Status::Error);
        assert_eq!(i.set_fmu_state(&s), Status::Ok);
        assert_eq!(i.mode(), Mode::StepMode);
        i.set_real(&[f11], &[-1.0]);
        assert_eq!(i.do_step(0.1, 0.1), Status::Error);
        assert!(log
            .lock()
            .unwrap()
            .iter()
            .any(|(_, _, m)| m.contains("det F")));
        assert_eq!(i.set_fmu_state(&s), Status::Ok);
        assert_eq!(i.do_step(0.1, 0.1), Status::Ok);
        let mut p2 = [0.0];
        i.get_real(&[vr("P[1,1]")], &mut p2);
        assert_eq!(p[0].to_bits(), p2[0].to_bits());
    }

    /// A finite F whose stresses overflow: fmi2DoStep returns fmi2Error and the model keeps the
    /// last accepted F, so that fmi2GetDirectionalDerivative (allowed in the error state) returns
    /// the accepted step's tangent, not the rejected F's (it returned the latter with fmi2OK).
    #[test]
    fn a_step_whose_stresses_overflow_leaves_the_tangent_of_the_accepted_step() {
        let log: Log = Default::default();
        let mut i = Instance::instantiate(&args(GUID), sink(&log), resolver).unwrap();
        i.set_string(&[vr("model")], &["neo-hookean".into()]);
        i.set_real(
            &[vr("neo_hookean.mu"), vr("neo_hookean.lambda")],
            &[1e307, 1.0],
        );
        i.setup_experiment(None, 0.0, None);
        i.enter_initialization_mode();
        assert_eq!(i.exit_initialization_mode(), Status::Ok);
        let (f11, p11) = (vr("F[1,1]"), vr("P[1,1]"));
        i.set_real(&[f11], &[1.1]);
        assert_eq!(i.do_step(0.0, 1.0), Status::Ok);
        let mut accepted = [0.0; 2];
        assert_eq!(
            i.directional_derivative(&[p11, vr("sigma[1,1]")], &[f11], &[1.0], &mut accepted),
            Status::Ok
        );
        // The analytic A_1111 = μ (1 + F⁻²) + λ (1 − ln J) F⁻² at F = diag(1.1, 1, 1).
        let expected = 1e307 * (1.0 + 1.0 / 1.21) + (1.0 - 1.1f64.ln()) / 1.21;
        assert!(
            (accepted[0] - expected).abs() < 1e-12 * expected,
            "{accepted:?}"
        );
        let mut p = [0.0];
        i.get_real(&[p11], &mut p);

        i.set_real(&[f11], &[50.0]); // P11 ≈ 50 μ overflows
        assert_eq!(i.do_step(1.0, 1.0), Status::Error);
        assert_eq!(i.mode(), Mode::Error);
        assert!(log
            .lock()
            .unwrap()
            .iter()
            .any(|(_, _, m)| m.contains("non-finite stresses")));
        let mut after = [0.0; 2];
        let st = i.directional_derivative(&[p11, vr("sigma[1,1]")], &[f11], &[1.0], &mut after);
        assert_eq!(
            st,
            Status::Ok,
            "allowed in the error state (FMI 2.0 §4.2.4)"
        );
        assert_eq!(
            after.map(f64::to_bits),
            accepted.map(f64::to_bits),
            "the tangent is the accepted step's"
        );
        let mut p_after = [0.0];
        i.get_real(&[p11], &mut p_after);
        assert_eq!(p_after[0].to_bits(), p[0].to_bits());
        assert_eq!(i.time(), 1.0);
    }

    #[test]
    fn incomplete_step_discards_at_last_successful_time() {
        let log: Log = Default::default();
        let mut i = stepping("fragile", &log);
        i.set_debug_logging(true, &["logStatusDiscard"]);
        i.set_real(&[vr("F[1,1]")], &[3.0]);
        assert_eq!(i.do_step(0.0, 1.0), Status::Discard);
        assert_eq!(
            i.get_real_status(Some(StatusKind::LastSuccessfulTime)),
            Ok(0.5)
        );
        assert_eq!(
            i.get_boolean_status(Some(StatusKind::Terminated)),
            Ok(false)
        );
        assert_eq!(i.mode(), Mode::StepMode);
        let mut c = [0];
        i.get_integer(&[vr("drag.steps")], &mut c);
        assert_eq!(c[0], 5);
        // continue from the last successful time with a gentler input
        i.set_real(&[vr("F[1,1]")], &[1.5]);
        assert_eq!(i.do_step(0.0, 0.5), Status::Error, "must continue from 0.5");
        assert_eq!(i.do_step(0.5, 0.5), Status::Ok);
        let mut n = [0];
        i.get_integer(&[vr("newton_iterations")], &mut n);
        assert_eq!(n[0], 3);
        assert!(log
            .lock()
            .unwrap()
            .iter()
            .any(|(s, c, m)| *s == Status::Discard
                && c == "logStatusDiscard"
                && m.contains("0.5")));
    }

    #[test]
    fn strain_input_uses_symmetric_stretch() {
        let log: Log = Default::default();
        let mut i = Instance::instantiate(&args(GUID), sink(&log), resolver).unwrap();
        i.set_string(&[vr("model")], &["neo-hookean".into()]);
        i.set_boolean(&[vr("strain_input")], &[true]);
        i.enter_initialization_mode();
        assert_eq!(i.exit_initialization_mode(), Status::Ok);
        let e = Matrix3::new(0.1, 0.02, 0.0, 0.02, -0.05, 0.03, 0.0, 0.03, 0.2);
        let evrs: Vec<u32> = (0..9)
            .map(|n| value_reference_of(Role::E(n / 3, n % 3)))
            .collect();
        let vals: Vec<f64> = (0..9).map(|n| e[(n / 3, n % 3)]).collect();
        i.set_real(&evrs, &vals);
        assert_eq!(i.do_step(0.0, 0.1), Status::Ok);
        let u = i.outputs.f;
        assert!((u - u.transpose()).amax() == 0.0);
        let green = (u.transpose() * u - Matrix3::identity()) * 0.5;
        assert!((green - e).amax() < 1e-14);
        // not positive definite
        i.set_real(&[evrs[0]], &[-0.6]);
        assert_eq!(i.do_step(0.1, 0.1), Status::Error);
        assert!(log
            .lock()
            .unwrap()
            .iter()
            .any(|(_, _, m)| m.contains("positive definite")));
    }

    #[test]
    fn stretch_variation_matches_finite_differences() {
        let e = Matrix3::new(0.1, 0.02, 0.0, 0.02, -0.05, 0.03, 0.0, 0.03, 0.2);
        let de = Matrix3::new(0.3, -0.2, 0.1, 0.4, 0.5, -0.1, 0.2, 0.0, -0.3);
        let u = stretch_from_green_lagrange(&e).unwrap();
        let eps = 1e-6;
        let sym = |m: Matrix3<f64>| (m + m.transpose()) * 0.5;
        let up = stretch_from_green_lagrange(&sym(e + de * eps)).unwrap();
        let um = stretch_from_green_lagrange(&sym(e - de * eps)).unwrap();
        let fd = (up - um) / (2.0 * eps);
        assert!((stretch_variation(&u, &de) - fd).amax() < 1e-8);
    }

    #[test]
    fn typed_getters_and_setters() {
        let log: Log = Default::default();
        let mut i = Instance::instantiate(&args(GUID), sink(&log), resolver).unwrap();
        assert_eq!(
            i.set_integer(&[vr("seed"), vr("elements_per_fiber")], &[7, 3]),
            Status::Ok
        );
        assert_eq!(
            i.set_string(
                &[vr("scene"), vr("model")],
                &["gel".into(), "neo-hookean".into()]
            ),
            Status::Ok
        );
        // all-or-nothing: a bad value reference in the batch leaves the others unset
        assert_eq!(i.set_integer(&[vr("seed"), 12345], &[9, 1]), Status::Error);
        i.enter_initialization_mode();
        let mut n = [0; 2];
        assert_eq!(
            i.get_integer(&[vr("seed"), vr("elements_per_fiber")], &mut n),
            Status::Ok
        );
        assert_eq!(n, [7, 3]);
        assert_eq!(
            i.get_string(&[vr("scene"), vr("model"), vr("network_file")])
                .unwrap(),
            ["gel", "neo-hookean", ""]
        );
        let mut b = [true];
        assert_eq!(i.get_boolean(&[vr("strain_input")], &mut b), Status::Ok);
        assert!(!b[0]);
        // outputs in initialization mode come from the model built lazily (reference state)
        let mut p = [f64::NAN];
        assert_eq!(i.get_real(&[vr("P[1,1]")], &mut p), Status::Ok);
        assert_eq!(p[0], 0.0);
        assert_eq!(
            i.get_real(&[vr("seed")], &mut p),
            Status::Error,
            "seed is an Integer"
        );
        assert_eq!(
            i.set_real(&[vr("edge_length")], &[f64::INFINITY]),
            Status::Error
        );
        assert_eq!(i.exit_initialization_mode(), Status::Ok);
    }

    #[test]
    fn logging_categories() {
        let log: Log = Default::default();
        let mut i = Instance::instantiate(&args(GUID), sink(&log), resolver).unwrap();
        log.lock().unwrap().clear();
        i.enter_initialization_mode();
        assert!(log.lock().unwrap().is_empty(), "logCalls off by default");
        assert_eq!(i.set_debug_logging(true, &["logCalls"]), Status::Ok);
        i.set_real(&[vr("F[1,1]")], &[1.0]);
        assert!(log.lock().unwrap().iter().any(|(_, c, _)| c == "logCalls"));
        assert_eq!(
            i.set_debug_logging(true, &["noSuchCategory"]),
            Status::Error
        );
        assert_eq!(i.set_debug_logging(false, &[]), Status::Ok);
        log.lock().unwrap().clear();
        i.set_real(&[vr("F[1,1]")], &[1.0]);
        assert!(log.lock().unwrap().is_empty());
        // errors are always reported
        i.do_step(0.0, 1.0);
        assert_eq!(log.lock().unwrap().len(), 1);
    }
}
