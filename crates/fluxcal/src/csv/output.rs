//! Outputs written atomically: a temporary file in the destination's folder,
//! renamed into place on success, and the check that no output is an input.

use super::input::*;
use crate::error::{Error, Result};
use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};

/// Refuses an output path that is one of the inputs (same file, or same path
/// if it does not exist yet).
pub fn ensure_distinct(output: &Path, inputs: &[&Path]) -> Result<()> {
    if output.as_os_str() == STDIO {
        return Ok(());
    }
    let out = std::fs::canonicalize(output).ok();
    for input in inputs {
        if input.as_os_str() == STDIO {
            continue;
        }
        let same = match (&out, std::fs::canonicalize(input).ok()) {
            (Some(a), Some(b)) => *a == b,
            _ => output == *input,
        };
        if same {
            return Err(Error::OutputIsInput {
                output: output.to_path_buf(),
            });
        }
    }
    Ok(())
}

/// A file written atomically: to a temporary file in the destination's folder,
/// renamed into place by [`AtomicFile::commit`]. Dropped without commit, the
/// temporary file is removed and the destination is untouched. For `-` it
/// writes to standard output.
pub struct AtomicFile {
    target: PathBuf,
    temp: Option<PathBuf>,
    writer: Option<BufWriter<Box<dyn Write + Send>>>,
}

impl AtomicFile {
    /// Starts writing `path` (or standard output for `-`).
    pub fn create(path: &Path) -> Result<AtomicFile> {
        if path.as_os_str() == STDIO {
            // Unlocked (so the file can be written from rayon's threads):
            // the buffer takes the lock once per 64 KiB.
            let out: Box<dyn Write + Send> = Box::new(io::stdout());
            return Ok(AtomicFile {
                target: path.into(),
                temp: None,
                writer: Some(BufWriter::with_capacity(1 << 16, out)),
            });
        }
        let name = path.file_name().ok_or_else(|| Error::Io {
            path: path.into(),
            error: io::Error::new(io::ErrorKind::InvalidInput, "not a file name"),
        })?;
        let dir = path
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        let temp = dir.join(format!(
            ".{}.{}.tmp",
            name.to_string_lossy(),
            std::process::id()
        ));
        let file = File::create(&temp).map_err(|source| Error::Io {
            path: path.into(),
            error: source,
        })?;
        let out: Box<dyn Write + Send> = Box::new(file);
        Ok(AtomicFile {
            target: path.into(),
            temp: Some(temp),
            writer: Some(BufWriter::with_capacity(1 << 16, out)),
        })
    }

    /// The destination path.
    pub fn path(&self) -> &Path {
        &self.target
    }

    /// Flushes and renames the temporary file into place.
    pub fn commit(mut self) -> Result<()> {
        let io_err = |source| Error::Io {
            path: self.target.clone(),
            error: source,
        };
        let writer = self.writer.take().expect("writer present until commit");
        let inner = writer.into_inner().map_err(|e| io_err(e.into_error()))?;
        drop(inner);
        if let Some(temp) = self.temp.take() {
            std::fs::rename(&temp, &self.target).map_err(|e| {
                let _ = std::fs::remove_file(&temp);
                io_err(e)
            })?;
        }
        Ok(())
    }
}

impl Write for AtomicFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.writer
            .as_mut()
            .expect("writer present until commit")
            .write(buf)
    }
    fn flush(&mut self) -> io::Result<()> {
        self.writer
            .as_mut()
            .expect("writer present until commit")
            .flush()
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        if let Some(temp) = self.temp.take() {
            self.writer.take();
            let _ = std::fs::remove_file(temp);
        }
    }
}

/// Writes `contents` to `path` atomically.
pub fn write_atomic(path: &Path, contents: &[u8]) -> Result<()> {
    let mut f = AtomicFile::create(path)?;
    f.write_all(contents).map_err(|source| Error::Io {
        path: path.into(),
        error: source,
    })?;
    f.commit()
}
