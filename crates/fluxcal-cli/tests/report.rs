//! `fluxcal report`: the plots and the self-contained HTML page, through the
//! built binary. `report_renders_in_chromium` (ignored by default) loads the
//! page in headless Chromium: `cargo test --release --test report -- --ignored`.

mod common;
use common::{bin, fresh_dir, json, nonlinear_sensor, ok, rotation, write_csv};

use std::path::PathBuf;
use std::process::Command;

/// A nonlinear sensor, 400 random orientations, 5 nT noise and three bad
/// reference values; fitted with auto + Huber + rejection, then reported.
fn make_report(name: &str) -> PathBuf {
    let d0 = fresh_dir(name);
    let mut d = rotation(&nonlinear_sensor(), 400, 5.0, 31);
    for i in [10, 20, 30] {
        d.f[i] += 400.0;
    }
    let csv = d0.join("rotation.csv");
    write_csv(&csv, &d);
    let cal = d0.join("cal.json");
    ok(bin()
        .arg("fit")
        .arg(&csv)
        .args([
            "-m",
            "auto",
            "--robust",
            "huber",
            "--reject-sigma",
            "5",
            "-o",
        ])
        .arg(&cal));
    let out = d0.join("report");
    let o = ok(bin()
        .arg("report")
        .arg(&cal)
        .arg(&csv)
        .arg("--out")
        .arg(&out)
        .arg("--json"));
    let v = json(&o);
    assert_eq!(v["written"].as_array().unwrap().len(), 5);
    assert!(v["rms_after"].as_f64().unwrap() < v["rms_before"].as_f64().unwrap() / 10.0);
    out
}

#[test]
fn report_writes_plots_and_a_self_contained_page() {
    let out = make_report("report_files");
    for f in [
        "error_per_sample.svg",
        "residual_histogram.svg",
        "residual_vs_axis.svg",
        "directions.svg",
    ] {
        let svg = std::fs::read_to_string(out.join(f)).unwrap();
        assert!(svg.starts_with("<svg"), "{f}");
        assert!(svg.trim_end().ends_with("</svg>"), "{f}");
        let mark = match f {
            "residual_histogram.svg" => "<rect",
            // Lines without markers above 120 measurements (plot.rs).
            "error_per_sample.svg" => "<polyline",
            _ => "<circle",
        };
        assert!(svg.matches(mark).count() > 5, "{f} has no data drawn");
    }
    let html = std::fs::read_to_string(out.join("index.html")).unwrap();
    assert!(html.starts_with("<!DOCTYPE html>"));
    assert_eq!(html.matches("<svg").count(), 4);
    assert_eq!(html.matches("</svg>").count(), 4);
    // Self-contained: nothing loaded from elsewhere, no script.
    for bad in ["<script", "src=", "<link", "url(", "http://", "https://"] {
        let n = html.matches(bad).count();
        // The SVG namespace is an identifier, not a load.
        let ns = html.matches("xmlns=\"http://www.w3.org/2000/svg\"").count();
        let n = if bad == "http://" { n - ns } else { n };
        assert_eq!(n, 0, "the page contains {bad}");
    }
    for want in [
        "Summary",
        "cross-validated RMS",
        "Orientation coverage",
        "equal-area cells hit",
        "Parameters (paper Table I layout)",
        "Correlations of the parameters",
        "Model choice (auto)",
        "poly3 ←",
        "Robust fit (huber+reject)",
        "rejected",
        "Scalar error per measurement",
        "Residual histogram",
        "Residual against each axis",
        "directions on the sphere",
    ] {
        assert!(html.contains(want), "page lacks '{want}'");
    }
    // The three bad samples are listed by line (index + 2).
    for line in [12, 22, 32] {
        assert!(html.contains(&format!("<td>{line}</td>")), "line {line}");
    }
}

#[test]
fn report_on_a_bad_calibration_file_fails_cleanly() {
    let d0 = fresh_dir("report_bad");
    let cal = d0.join("cal.json");
    std::fs::write(&cal, "{\"format\": \"other\"}").unwrap();
    let csv = d0.join("d.csv");
    std::fs::write(&csv, "x,y,z,f\n1,2,3,4\n").unwrap();
    let out = bin()
        .arg("report")
        .arg(&cal)
        .arg(&csv)
        .arg("--out")
        .arg(d0.join("r"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("not a valid fluxcal calibration file"));
}

/// Loads the page in headless Chromium (Debian's `chromium`; path in
/// `$CHROMIUM`, default `/usr/bin/chromium`): the DOM has the four inline
/// SVG plots, the console reports no error, and a screenshot is written to
/// `target/tmp/report_chromium/screenshot.png`.
#[test]
#[ignore = "needs chromium: apt-get install -y chromium"]
fn report_renders_in_chromium() {
    let out = make_report("report_chromium");
    let page = out.join("index.html");
    let chromium = std::env::var("CHROMIUM").unwrap_or_else(|_| "/usr/bin/chromium".into());
    let profile = out.join("profile");
    let common = [
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--enable-logging=stderr",
        "--v=0",
    ];
    let url = format!("file://{}", page.canonicalize().unwrap().display());
    let dom = Command::new(&chromium)
        .args(common)
        .arg(format!("--user-data-dir={}", profile.display()))
        .arg("--dump-dom")
        .arg(&url)
        .output()
        .expect("run chromium");
    assert!(
        dom.status.success(),
        "{}",
        String::from_utf8_lossy(&dom.stderr)
    );
    let text = String::from_utf8_lossy(&dom.stdout);
    assert_eq!(
        text.matches("<svg").count(),
        4,
        "DOM: {}",
        &text[..text.len().min(500)]
    );
    let log = String::from_utf8_lossy(&dom.stderr);
    for line in log.lines() {
        assert!(
            !(line.contains("CONSOLE") || line.contains("Uncaught")),
            "console message: {line}"
        );
    }
    let shot = out.join("screenshot.png");
    let s = Command::new(&chromium)
        .args(common)
        .arg(format!("--user-data-dir={}", profile.display()))
        .arg(format!("--screenshot={}", shot.display()))
        .arg("--window-size=1280,4200")
        .arg(&url)
        .output()
        .unwrap();
    assert!(s.status.success(), "{}", String::from_utf8_lossy(&s.stderr));
    let png = std::fs::read(&shot).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    // A page of plots compresses far worse than a blank one (~10 kB).
    assert!(png.len() > 100_000, "screenshot only {} bytes", png.len());
}
