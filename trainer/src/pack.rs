//! The published form of a study or an experiment: its run directories
//! (`runs/…`: config, scenario, provenance, metrics, result of every run)
//! in one archive, `runs.tar.gz`, instead of hundreds of small files.
//! `--collect` reads the runs from the directory if they are there, else
//! from the archive, so a published folder rebuilds its report from its
//! own data.
//!
//! The archive is reproducible: entries in sorted path order, modification
//! times, owners and modes fixed, so packing the same runs twice gives the
//! same bytes (and a diff of a republished study shows only what changed).
//! Checkpoints (`*.safetensors`) are left out: they are the trained
//! weights, which `swarmpilot reproduce` rebuilds from the run's own files;
//! so are each run's `curves.png` (drawn from its `metrics.jsonl`) and
//! `log.txt`.

use crate::error::TrainError;
use std::fs;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

/// The archive's file name inside a published folder.
pub const ARCHIVE: &str = "runs.tar.gz";
/// The directory of the runs inside a study or experiment folder.
pub const RUNS: &str = "runs";

/// Files of a run that are not published: checkpoints (the weights,
/// rebuilt by `swarmpilot reproduce`), the learning-curve picture (drawn
/// again from `metrics.jsonl` by `swarmpilot plot`) and the progress log.
fn published(path: &Path) -> bool {
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
    !(name.ends_with(".safetensors") || name == "curves.png" || name == "log.txt")
}

fn io(p: &Path, e: impl std::fmt::Display) -> TrainError {
    TrainError::Config(format!("{}: {e}", p.display()))
}

/// Every published file under `dir/runs`, as paths relative to `dir`, sorted.
fn run_files(dir: &Path) -> Result<Vec<PathBuf>, TrainError> {
    let mut out = Vec::new();
    let mut stack = vec![dir.join(RUNS)];
    while let Some(d) = stack.pop() {
        for e in fs::read_dir(&d).map_err(|e| io(&d, e))? {
            let e = e.map_err(|e| io(&d, e))?;
            let p = e.path();
            let ty = e.file_type().map_err(|e| io(&p, e))?;
            if ty.is_dir() {
                stack.push(p);
            } else if ty.is_file() && published(&p) {
                out.push(p.strip_prefix(dir).expect("under dir").to_path_buf());
            }
        }
    }
    out.sort();
    Ok(out)
}

/// Packs `dir/runs` into `dir/runs.tar.gz` (written atomically), checks
/// that the archive reads back to the same files, and, with `remove`,
/// deletes `dir/runs`. Returns the number of files packed.
pub fn pack(dir: &Path, remove: bool) -> Result<usize, TrainError> {
    let files = run_files(dir)?;
    if files.is_empty() {
        return Err(TrainError::Config(format!(
            "{}: no runs to pack (expected {RUNS}/ with run directories)",
            dir.display()
        )));
    }
    let dest = dir.join(ARCHIVE);
    let tmp = dir.join(format!(".{ARCHIVE}.tmp"));
    {
        let f = fs::File::create(&tmp).map_err(|e| io(&tmp, e))?;
        let gz = flate2::write::GzEncoder::new(f, flate2::Compression::best());
        let mut tar = tar::Builder::new(gz);
        tar.mode(tar::HeaderMode::Deterministic);
        for rel in &files {
            let bytes = fs::read(dir.join(rel)).map_err(|e| io(rel, e))?;
            let mut h = tar::Header::new_gnu();
            h.set_size(bytes.len() as u64);
            h.set_mode(0o644);
            h.set_mtime(0);
            h.set_uid(0);
            h.set_gid(0);
            h.set_entry_type(tar::EntryType::Regular);
            tar.append_data(&mut h, rel, bytes.as_slice())
                .map_err(|e| io(rel, e))?;
        }
        let gz = tar.into_inner().map_err(|e| io(&tmp, e))?;
        let mut f = gz.finish().map_err(|e| io(&tmp, e))?;
        f.flush().map_err(|e| io(&tmp, e))?;
        f.sync_all().map_err(|e| io(&tmp, e))?;
    }
    // Read it back before anything is removed: every file, byte for byte.
    let back = tempfile::tempdir().map_err(|e| io(dir, e))?;
    unpack_into(&tmp, back.path())?;
    for rel in &files {
        let a = fs::read(dir.join(rel)).map_err(|e| io(rel, e))?;
        let b = fs::read(back.path().join(rel)).map_err(|e| io(rel, e))?;
        if a != b {
            return Err(TrainError::Config(format!(
                "{}: {} reads back different from the archive; nothing removed",
                dir.display(),
                rel.display()
            )));
        }
    }
    fs::rename(&tmp, &dest).map_err(|e| io(&dest, e))?;
    if remove {
        fs::remove_dir_all(dir.join(RUNS)).map_err(|e| io(dir, e))?;
    }
    Ok(files.len())
}

/// `--pack DIR` of `swarmpilot study` and `experiment`: [`pack`] with
/// `runs/` removed, and one line saying what it did.
pub fn publish(dir: &Path, progress: crate::progress::Reporter<'_>) -> Result<(), TrainError> {
    let files = pack(dir, true)?;
    progress(crate::progress::Progress::Packed {
        files,
        from: &dir.join(RUNS),
        into: &dir.join(ARCHIVE),
    });
    Ok(())
}

fn unpack_into(archive: &Path, to: &Path) -> Result<(), TrainError> {
    let f = fs::File::open(archive).map_err(|e| io(archive, e))?;
    let mut tar = tar::Archive::new(flate2::read::GzDecoder::new(f));
    for entry in tar.entries().map_err(|e| io(archive, e))? {
        let mut entry = entry.map_err(|e| io(archive, e))?;
        let rel = entry.path().map_err(|e| io(archive, e))?.into_owned();
        // Only plain relative paths under runs/: an archive cannot write
        // outside the folder it is read into.
        let safe = rel.starts_with(RUNS)
            && rel
                .components()
                .all(|c| matches!(c, std::path::Component::Normal(_)));
        if !safe || entry.header().entry_type() != tar::EntryType::Regular {
            return Err(TrainError::Config(format!(
                "{}: unexpected entry {} (only files under {RUNS}/)",
                archive.display(),
                rel.display()
            )));
        }
        let dest = to.join(&rel);
        if let Some(parent) = dest.parent() {
            fs::create_dir_all(parent).map_err(|e| io(parent, e))?;
        }
        let mut bytes = Vec::new();
        entry.read_to_end(&mut bytes).map_err(|e| io(archive, e))?;
        fs::write(&dest, bytes).map_err(|e| io(&dest, e))?;
    }
    Ok(())
}

/// Where a folder's runs are read from: the folder itself, or the archive
/// unpacked into a temporary directory that lives as long as this value.
pub struct Runs {
    root: PathBuf,
    unpacked: Option<tempfile::TempDir>,
}

impl Runs {
    /// The directory holding `runs/` (run directories are `root/runs/…`,
    /// as the plans name them).
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// Whether the runs came from the archive.
    pub fn from_archive(&self) -> bool {
        self.unpacked.is_some()
    }
}

/// The runs of the study or experiment in `dir`: `dir/runs/` if present,
/// else `dir/runs.tar.gz` unpacked; neither: `dir` itself (a collect of a
/// folder whose runs have not started reports them as missing).
pub fn open(dir: &Path) -> Result<Runs, TrainError> {
    let archive = dir.join(ARCHIVE);
    if dir.join(RUNS).is_dir() || !archive.is_file() {
        return Ok(Runs {
            root: dir.to_path_buf(),
            unpacked: None,
        });
    }
    let t = tempfile::tempdir().map_err(|e| io(dir, e))?;
    unpack_into(&archive, t.path())?;
    Ok(Runs {
        root: t.path().to_path_buf(),
        unpacked: Some(t),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn packing_is_reproducible_and_reads_back() {
        let d = tempfile::tempdir().unwrap();
        for (p, body) in [
            ("runs/a/seed0/result.json", "{\"x\": 1}\n"),
            ("runs/a/seed1/result.json", "{\"x\": 2}\n"),
            ("runs/b/seed0/metrics.jsonl", "{}\n{}\n"),
            ("runs/b/seed0/checkpoint.safetensors", "weights"),
            ("runs/b/seed0/curves.png", "picture"),
            ("runs/b/seed0/log.txt", "progress"),
        ] {
            let f = d.path().join(p);
            fs::create_dir_all(f.parent().unwrap()).unwrap();
            fs::write(f, body).unwrap();
        }
        assert_eq!(
            pack(d.path(), false).unwrap(),
            3,
            "checkpoints, curves and logs stay out"
        );
        let first = fs::read(d.path().join(ARCHIVE)).unwrap();
        pack(d.path(), false).unwrap();
        assert_eq!(
            fs::read(d.path().join(ARCHIVE)).unwrap(),
            first,
            "same bytes"
        );
        pack(d.path(), true).unwrap();
        assert!(!d.path().join(RUNS).exists());
        let runs = open(d.path()).unwrap();
        assert!(runs.from_archive());
        let r = fs::read_to_string(runs.root().join("runs/a/seed1/result.json")).unwrap();
        assert_eq!(r, "{\"x\": 2}\n");
        assert!(!runs
            .root()
            .join("runs/b/seed0/checkpoint.safetensors")
            .exists());
    }

    #[test]
    fn an_archive_cannot_write_outside_its_folder() {
        let d = tempfile::tempdir().unwrap();
        let f = fs::File::create(d.path().join(ARCHIVE)).unwrap();
        let mut tar = tar::Builder::new(flate2::write::GzEncoder::new(
            f,
            flate2::Compression::fast(),
        ));
        let mut h = tar::Header::new_gnu();
        h.set_size(1);
        h.set_entry_type(tar::EntryType::Regular);
        // `append_data` refuses `..`; write the name into the header as a
        // hostile archive would.
        h.as_gnu_mut().unwrap().name[..13].copy_from_slice(b"runs/../../x\0");
        h.set_cksum();
        tar.append(&h, &b"x"[..]).unwrap();
        tar.into_inner().unwrap().finish().unwrap();
        let err = open(d.path()).err().expect("refused").to_string();
        assert!(err.contains("unexpected entry"), "{err}");
    }
}
