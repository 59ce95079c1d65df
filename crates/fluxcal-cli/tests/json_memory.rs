//! Refusing a hostile calibration file takes memory bounded by a small
//! multiple of its size (issue 15, class 14). Its own test binary, so the
//! peak resident size of the children it waits for is only theirs.

use crate::common;
use common::{bin, fresh_dir};
use std::io::Write;
use std::path::Path;

/// Peak resident size of any waited-for child so far, bytes.
fn children_peak_rss() -> u64 {
    // SAFETY: getrusage fills the zeroed struct it is given.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    assert_eq!(unsafe { libc::getrusage(libc::RUSAGE_CHILDREN, &mut u) }, 0);
    u.ru_maxrss as u64 * 1024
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
        let out = bin()
            .arg("eval")
            .arg(&path)
            .arg(d.join("rnd.csv"))
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{name}: {err}");
        assert!(err.contains(&format!("{name}.json")), "{name}: {err}");
        assert!(!err.contains("panicked"), "{name}: {err}");
        assert!(err.len() < 1000, "{name}: a message of {} bytes", err.len());
        let now = children_peak_rss();
        eprintln!("{name}: peak RSS of the children so far {} MiB", now >> 20);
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
