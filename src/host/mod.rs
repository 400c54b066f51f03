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
    /// A file of the unpacked FMU could not be read (the path names it).
    #[error("{}: {source}", path.display())]
    File {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// An archive entry beyond the extraction limits ([`UnpackLimits`]): a zip bomb, or limits
    /// to raise.
    #[error("unpacking the FMU: {0}")]
    TooLarge(String),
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

/// Bounds on unpacking an FMU, so that a zip bomb (a 1 GB entry of zeros compresses to 1 MB) is
/// refused naming the entry instead of filling the disk. Homeostat's own FMU unpacks to ≈ 7 MB.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UnpackLimits {
    /// Total uncompressed bytes of all entries (default 1 GiB).
    pub max_total_bytes: u64,
    /// Largest uncompressed/compressed size ratio of one entry larger than 1 MiB (default 200;
    /// deflate reaches about 1 000 only on degenerate data such as runs of zeros).
    pub max_ratio: f64,
}

impl Default for UnpackLimits {
    fn default() -> Self {
        Self {
            max_total_bytes: 1 << 30,
            max_ratio: 200.0,
        }
    }
}

/// Entries up to this size are not held to [`UnpackLimits::max_ratio`] (a small text file of
/// repeated lines compresses well and harms nobody).
const RATIO_EXEMPT_BYTES: u64 = 1 << 20;

/// The prefix of the temporary directories FMUs are unpacked to: `homeostat-fmu-<pid>-…`, so that
/// the directory of a process that was killed (SIGKILL cannot be caught) is recognised and
/// removed by the next [`Fmu::open`].
const TEMP_PREFIX: &str = "homeostat-fmu-";

/// Removes `homeostat-fmu-<pid>-*` directories in the temporary directory whose process no longer
/// exists (no `/proc/<pid>`) and that belong to the same user as `ours` (a directory just
/// created). Errors are ignored: this is housekeeping.
fn remove_stale_unpack_dirs(ours: &Path) {
    use std::os::unix::fs::MetadataExt;
    let Some(parent) = ours.parent() else { return };
    let Ok(me) = std::fs::metadata(ours) else {
        return;
    };
    let Ok(entries) = std::fs::read_dir(parent) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name();
        let Some(rest) = name.to_str().and_then(|n| n.strip_prefix(TEMP_PREFIX)) else {
            continue;
        };
        let Some(pid) = rest.split('-').next().and_then(|p| p.parse::<u32>().ok()) else {
            continue;
        };
        let path = e.path();
        let ours_too =
            std::fs::symlink_metadata(&path).is_ok_and(|m| m.is_dir() && m.uid() == me.uid());
        if ours_too && pid != std::process::id() && !Path::new(&format!("/proc/{pid}")).exists() {
            let _ = std::fs::remove_dir_all(&path);
        }
    }
}

/// Extracts `archive` into `dir` within `limits`: entry names must stay inside `dir` (zip slip),
/// symbolic links are refused, and sizes are counted as the bytes are written (an entry's
/// declared size may lie).
fn unpack(file: std::fs::File, dir: &Path, limits: &UnpackLimits) -> Result<(), HostError> {
    use std::io::Read;
    let mut archive = zip::ZipArchive::new(file)?;
    let mut total = 0u64;
    for i in 0..archive.len() {
        let mut entry = archive.by_index(i)?;
        let name = entry.name().map(|n| n.into_owned()).unwrap_or_default();
        let Some(rel) = entry.enclosed_name() else {
            return Err(HostError::TooLarge(format!(
                "entry {name:?} points outside the archive's directory"
            )));
        };
        if entry.is_symlink() {
            return Err(HostError::TooLarge(format!(
                "entry {name:?} is a symbolic link (an FMU holds plain files)"
            )));
        }
        let out = dir.join(rel);
        if entry.is_dir() {
            std::fs::create_dir_all(&out).map_err(|source| HostError::File {
                path: out.clone(),
                source,
            })?;
            continue;
        }
        if let Some(p) = out.parent() {
            std::fs::create_dir_all(p).map_err(|source| HostError::File {
                path: p.to_path_buf(),
                source,
            })?;
        }
        let compressed = entry.compressed_size().max(1);
        let ratio_cap = (limits.max_ratio * compressed as f64).max(RATIO_EXEMPT_BYTES as f64);
        let budget = limits.max_total_bytes.saturating_sub(total);
        // At most one byte beyond either bound is read before the entry is refused.
        let cap = budget.min(ratio_cap as u64);
        let mut w = std::fs::File::create(&out).map_err(|source| HostError::File {
            path: out.clone(),
            source,
        })?;
        let n = std::io::copy(&mut (&mut entry).take(cap.saturating_add(1)), &mut w).map_err(
            |source| HostError::File {
                path: out.clone(),
                source,
            },
        )?;
        if n > budget {
            return Err(HostError::TooLarge(format!(
                "entry {name:?} takes the unpacked size beyond {} bytes, the limit (UnpackLimits::max_total_bytes; fmu-run --max-unpacked-bytes)",
                limits.max_total_bytes
            )));
        }
        if n > cap {
            return Err(HostError::TooLarge(format!(
                "entry {name:?} expands more than {} times ({compressed} compressed bytes), the limit for entries over 1 MiB (UnpackLimits::max_ratio; fmu-run --max-unpack-ratio): a zip bomb?",
                limits.max_ratio
            )));
        }
        total += n;
    }
    Ok(())
}

impl Fmu {
    /// Unpacks `path` (an `.fmu` zip) into a temporary directory within the default
    /// [`UnpackLimits`], parses its model description and loads
    /// `binaries/linux64/<modelIdentifier>.so`, checking that all 34 functions exist.
    pub fn open(path: &Path) -> Result<Self, HostError> {
        Self::open_with_limits(path, &UnpackLimits::default(), |_| {})
    }

    /// As [`Self::open`], within `limits`; `unpacking_to` is called with the temporary directory
    /// before anything is written to it (fmu-run removes it on Ctrl-C). The directory is removed
    /// when the [`Fmu`] is dropped, and on every error; directories left by killed processes are
    /// removed at the next call.
    pub fn open_with_limits(
        path: &Path,
        limits: &UnpackLimits,
        unpacking_to: impl FnOnce(&Path),
    ) -> Result<Self, HostError> {
        let file = std::fs::File::open(path).map_err(|source| HostError::File {
            path: path.to_path_buf(),
            source,
        })?;
        let dir = tempfile::Builder::new()
            .prefix(&format!("{TEMP_PREFIX}{}-", std::process::id()))
            .tempdir()?;
        remove_stale_unpack_dirs(dir.path());
        unpacking_to(dir.path());
        unpack(file, dir.path(), limits)?;
        let root = dir.path().to_path_buf();
        let mut fmu = Self::open_unpacked(&root)?;
        fmu._dir = Some(dir);
        Ok(fmu)
    }

    /// Opens an already unpacked FMU directory.
    pub fn open_unpacked(root: &Path) -> Result<Self, HostError> {
        let md = root.join("modelDescription.xml");
        let xml = std::fs::read_to_string(&md).map_err(|source| HostError::File {
            path: md.clone(),
            source,
        })?;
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
