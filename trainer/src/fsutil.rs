//! File writing that never leaves a half-written file behind, on the
//! `atomicwrites` crate (a temporary file beside the target, synced and
//! renamed over it, the directory synced; removed if anything fails).

use std::io::Write;
use std::path::Path;

/// Writes `bytes` to `path` atomically: a crash leaves either the old file
/// or the new one, never a torn one; a failed write leaves no temporary
/// file.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    atomicwrites::AtomicFile::new(path, atomicwrites::AllowOverwrite)
        .write(|f| f.write_all(bytes))
        .map_err(std::io::Error::other)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replaces_whole_file_and_leaves_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.json");
        write_atomic(&p, b"first").unwrap();
        write_atomic(&p, b"second").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"second");
        let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
        assert_eq!(names.len(), 1);
        assert!(write_atomic(Path::new("/nonexistent-dir/x"), b"").is_err());
        // A directory in the way: an error, and no temporary left behind.
        std::fs::create_dir(dir.path().join("d")).unwrap();
        assert!(write_atomic(&dir.path().join("d"), b"x").is_err());
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 2);
    }
}
