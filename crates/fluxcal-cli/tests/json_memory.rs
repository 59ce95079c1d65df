//! Refusing a hostile calibration file takes memory bounded by a small
//! multiple of its size (issue 15, class 14), measured on each child
//! process alone. Its own test binary: a child's peak resident size counts
//! the pages of the process it was started from, which in the binary of
//! the other tests holds their data.

mod common;
use common::{bin, fresh_dir};
use std::io::Write;
use std::path::Path;

/// The exit status, peak resident size (bytes) and standard error of
/// `child`, waited for.
fn peak_rss_of(child: std::process::Child) -> (std::process::ExitStatus, u64, Vec<u8>) {
    // The child's own peak (wait4), not that of every child of this test
    // binary: other tests run their own children beside this one.
    use std::io::Read;
    use std::os::unix::process::ExitStatusExt;
    let mut child = child;
    let mut stderr = Vec::new();
    if let Some(mut e) = child.stderr.take() {
        e.read_to_end(&mut stderr).unwrap();
    }
    let pid = child.id() as libc::pid_t;
    let mut status = 0;
    // SAFETY: wait4 fills the zeroed struct and the status it is given.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    assert_eq!(unsafe { libc::wait4(pid, &mut status, 0, &mut u) }, pid);
    (
        std::process::ExitStatus::from_raw(status),
        u.ru_maxrss as u64 * 1024,
        stderr,
    )
}

#[test]
fn hostile_calibration_files_are_refused_in_bounded_memory() {
    let d = fresh_dir(Path::new("trust").join("json_memory"));
    let ok = bin()
        .args(["simulate", "--strategy", "random", "-n", "200", "-o"])
        .arg(d.join("rnd.csv"))
        .output()
        .unwrap();
    assert!(ok.status.success());
    // Just under the 16 MiB cap: the shapes a JSON value tree or a typed
    // parse pays most for, per byte.
    let n = (16 << 20) - 256;
    let head = r#"{"format":"fluxcal-calibration","version":1,"#;
    // Each file is streamed to disk in small writes: this process never
    // holds its text. A child is spawned sharing this process's memory
    // until it execs (vfork), and its peak resident size counts that.
    type Unit = Box<dyn Fn(&mut dyn Write, usize) -> std::io::Result<()>>;
    let unit = |s: &'static str| -> Unit { Box::new(move |w, _| w.write_all(s.as_bytes())) };
    // (name, text before, repeated unit, repetitions, text after)
    let cases: Vec<(&str, String, Unit, usize, &str)> = vec![
        ("zeros", format!("{head}\"x\":["), unit("0,"), n / 2, "0]}"),
        (
            "empty_arrays",
            format!("{head}\"x\":["),
            unit("[],"),
            n / 3,
            "[]]}",
        ),
        (
            "correlation",
            format!("{head}\"uncertainty\":{{\"correlation\":[["),
            unit("0,"),
            n / 2,
            "0]]}}",
        ),
        (
            "correlation_rows",
            format!("{head}\"uncertainty\":{{\"correlation\":["),
            unit("[],"),
            n / 3,
            "[]]}}",
        ),
        (
            "rows_at_the_cap",
            format!("{head}\"uncertainty\":{{\"correlation\":["),
            unit("[],"),
            1_999_000,
            "[]]}}",
        ),
        ("nesting", format!("{head}\"x\":"), unit("["), n, ""),
        ("digits", format!("{head}\"x\":1"), unit("0"), n, "}"),
        (
            "keys",
            head.to_string(),
            Box::new(|w, i| write!(w, "\"k{i}\":0,")),
            n / 14,
            "\"z\":0}",
        ),
    ];
    let mut peak = 0;
    for (name, before, repeated, count, after) in cases {
        let path = d.join(format!("{name}.json"));
        let mut w = std::io::BufWriter::new(std::fs::File::create(&path).unwrap());
        w.write_all(before.as_bytes()).unwrap();
        for i in 0..count {
            repeated(&mut w, i).unwrap();
        }
        w.write_all(after.as_bytes()).unwrap();
        w.flush().unwrap();
        drop(w);
        let len = std::fs::metadata(&path).unwrap().len();
        assert!(len < 16 << 20, "{name}: {len}");
        let child = bin()
            .arg("eval")
            .arg(&path)
            .arg(d.join("rnd.csv"))
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let (status, now, stderr) = peak_rss_of(child);
        let err = String::from_utf8_lossy(&stderr);
        assert_eq!(status.code(), Some(1), "{name}: {err}");
        assert!(err.contains(&format!("{name}.json")), "{name}: {err}");
        assert!(!err.contains("panicked"), "{name}: {err}");
        assert!(err.len() < 1000, "{name}: a message of {} bytes", err.len());
        eprintln!("{name}: peak RSS {} MiB", now >> 20);
        peak = peak.max(now);
        std::fs::remove_file(&path).unwrap();
    }
    // A JSON value tree of the zeros took 280 MB, of the correlation 350 MB.
    assert!(
        peak < 5 * (16 << 20),
        "peak RSS {} MiB for 16 MiB files",
        peak >> 20
    );
}
