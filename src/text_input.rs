//! Bounded reading of the small text inputs a user names (scene files, input tables): a path
//! such as `/dev/zero` or a 10 GB file by mistake is refused after reading at most the limit,
//! instead of being read until memory runs out.

use std::io::Read;
use std::path::Path;

/// Largest scene file or input table read (bytes): 16 MiB. A scene is a few kB; a table of
/// 10⁵ rows of ten numbers is about 2 MB.
pub const MAX_TEXT_INPUT_BYTES: u64 = 16 << 20;

/// Reads `path` as UTF-8 text of at most `limit` bytes (`what` names the kind of file in the
/// error). A larger file (or an endless one like `/dev/zero`) is an
/// [`std::io::ErrorKind::InvalidData`] error naming the limit; at most `limit + 1` bytes are read.
pub fn read_to_string_limited(path: &Path, limit: u64, what: &str) -> std::io::Result<String> {
    let file = std::fs::File::open(path)?;
    let mut bytes = Vec::new();
    file.take(limit.saturating_add(1)).read_to_end(&mut bytes)?;
    if bytes.len() as u64 > limit {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!(
                "larger than {} MiB, the limit for {what} (is it the right file?)",
                limit >> 20
            ),
        ));
    }
    String::from_utf8(bytes).map_err(|e| {
        std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("not UTF-8 text ({e})"),
        )
    })
}
