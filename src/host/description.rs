//! `modelDescription.xml` as the importer needs it, parsed with quick-xml's serde support.

use serde::Deserialize;

use super::HostError;

/// The root element (the parts an importer uses; others are ignored).
#[derive(Debug, Deserialize)]
pub struct ModelDescription {
    /// "2.0".
    #[serde(rename = "@fmiVersion")]
    pub fmi_version: String,
    /// Model name.
    #[serde(rename = "@modelName")]
    pub model_name: String,
    /// GUID to pass to fmi2Instantiate.
    #[serde(rename = "@guid")]
    pub guid: String,
    /// Co-simulation capabilities, if supported.
    #[serde(rename = "CoSimulation")]
    pub co_simulation: Option<CoSimulation>,
    /// Default experiment.
    #[serde(rename = "DefaultExperiment")]
    pub default_experiment: Option<DefaultExperiment>,
    /// The variables.
    #[serde(rename = "ModelVariables")]
    pub model_variables: ModelVariables,
}

/// `<CoSimulation>`.
#[derive(Debug, Deserialize)]
pub struct CoSimulation {
    /// Base name of the binary.
    #[serde(rename = "@modelIdentifier")]
    pub model_identifier: String,
    /// fmi2GetDirectionalDerivative usable.
    #[serde(rename = "@providesDirectionalDerivative", default)]
    pub provides_directional_derivative: bool,
    /// FMU states usable.
    #[serde(rename = "@canGetAndSetFMUstate", default)]
    pub can_get_and_set_fmu_state: bool,
    /// FMU states serialisable.
    #[serde(rename = "@canSerializeFMUstate", default)]
    pub can_serialize_fmu_state: bool,
}

/// `<DefaultExperiment>`.
#[derive(Debug, Deserialize)]
pub struct DefaultExperiment {
    /// s.
    #[serde(rename = "@startTime")]
    pub start_time: Option<f64>,
    /// s.
    #[serde(rename = "@stopTime")]
    pub stop_time: Option<f64>,
    /// s.
    #[serde(rename = "@stepSize")]
    pub step_size: Option<f64>,
}

/// `<ModelVariables>`.
#[derive(Debug, Deserialize)]
pub struct ModelVariables {
    /// In document order (1-based indices of ModelStructure count these).
    #[serde(rename = "ScalarVariable", default)]
    pub variables: Vec<ScalarVariable>,
}

/// The type element of a variable.
#[derive(Debug, Deserialize, Default)]
pub struct TypeAttributes {
    /// Start value as written.
    #[serde(rename = "@start")]
    pub start: Option<String>,
    /// Unit.
    #[serde(rename = "@unit")]
    pub unit: Option<String>,
}

/// `<ScalarVariable>`.
#[derive(Debug, Deserialize)]
pub struct ScalarVariable {
    /// Name.
    #[serde(rename = "@name")]
    pub name: String,
    /// Value reference.
    #[serde(rename = "@valueReference")]
    pub value_reference: u32,
    /// Causality (default "local").
    #[serde(rename = "@causality")]
    pub causality: Option<String>,
    /// Variability.
    #[serde(rename = "@variability")]
    pub variability: Option<String>,
    /// Description.
    #[serde(rename = "@description")]
    pub description: Option<String>,
    /// Present for Real variables.
    #[serde(rename = "Real")]
    pub real: Option<TypeAttributes>,
    /// Present for Integer variables.
    #[serde(rename = "Integer")]
    pub integer: Option<TypeAttributes>,
    /// Present for Boolean variables.
    #[serde(rename = "Boolean")]
    pub boolean: Option<TypeAttributes>,
    /// Present for String variables.
    #[serde(rename = "String")]
    pub string: Option<TypeAttributes>,
}

/// The base type of a variable.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BaseType {
    /// fmi2Real.
    Real,
    /// fmi2Integer.
    Integer,
    /// fmi2Boolean.
    Boolean,
    /// fmi2String.
    String,
}

impl ScalarVariable {
    /// The base type (an enumeration counts as Integer; FMI requires exactly one type element).
    pub fn base_type(&self) -> Option<BaseType> {
        match (&self.real, &self.integer, &self.boolean, &self.string) {
            (Some(_), None, None, None) => Some(BaseType::Real),
            (None, Some(_), None, None) => Some(BaseType::Integer),
            (None, None, Some(_), None) => Some(BaseType::Boolean),
            (None, None, None, Some(_)) => Some(BaseType::String),
            _ => None,
        }
    }

    /// The causality, "local" when absent.
    pub fn causality(&self) -> &str {
        self.causality.as_deref().unwrap_or("local")
    }

    /// Unit of a Real variable.
    pub fn unit(&self) -> Option<&str> {
        self.real.as_ref().and_then(|r| r.unit.as_deref())
    }
}

impl ModelDescription {
    /// Parses the XML text.
    pub fn parse(xml: &str) -> Result<Self, HostError> {
        let md: Self =
            quick_xml::de::from_str(xml).map_err(|e| HostError::Description(e.to_string()))?;
        if md.fmi_version != "2.0" {
            return Err(HostError::Description(format!(
                "fmiVersion {:?}, this importer reads 2.0",
                md.fmi_version
            )));
        }
        for v in &md.model_variables.variables {
            if v.base_type().is_none() {
                return Err(HostError::Description(format!(
                    "variable {} has no single type element",
                    v.name
                )));
            }
        }
        Ok(md)
    }

    /// The variable called `name`.
    pub fn variable(&self, name: &str) -> Option<&ScalarVariable> {
        self.model_variables
            .variables
            .iter()
            .find(|v| v.name == name)
    }

    /// Variables of a causality, in document order.
    pub fn with_causality<'a>(
        &'a self,
        causality: &'a str,
    ) -> impl Iterator<Item = &'a ScalarVariable> + 'a {
        self.model_variables
            .variables
            .iter()
            .filter(move |v| v.causality() == causality)
    }
}
