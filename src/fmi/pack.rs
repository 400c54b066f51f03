//! Builds the FMU archive `Homeostat.fmu` (a zip):
//!
//! ```text
//! modelDescription.xml              generated from the variables table
//! binaries/linux64/homeostat.so     the release cdylib libhomeostat.so, renamed to the modelIdentifier
//! resources/                        the repository's resources/ tree, and scenes/ as resources/scenes/
//! documentation/index.html          entry point (embeds docs/FMU.md), plus documentation/FMU.md
//! ```

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use zip::write::SimpleFileOptions;

use super::variables::{model_description_xml, MODEL_IDENTIFIER};

/// What to pack.
#[derive(Clone, Debug)]
pub struct PackOptions {
    /// The built shared library (`target/release/libhomeostat.so`).
    pub library: PathBuf,
    /// Repository root: `resources/`, `scenes/` and `docs/FMU.md` are taken from here.
    pub root: PathBuf,
    /// Output file, e.g. `fmu/Homeostat.fmu`.
    pub output: PathBuf,
}

/// What was packed.
#[derive(Clone, Debug)]
pub struct PackReport {
    /// The archive written.
    pub output: PathBuf,
    /// Archive entries, in order.
    pub entries: Vec<String>,
    /// Archive size, bytes.
    pub bytes: u64,
}

/// Why packing failed.
#[derive(Debug, thiserror::Error)]
pub enum PackError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// The zip writer failed.
    #[error("zip: {0}")]
    Zip(#[from] zip::result::ZipError),
    /// A required input is missing.
    #[error("missing {0} (build it first: cargo build --release)")]
    Missing(PathBuf),
}

fn io<T>(path: &Path, r: std::io::Result<T>) -> Result<T, PackError> {
    r.map_err(|source| PackError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// All files under `dir` (recursively), sorted, as (path, path relative to `dir` with `/`).
fn files_under(dir: &Path) -> Result<Vec<(PathBuf, String)>, PackError> {
    let mut out = Vec::new();
    if !dir.is_dir() {
        return Ok(out);
    }
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for entry in io(&d, fs::read_dir(&d))? {
            let entry = io(&d, entry)?;
            let p = entry.path();
            if p.is_dir() {
                stack.push(p);
            } else if p.is_file() {
                let rel = p
                    .strip_prefix(dir)
                    .expect("under dir")
                    .components()
                    .map(|c| c.as_os_str().to_string_lossy())
                    .collect::<Vec<_>>()
                    .join("/");
                out.push((p, rel));
            }
        }
    }
    out.sort_by(|a, b| a.1.cmp(&b.1));
    Ok(out)
}

fn html_escape(s: &str) -> String {
    quick_xml::escape::escape(s).into_owned()
}

/// Writes the archive; deterministic (sorted entries, fixed timestamps) for identical inputs.
pub fn pack(opts: &PackOptions) -> Result<PackReport, PackError> {
    if !opts.library.is_file() {
        return Err(PackError::Missing(opts.library.clone()));
    }
    let library = io(&opts.library, fs::read(&opts.library))?;
    let doc_path = opts.root.join("docs").join("FMU.md");
    let doc = if doc_path.is_file() {
        io(&doc_path, fs::read_to_string(&doc_path))?
    } else {
        String::from("# Homeostat FMU\n")
    };

    let mut entries: Vec<(String, Vec<u8>)> = vec![
        (
            "modelDescription.xml".into(),
            model_description_xml().into_bytes(),
        ),
        (format!("binaries/linux64/{MODEL_IDENTIFIER}.so"), library),
    ];
    let mut resources = Vec::new();
    for (p, rel) in files_under(&opts.root.join("resources"))? {
        resources.push((format!("resources/{rel}"), io(&p, fs::read(&p))?));
    }
    for (p, rel) in files_under(&opts.root.join("scenes"))? {
        resources.push((format!("resources/scenes/{rel}"), io(&p, fs::read(&p))?));
    }
    if resources.is_empty() {
        resources.push((
            "resources/README".into(),
            b"Scene presets (scenes/NAME.toml) and pre-generated networks of the Homeostat FMU.\n"
                .to_vec(),
        ));
    }
    resources.sort_by(|a, b| a.0.cmp(&b.0));
    resources.dedup_by(|a, b| a.0 == b.0);
    entries.extend(resources);
    let index = format!(
        "<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>Homeostat FMU</title></head>\n<body>\n\
         <p>The FMU documentation in Markdown: <a href=\"FMU.md\">FMU.md</a>. Its text:</p>\n<pre>\n{}</pre>\n</body></html>\n",
        html_escape(&doc)
    );
    entries.push(("documentation/index.html".into(), index.into_bytes()));
    entries.push(("documentation/FMU.md".into(), doc.into_bytes()));

    if let Some(parent) = opts.output.parent() {
        if !parent.as_os_str().is_empty() {
            io(parent, fs::create_dir_all(parent))?;
        }
    }
    let tmp = opts.output.with_extension("fmu.partial");
    let file = io(&tmp, fs::File::create(&tmp))?;
    let mut zip = zip::ZipWriter::new(file);
    let options = SimpleFileOptions::default().compression_method(zip::CompressionMethod::Deflated);
    for (name, data) in &entries {
        let o = if name.ends_with(".so") {
            options.unix_permissions(0o755)
        } else {
            options.unix_permissions(0o644)
        };
        zip.start_file(name.as_str(), o)?;
        io(&tmp, zip.write_all(data))?;
    }
    zip.finish()?;
    io(&opts.output, fs::rename(&tmp, &opts.output))?;
    let bytes = io(&opts.output, fs::metadata(&opts.output))?.len();
    Ok(PackReport {
        output: opts.output.clone(),
        entries: entries.into_iter().map(|e| e.0).collect(),
        bytes,
    })
}
