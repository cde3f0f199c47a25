//! Writing output files safely: a temporary name in the same folder, then a rename.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use crate::error::RecordingError;

/// Writes `bytes` to `path` through a temporary file in the same folder and a rename, so the
/// target is either the old file or the complete new one. Every output file of the workspace
/// (reports, models, runs) goes through here; the error names the file and the step.
///
/// # Errors
/// [`RecordingError::Io`] naming the temporary or the target file.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), RecordingError> {
    let tmp = temp_sibling(path, "tmp");
    let result = (|| {
        let mut f =
            std::fs::File::create(&tmp).map_err(|e| RecordingError::io(&tmp, "create", e))?;
        f.write_all(bytes)
            .map_err(|e| RecordingError::io(&tmp, "write", e))?;
        f.sync_all()
            .map_err(|e| RecordingError::io(&tmp, "sync", e))?;
        std::fs::rename(&tmp, path).map_err(|e| RecordingError::io(path, "rename", e))
    })();
    if result.is_err() {
        // Best effort: the error that matters is the one we return.
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// `<dir>/.<file name>.<pid>.<n>.<suffix>`: hidden, in the same folder (same filesystem, so the
/// rename is atomic), and unique per call (`n` counts calls in this process), so two threads
/// writing the same file never share a temporary.
fn temp_sibling(path: &Path, suffix: &str) -> PathBuf {
    static CALLS: AtomicU64 = AtomicU64::new(0);
    let n = CALLS.fetch_add(1, Ordering::Relaxed);
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "run".into());
    let dir = path.parent().unwrap_or_else(|| Path::new(""));
    dir.join(format!(".{name}.{}.{n}.{suffix}", std::process::id()))
}
