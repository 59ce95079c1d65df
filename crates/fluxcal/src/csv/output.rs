//! Outputs written atomically and exclusively, and the checks that no output
//! is an input or another output.
//!
//! A regular-file output is written to a temporary file created exclusively
//! (`O_EXCL`, never through a symlink) under a random name in the
//! destination's folder, and renamed over the destination only when complete;
//! the replaced file's permission bits are kept, and a symlinked destination
//! is written through to the file it points to. Anything that is not a
//! regular file (a device such as `/dev/null` or `/dev/full`, a FIFO,
//! `/dev/stdout`, a terminal) is written directly, so that it stays what it is
//! and a write error (`No space left on device`) is reported. Several outputs
//! of one run are staged in an [`OutputSet`] and renamed together at its end,
//! so that a failure leaves every existing output as it was.

use super::input::*;
use crate::error::{Error, Result};
use std::fs::{File, OpenOptions};
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// Temporary files not yet renamed into place, removed by
/// [`remove_temporary_files`] when the process is interrupted (a signal does
/// not run destructors).
static PENDING: Mutex<Vec<PathBuf>> = Mutex::new(Vec::new());

fn pending() -> std::sync::MutexGuard<'static, Vec<PathBuf>> {
    // A panic while holding the lock leaves a valid Vec; keep using it.
    PENDING.lock().unwrap_or_else(|e| e.into_inner())
}

fn forget_pending(path: &Path) {
    let mut p = pending();
    if let Some(i) = p.iter().position(|q| q == path) {
        p.swap_remove(i);
    }
}

/// Removes every temporary output file of this process that has not been
/// renamed into place. For a program's signal handling (SIGINT, SIGTERM):
/// call it from a normal thread (it takes a lock), then exit.
pub fn remove_temporary_files() {
    for path in pending().drain(..) {
        let _ = std::fs::remove_file(path);
    }
}

/// Which file a path stands for: its device and inode (after following
/// symlinks), or, for a path that does not exist yet, its folder's identity
/// and its name, so that `a.csv`, `./a.csv` and `sub/../a.csv` are one file.
#[derive(Debug, Clone, PartialEq, Eq)]
enum Identity {
    /// An existing file.
    File {
        dev: u64,
        ino: u64,
        char_device: bool,
    },
    /// A file to be created in an existing folder.
    New {
        dir: Box<Identity>,
        name: std::ffi::OsString,
    },
    /// Neither the file nor its folder exists (or the platform has no
    /// inodes): the path as written, canonicalised where possible.
    Path(PathBuf),
}

#[cfg(unix)]
fn identity_of_meta(meta: &std::fs::Metadata) -> Identity {
    use std::os::unix::fs::{FileTypeExt, MetadataExt};
    Identity::File {
        dev: meta.dev(),
        ino: meta.ino(),
        char_device: meta.file_type().is_char_device(),
    }
}

#[cfg(not(unix))]
fn identity_of_meta(_meta: &std::fs::Metadata) -> Identity {
    Identity::Path(PathBuf::new())
}

/// The identity of a path (`-` is not handled here).
fn identity_of_path(path: &Path) -> Identity {
    #[cfg(unix)]
    if let Ok(meta) = std::fs::metadata(path) {
        return identity_of_meta(&meta);
    }
    #[cfg(not(unix))]
    if let Ok(p) = std::fs::canonicalize(path) {
        return Identity::Path(p);
    }
    if let Some(name) = path.file_name() {
        let dir = path
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        if std::fs::metadata(dir).is_ok() {
            return Identity::New {
                dir: Box::new(identity_of_path(dir)),
                name: name.to_os_string(),
            };
        }
    }
    Identity::Path(path.to_path_buf())
}

/// The identity of standard input (`out == false`) or output, when it can
/// be known: the file the shell redirected it from or to.
#[cfg(unix)]
fn identity_of_stdio(out: bool) -> Option<Identity> {
    use std::os::fd::AsFd;
    let fd = if out {
        io::stdout().as_fd().try_clone_to_owned().ok()?
    } else {
        io::stdin().as_fd().try_clone_to_owned().ok()?
    };
    File::from(fd).metadata().ok().map(|m| identity_of_meta(&m))
}

#[cfg(not(unix))]
fn identity_of_stdio(_out: bool) -> Option<Identity> {
    None
}

impl Identity {
    /// Whether two identities are one file that reading one and writing
    /// the other would destroy. A terminal or another character device
    /// (`/dev/null`) is read and written independently, so it never clashes.
    fn clashes(&self, other: &Identity) -> bool {
        match (self, other) {
            (
                Identity::File {
                    char_device: true, ..
                },
                _,
            )
            | (
                _,
                Identity::File {
                    char_device: true, ..
                },
            ) => false,
            _ => self == other,
        }
    }
}

/// Refuses an output path that is one of the inputs (same file, or same path
/// if it does not exist yet). See [`ensure_distinct_all`].
pub fn ensure_distinct(output: &Path, inputs: &[&Path]) -> Result<()> {
    ensure_distinct_all(&[output], inputs)
}

/// Refuses a set of outputs and inputs that would lose data: an output that
/// is an input, or two outputs that are one file, under any spelling
/// (`./x.csv`, `sub/../x.csv`, an absolute path, a symlink, a hard link), and
/// `-` for an input when standard input is redirected from an output file, or
/// for an output when standard output is redirected to an input file (the
/// files are compared by device and inode). Standard input or standard output
/// named twice is refused too: one stream cannot be read or written as two.
pub fn ensure_distinct_all(outputs: &[&Path], inputs: &[&Path]) -> Result<()> {
    let named = |path: &Path, out: bool| -> (String, Option<Identity>) {
        if path.as_os_str() == STDIO {
            let name = if out {
                "standard output"
            } else {
                "standard input"
            };
            (name.to_string(), identity_of_stdio(out))
        } else {
            (path.display().to_string(), Some(identity_of_path(path)))
        }
    };
    for (output, list) in [(false, inputs), (true, outputs)] {
        if list.iter().filter(|p| p.as_os_str() == STDIO).count() > 1 {
            return Err(Error::StdioTwice { output });
        }
    }
    let ins: Vec<_> = inputs.iter().map(|p| named(p, false)).collect();
    let outs: Vec<_> = outputs.iter().map(|p| named(p, true)).collect();
    for (i, (oname, oid)) in outs.iter().enumerate() {
        let Some(oid) = oid else { continue };
        for (iname, iid) in &ins {
            if iid.as_ref().is_some_and(|iid| oid.clashes(iid)) {
                return Err(Error::OutputIsInput {
                    output: oname.clone(),
                    input: iname.clone(),
                });
            }
        }
        for (pname, pid) in &outs[..i] {
            if pid.as_ref().is_some_and(|pid| oid.clashes(pid)) {
                return Err(Error::OutputsCollide {
                    first: pname.clone(),
                    second: oname.clone(),
                });
            }
        }
    }
    Ok(())
}

/// Whether `path`, or a symlink on the way from it, names an open file
/// descriptor (`/dev/stdout`, `/dev/fd/N`, `/proc/self/fd/N`).
fn through_fd(path: &Path) -> bool {
    let is_fd = |p: &Path| p.starts_with("/proc") || p.starts_with("/dev/fd");
    let mut p = path.to_path_buf();
    // A bounded walk: a loop of links ends it.
    for _ in 0..40 {
        if is_fd(&p) {
            return true;
        }
        match std::fs::read_link(&p) {
            Ok(next) if next.is_absolute() => p = next,
            Ok(next) => p = p.parent().unwrap_or(Path::new(".")).join(next),
            Err(_) => return false,
        }
    }
    false
}

/// Where an output's bytes go.
enum Sink {
    /// A temporary file renamed over `dest` at commit; `mode` the permission
    /// bits of the file it replaces, kept.
    Temp {
        temp: tempfile::TempPath,
        dest: PathBuf,
        mode: Option<std::fs::Permissions>,
    },
    /// Written in place: standard output, a device, a FIFO.
    Direct,
}

/// A file written atomically: to a temporary file created exclusively under
/// a random name in the destination's folder, renamed into place by
/// [`AtomicFile::commit`]. Dropped without commit, the temporary file is
/// removed and the destination is untouched. For `-` it writes to standard
/// output, and to a device or FIFO it writes directly (see the module docs).
pub struct AtomicFile {
    target: PathBuf,
    sink: Sink,
    writer: Option<BufWriter<Box<dyn Write + Send>>>,
}

fn io_error(path: &Path, error: io::Error) -> Error {
    Error::Io {
        path: path.into(),
        error,
    }
}

fn invalid(path: &Path, message: &str) -> Error {
    io_error(path, io::Error::new(io::ErrorKind::InvalidInput, message))
}

impl AtomicFile {
    /// Starts writing `path` (or standard output for `-`).
    pub fn create(path: &Path) -> Result<AtomicFile> {
        let buffered = |out: Box<dyn Write + Send>, sink| AtomicFile {
            target: path.into(),
            sink,
            writer: Some(BufWriter::with_capacity(1 << 16, out)),
        };
        // Standard output by name is standard output itself, so that the
        // shell's redirection (`>>` appends) holds.
        let stdout_names = ["/dev/stdout", "/dev/fd/1", "/proc/self/fd/1"];
        if path.as_os_str() == STDIO || stdout_names.iter().any(|n| path == Path::new(n)) {
            // Unlocked (so the file can be written from rayon's threads):
            // the buffer takes the lock once per 64 KiB.
            return Ok(buffered(Box::new(io::stdout()), Sink::Direct));
        }
        if path.file_name().is_none() {
            return Err(invalid(path, "not a file name"));
        }
        let link = std::fs::symlink_metadata(path).ok();
        let meta = match std::fs::metadata(path) {
            Ok(m) => Some(m),
            Err(e) if e.kind() == io::ErrorKind::NotFound => {
                if link.is_some() {
                    return Err(invalid(
                        path,
                        "is a symbolic link to a file that does not exist; refusing to create a file through it",
                    ));
                }
                None
            }
            Err(e) => return Err(io_error(path, e)),
        };
        let dest = match &meta {
            Some(m) if m.is_dir() => return Err(invalid(path, "is a directory, not a file")),
            Some(m) if !m.is_file() => {
                // A device, FIFO or socket: written in place, never replaced.
                let file = OpenOptions::new()
                    .write(true)
                    .open(path)
                    .map_err(|e| io_error(path, e))?;
                return Ok(buffered(Box::new(file), Sink::Direct));
            }
            // An open file descriptor (`/dev/stdout` redirected to a file,
            // `/dev/fd/3`): write the open file, as the shell arranged it
            // (appending with `>>`), instead of replacing it.
            Some(_) if through_fd(path) => {
                let file = OpenOptions::new()
                    .write(true)
                    .open(path)
                    .map_err(|e| io_error(path, e))?;
                return Ok(buffered(Box::new(file), Sink::Direct));
            }
            // A symlink to a regular file: replace the file it points to,
            // keeping the link.
            Some(_) if link.as_ref().is_some_and(|l| l.file_type().is_symlink()) => {
                std::fs::canonicalize(path).map_err(|e| io_error(path, e))?
            }
            _ => path.to_path_buf(),
        };
        let dir = dest
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        let mode = meta.as_ref().map(|m| m.permissions());
        let mut builder = tempfile::Builder::new();
        // A short name, whatever the destination's length (a 255-byte name
        // stays valid), and a new file's mode as `File::create` makes it.
        builder.prefix(".fluxcal-").suffix(".tmp");
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            builder.permissions(std::fs::Permissions::from_mode(0o666));
        }
        let temp = builder.tempfile_in(dir).map_err(|e| {
            // tempfile names its random file; say which folder failed.
            let text = e.to_string();
            let why = text.split(" at path ").next().unwrap_or(&text);
            io_error(
                path,
                io::Error::new(
                    e.kind(),
                    format!(
                        "cannot create a file in the folder {}: {why}",
                        dir.display()
                    ),
                ),
            )
        })?;
        let (file, temp) = temp.into_parts();
        pending().push(temp.to_path_buf());
        Ok(buffered(Box::new(file), Sink::Temp { temp, dest, mode }))
    }

    /// The destination path.
    pub fn path(&self) -> &Path {
        &self.target
    }

    /// Writes out the buffer and closes the file, reporting a write error
    /// (a full disk or device) before anything is renamed.
    fn finish(&mut self) -> Result<()> {
        if let Some(writer) = self.writer.take() {
            let mut inner = writer
                .into_inner()
                .map_err(|e| io_error(&self.target, e.into_error()))?;
            inner.flush().map_err(|e| io_error(&self.target, e))?;
        }
        Ok(())
    }

    /// Renames the finished temporary file into place.
    fn persist(mut self) -> Result<()> {
        let sink = std::mem::replace(&mut self.sink, Sink::Direct);
        if let Sink::Temp { temp, dest, mode } = sink {
            let tpath = temp.to_path_buf();
            if let Some(mode) = mode {
                std::fs::set_permissions(&tpath, mode).map_err(|e| io_error(&self.target, e))?;
            }
            let result = temp.persist(&dest);
            forget_pending(&tpath);
            result.map_err(|e| io_error(&self.target, e.error))?;
        }
        Ok(())
    }

    /// Flushes and renames the temporary file into place.
    pub fn commit(mut self) -> Result<()> {
        self.finish()?;
        self.persist()
    }
}

impl Write for AtomicFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        match self.writer.as_mut() {
            Some(w) => w.write(buf),
            None => Err(io::Error::other("the output is already finished")),
        }
    }
    fn write_all(&mut self, buf: &[u8]) -> io::Result<()> {
        match self.writer.as_mut() {
            Some(w) => w.write_all(buf),
            None => Err(io::Error::other("the output is already finished")),
        }
    }
    fn flush(&mut self) -> io::Result<()> {
        match self.writer.as_mut() {
            Some(w) => w.flush(),
            None => Ok(()),
        }
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        // Dropping the TempPath removes the file; unlist it first.
        self.writer.take();
        if let Sink::Temp { temp, .. } = &self.sink {
            forget_pending(temp);
        }
    }
}

/// The outputs of one run, committed together or not at all: each is written
/// completely (to its temporary file, or directly for a device) before any is
/// renamed into place, and dropping the set without [`OutputSet::commit`]
/// removes every temporary file. Paths are checked against each other and
/// against the inputs when the set is made ([`ensure_distinct_all`]).
pub struct OutputSet {
    files: Vec<AtomicFile>,
}

impl OutputSet {
    /// A set for `outputs`, refused when two of them, or one of them and an
    /// input, are the same file.
    pub fn new(outputs: &[&Path], inputs: &[&Path]) -> Result<OutputSet> {
        ensure_distinct_all(outputs, inputs)?;
        Ok(OutputSet { files: Vec::new() })
    }

    /// Stages `contents` for `path`.
    pub fn write(&mut self, path: &Path, contents: &[u8]) -> Result<()> {
        let mut f = AtomicFile::create(path)?;
        f.write_all(contents).map_err(|e| io_error(path, e))?;
        self.add(f)
    }

    /// Stages a file written through [`AtomicFile`]: it is finished (its
    /// buffer written) now and renamed at [`OutputSet::commit`].
    pub fn add(&mut self, mut file: AtomicFile) -> Result<()> {
        file.finish()?;
        self.files.push(file);
        Ok(())
    }

    /// Renames every staged file into place.
    pub fn commit(self) -> Result<()> {
        for f in self.files {
            f.persist()?;
        }
        Ok(())
    }
}

/// Writes `contents` to `path` atomically.
pub fn write_atomic(path: &Path, contents: &[u8]) -> Result<()> {
    let mut f = AtomicFile::create(path)?;
    f.write_all(contents).map_err(|e| io_error(path, e))?;
    f.commit()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A fresh folder, removed with everything in it when the value is
    /// dropped (also when the test fails).
    fn dir(name: &str) -> tempfile::TempDir {
        tempfile::Builder::new()
            .prefix(&format!("fluxcal-out-{name}-"))
            .tempdir()
            .unwrap()
    }

    fn only_file(d: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn a_dropped_set_leaves_existing_outputs_and_no_temporaries() {
        let tmp = dir("set");
        let d = tmp.path();
        let a = d.join("a.csv");
        std::fs::write(&a, "old").unwrap();
        {
            let mut set = OutputSet::new(&[&a, &d.join("nodir/t.json")], &[]).unwrap();
            set.write(&a, b"new").unwrap();
            assert!(set.write(&d.join("nodir/t.json"), b"x").is_err());
        }
        assert_eq!(std::fs::read_to_string(&a).unwrap(), "old");
        assert_eq!(only_file(d), ["a.csv"]);
        let mut set = OutputSet::new(&[&a, &d.join("b")], &[]).unwrap();
        set.write(&a, b"new").unwrap();
        set.write(&d.join("b"), b"b").unwrap();
        set.commit().unwrap();
        assert_eq!(std::fs::read_to_string(&a).unwrap(), "new");
        assert_eq!(only_file(d), ["a.csv", "b"]);
        assert!(pending().iter().all(|p| !p.starts_with(d)));
    }

    #[test]
    fn same_file_under_other_spellings_is_refused() {
        let tmp = dir("same");
        let d = tmp.path();
        let a = d.join("a.csv");
        let dot = d.join(".").join("a.csv");
        assert!(
            ensure_distinct_all(&[&a, &dot], &[]).is_err(),
            "new file twice"
        );
        std::fs::write(&a, "x").unwrap();
        std::fs::hard_link(&a, d.join("h.csv")).unwrap();
        assert!(
            ensure_distinct(&d.join("h.csv"), &[&a]).is_err(),
            "hard link"
        );
        assert!(ensure_distinct(&d.join("b.csv"), &[&a]).is_ok());
        assert!(ensure_distinct_all(&[Path::new("-"), Path::new("-")], &[]).is_err());
        assert!(ensure_distinct_all(&[], &[Path::new("-"), Path::new("-")]).is_err());
        // A character device is read and written independently.
        let null = Path::new("/dev/null");
        assert!(ensure_distinct(null, &[null]).is_ok());
    }

    #[cfg(unix)]
    #[test]
    fn mode_and_symlinks_are_kept() {
        use std::os::unix::fs::PermissionsExt;
        let tmp = dir("mode");
        let d = tmp.path();
        let a = d.join("a.csv");
        std::fs::write(&a, "old").unwrap();
        std::fs::set_permissions(&a, std::fs::Permissions::from_mode(0o600)).unwrap();
        std::os::unix::fs::symlink("a.csv", d.join("link.csv")).unwrap();
        write_atomic(&d.join("link.csv"), b"new").unwrap();
        assert!(std::fs::symlink_metadata(d.join("link.csv"))
            .unwrap()
            .file_type()
            .is_symlink());
        assert_eq!(std::fs::read_to_string(&a).unwrap(), "new");
        let mode = std::fs::metadata(&a).unwrap().permissions().mode() & 0o7777;
        assert_eq!(mode, 0o600);
        std::os::unix::fs::symlink("missing", d.join("dangling")).unwrap();
        assert!(write_atomic(&d.join("dangling"), b"x").is_err());
        assert!(!d.join("missing").exists());
    }

    #[cfg(unix)]
    #[test]
    fn devices_are_written_directly() {
        write_atomic(Path::new("/dev/null"), b"x").unwrap();
        let meta = std::fs::metadata("/dev/null").unwrap();
        assert!(!meta.is_file());
        let err = write_atomic(Path::new("/dev/full"), &[0; 1 << 17]).unwrap_err();
        assert!(err.to_string().contains("No space left"), "{err}");
    }

    #[test]
    fn a_long_name_is_accepted() {
        let tmp = dir("long");
        let d = tmp.path();
        let name = "n".repeat(255);
        write_atomic(&d.join(&name), b"x").unwrap();
        assert_eq!(only_file(d), [name]);
    }
}
