//! Refusing a hostile calibration file takes memory bounded by a small
//! multiple of its size (issue 15, class 14). Its own test binary, so the
//! peak resident size of the children it waits for is only theirs.

mod common;
use common::{bin, fresh_dir};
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
    // Built one at a time and dropped before the child starts: a child
    // forked from this process counts this process's memory until it execs.
    type Text = Box<dyn Fn() -> String>;
    let cases: Vec<(&str, Text)> = vec![
        (
            "zeros",
            Box::new(move || format!("{head}\"x\":[{}0]}}", "0,".repeat(n / 2))),
        ),
        (
            "empty_arrays",
            Box::new(move || format!("{head}\"x\":[{}[]]}}", "[],".repeat(n / 3))),
        ),
        (
            "correlation",
            Box::new(move || {
                format!(
                    "{head}\"uncertainty\":{{\"correlation\":[[{}0]]}}}}",
                    "0,".repeat(n / 2)
                )
            }),
        ),
        (
            "correlation_rows",
            Box::new(move || {
                format!(
                    "{head}\"uncertainty\":{{\"correlation\":[{}[]]}}}}",
                    "[],".repeat(n / 3)
                )
            }),
        ),
        (
            "rows_at_the_cap",
            Box::new(move || {
                format!(
                    "{head}\"uncertainty\":{{\"correlation\":[{}[]]}}}}",
                    "[],".repeat(1_999_000)
                )
            }),
        ),
        (
            "nesting",
            Box::new(move || format!("{head}\"x\":{}", "[".repeat(n))),
        ),
        (
            "digits",
            Box::new(move || format!("{head}\"x\":1{}}}", "0".repeat(n))),
        ),
        (
            "keys",
            Box::new(move || {
                format!(
                    "{head}{}\"z\":0}}",
                    (0..n / 14)
                        .map(|i| format!("\"k{i}\":0,"))
                        .collect::<String>()
                )
            }),
        ),
    ];
    let mut peak = 0;
    for (name, text) in cases {
        let text = text();
        assert!(text.len() < 16 << 20, "{name}: {}", text.len());
        let path = d.join(format!("{name}.json"));
        std::fs::write(&path, &text).unwrap();
        drop(text);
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
