//! An FMI 2.0 co-simulation importer, the host side used by `fmu-run`, the integration tests and
//! the benchmark: unpack an `.fmu` ([`Fmu::open`]), parse its `modelDescription.xml`
//! ([`description`]), load its binary and resolve all 34 functions ([`library`]), and drive
//! instances through a safe wrapper ([`slave::Slave`]). Nothing here knows what the FMU models.

pub mod description;
pub mod library;
pub mod slave;

use std::path::{Path, PathBuf};
use std::sync::Arc;

pub use description::{ModelDescription, ScalarVariable};
pub use library::Fmi2Library;
pub use slave::{FmiError, LogRecord, Slave};

/// Why an FMU could not be opened or used.
#[derive(Debug, thiserror::Error)]
pub enum HostError {
    /// File system.
    #[error("{0}")]
    Io(#[from] std::io::Error),
    /// Not a zip archive, or a corrupt one.
    #[error("unpacking the FMU: {0}")]
    Zip(#[from] zip::result::ZipError),
    /// modelDescription.xml does not parse.
    #[error("modelDescription.xml: {0}")]
    Description(String),
    /// The binary could not be loaded or misses functions.
    #[error("{0}")]
    Library(String),
    /// A named variable does not exist (or has the wrong causality).
    #[error("{0}")]
    Variable(String),
}

/// An unpacked FMU with its model description and loaded binary.
pub struct Fmu {
    /// Kept alive so the unpacked files exist as long as the FMU is used.
    _dir: Option<tempfile::TempDir>,
    root: PathBuf,
    /// The parsed model description.
    pub description: ModelDescription,
    /// The loaded binary.
    pub library: Arc<Fmi2Library>,
}

impl Fmu {
    /// Unpacks `path` (an `.fmu` zip) into a temporary directory, parses its model description
    /// and loads `binaries/linux64/<modelIdentifier>.so`, checking that all 34 functions exist.
    pub fn open(path: &Path) -> Result<Self, HostError> {
        let dir = tempfile::Builder::new()
            .prefix("homeostat-fmu-")
            .tempdir()?;
        let file = std::fs::File::open(path)?;
        zip::ZipArchive::new(file)?.extract(dir.path())?;
        let root = dir.path().to_path_buf();
        let mut fmu = Self::open_unpacked(&root)?;
        fmu._dir = Some(dir);
        Ok(fmu)
    }

    /// Opens an already unpacked FMU directory.
    pub fn open_unpacked(root: &Path) -> Result<Self, HostError> {
        let xml = std::fs::read_to_string(root.join("modelDescription.xml"))?;
        let description = ModelDescription::parse(&xml)?;
        let cs = description.co_simulation.as_ref().ok_or_else(|| {
            HostError::Description("the FMU does not support co-simulation".into())
        })?;
        let so = root
            .join("binaries")
            .join("linux64")
            .join(format!("{}.so", cs.model_identifier));
        let library = Arc::new(Fmi2Library::load(&so)?);
        Ok(Self {
            _dir: None,
            root: root.to_path_buf(),
            description,
            library,
        })
    }

    /// The unpacked root directory.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The `file:///…/resources/` URI to pass to fmi2Instantiate.
    pub fn resource_uri(&self) -> String {
        crate::fmi::uri::file_uri(&self.root.join("resources"))
    }

    /// Instantiates a co-simulation slave.
    pub fn instantiate(&self, name: &str, logging_on: bool) -> Result<Slave, FmiError> {
        Slave::instantiate(
            self.library.clone(),
            name,
            &self.description.guid,
            &self.resource_uri(),
            logging_on,
        )
    }
}
