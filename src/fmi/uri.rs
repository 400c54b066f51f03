//! The `fmuResourceLocation` argument of fmi2Instantiate, turned into a local directory.
//!
//! Hosts write the same location in several forms: `file:/abs/dir` (RFC 8089 minimal form),
//! `file:///abs/dir`, `file://localhost/abs/dir`, percent-encoded (`%20` for a space), with a
//! trailing slash (fmusim) or without (fmpy). All are accepted. A plain absolute path (`/abs/dir`,
//! not a URI) is accepted too, because some hand-written hosts pass one; relative paths, other
//! schemes and remote hosts are refused.

use std::path::PathBuf;

use percent_encoding::percent_decode_str;

/// Why a resource location was refused.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum UriError {
    /// Empty string.
    #[error("empty resource location")]
    Empty,
    /// A scheme other than `file`.
    #[error("unsupported URI scheme in {0:?} (only file: URIs are supported)")]
    Scheme(String),
    /// `file://host/...` with a host other than `localhost`.
    #[error("resource location {0:?} names a remote host")]
    RemoteHost(String),
    /// Not an absolute path after decoding.
    #[error("resource location {0:?} is not an absolute path")]
    NotAbsolute(String),
    /// Percent-encoding that does not decode to UTF-8.
    #[error("resource location {0:?} is not valid percent-encoded UTF-8")]
    Encoding(String),
}

/// The local directory that `location` names, without a trailing slash (except the root `/`).
pub fn resource_dir(location: &str) -> Result<PathBuf, UriError> {
    let loc = location.trim();
    if loc.is_empty() {
        return Err(UriError::Empty);
    }
    let path_part = if loc.starts_with('/') {
        // A plain path; no percent-decoding (a literal '%' in a path is legal).
        return finish(loc.to_string(), location);
    } else if let Some(colon) = loc.find(':') {
        let (scheme, rest) = (&loc[..colon], &loc[colon + 1..]);
        if !scheme.eq_ignore_ascii_case("file") {
            return Err(UriError::Scheme(location.into()));
        }
        if let Some(after) = rest.strip_prefix("//") {
            // authority up to the next '/'
            let (host, path) = match after.find('/') {
                Some(i) => (&after[..i], &after[i..]),
                None => (after, "/"),
            };
            if !(host.is_empty() || host.eq_ignore_ascii_case("localhost")) {
                return Err(UriError::RemoteHost(location.into()));
            }
            path.to_string()
        } else {
            rest.to_string()
        }
    } else {
        return Err(UriError::NotAbsolute(location.into()));
    };
    // Query or fragment parts have no meaning for a directory.
    let path_part = path_part.split(['?', '#']).next().unwrap_or("").to_string();
    let decoded = percent_decode_str(&path_part)
        .decode_utf8()
        .map_err(|_| UriError::Encoding(location.into()))?
        .into_owned();
    finish(decoded, location)
}

fn finish(mut path: String, location: &str) -> Result<PathBuf, UriError> {
    if !path.starts_with('/') {
        return Err(UriError::NotAbsolute(location.into()));
    }
    while path.len() > 1 && path.ends_with('/') {
        path.pop();
    }
    Ok(PathBuf::from(path))
}

/// The `file:///…/` URI of a local directory (percent-encoded, with trailing slash), as a host
/// would pass it.
pub fn file_uri(dir: &std::path::Path) -> String {
    use percent_encoding::{utf8_percent_encode, AsciiSet, CONTROLS};
    const PATH: &AsciiSet = &CONTROLS
        .add(b' ')
        .add(b'"')
        .add(b'#')
        .add(b'%')
        .add(b'<')
        .add(b'>')
        .add(b'?')
        .add(b'`')
        .add(b'{')
        .add(b'}');
    let s = dir.to_string_lossy();
    let mut uri = format!("file://{}", utf8_percent_encode(&s, PATH));
    if !uri.ends_with('/') {
        uri.push('/');
    }
    uri
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn all_forms_agree() {
        let want = PathBuf::from("/tmp/my fmu/resources");
        for form in [
            "file:/tmp/my%20fmu/resources",
            "file:/tmp/my%20fmu/resources/",
            "file:///tmp/my%20fmu/resources",
            "file:///tmp/my%20fmu/resources/",
            "file://localhost/tmp/my%20fmu/resources",
            "file://LOCALHOST/tmp/my%20fmu/resources//",
            "FILE:///tmp/my%20fmu/resources",
            "/tmp/my fmu/resources/",
        ] {
            assert_eq!(resource_dir(form).unwrap(), want, "{form}");
        }
        assert_eq!(resource_dir("file:///").unwrap(), PathBuf::from("/"));
        assert_eq!(
            resource_dir("file:///a/%C3%A9").unwrap(),
            PathBuf::from("/a/é")
        );
    }

    #[test]
    fn refusals() {
        assert_eq!(resource_dir(""), Err(UriError::Empty));
        assert!(matches!(
            resource_dir("http://x/y"),
            Err(UriError::Scheme(_))
        ));
        assert!(matches!(
            resource_dir("file://server/share"),
            Err(UriError::RemoteHost(_))
        ));
        assert!(matches!(
            resource_dir("relative/dir"),
            Err(UriError::NotAbsolute(_))
        ));
        assert!(matches!(
            resource_dir("file:relative"),
            Err(UriError::NotAbsolute(_))
        ));
        assert!(matches!(
            resource_dir("file:///a/%FF"),
            Err(UriError::Encoding(_))
        ));
    }

    #[test]
    fn file_uri_round_trips() {
        let d = PathBuf::from("/tmp/with space/é#x");
        assert_eq!(resource_dir(&file_uri(&d)).unwrap(), d);
    }
}
