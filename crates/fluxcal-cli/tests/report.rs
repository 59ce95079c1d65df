//! `fluxcal report`: the plots and the self-contained HTML page, through the
//! built binary. `report_renders_in_chromium` (ignored by default) loads the
//! page in headless Chromium: `cargo test --release --test report -- --ignored`.

use crate::common;
use common::{bin, fresh_dir, json, nonlinear_sensor, ok, rotation, write_csv};

use std::path::PathBuf;
use std::process::Command;

/// A nonlinear sensor, 400 random orientations, 5 nT noise and three bad
/// reference values; fitted with auto + Huber + rejection, then reported.
fn make_report(name: &str) -> PathBuf {
    make_report_json(name).0
}

/// [`make_report`] and the report's `--json`.
fn make_report_json(name: &str) -> (PathBuf, serde_json::Value) {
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
    assert_eq!(v["written"].as_array().unwrap().len(), 6);
    // The units, and the three bad samples found again and marked.
    assert_eq!(v["units"], "nT");
    assert_eq!(v["reference_units"], "nT");
    assert_eq!(v["rejected"], 3, "{v}");
    assert!(v["rms_after_kept"].as_f64().unwrap() < v["rms_after"].as_f64().unwrap());
    assert!(v["rms_after"].as_f64().unwrap() < v["rms_before"].as_f64().unwrap() / 10.0);
    (out, v)
}

/// The numbers of an SVG's text elements (tick labels, mark values), with
/// the real minus sign read as `-`.
fn svg_numbers(svg: &str) -> Vec<f64> {
    svg.split("<text")
        .filter_map(|t| t.split('>').nth(1))
        .map(|t| t.trim_end_matches("</text").trim().replace('−', "-"))
        .filter_map(|t| t.parse::<f64>().ok())
        .collect()
}

#[test]
fn report_writes_plots_and_a_self_contained_page() {
    let (out, v) = make_report_json("report_files");
    for f in [
        "error_per_sample.svg",
        "residual_histogram.svg",
        "residual_vs_axis.svg",
        "models_compared.svg",
        "directions.svg",
    ] {
        let svg = std::fs::read_to_string(out.join(f)).unwrap();
        assert!(svg.starts_with("<svg"), "{f}");
        assert!(svg.trim_end().ends_with("</svg>"), "{f}");
        let mark = match f {
            "residual_histogram.svg" => "<rect",
            // Lines without markers above 120 measurements (plot.rs).
            "error_per_sample.svg" | "models_compared.svg" => "<polyline",
            _ => "<circle",
        };
        assert!(svg.matches(mark).count() > 5, "{f} has no data drawn");
    }
    let html = std::fs::read_to_string(out.join("index.html")).unwrap();
    assert!(html.starts_with("<!DOCTYPE html>"));
    assert_eq!(html.matches("<svg").count(), 5);
    assert_eq!(html.matches("</svg>").count(), 5);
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
        "Scalar error per sample",
        "the 3 the fit rejected marked ×",
        "RMS after on the 397 samples the fit kept (3 rejected beyond 5 robust σ)",
        "Linear, poly3 and the calibration",
        "Residual histogram",
        "Residual against each axis",
        "directions on the sphere",
    ] {
        assert!(html.contains(want), "page lacks '{want}'");
    }
    // ... and marked in the time series (crosses, a legend entry).
    let svg = std::fs::read_to_string(out.join("error_per_sample.svg")).unwrap();
    assert!(
        svg.contains("red × rejected, at the edge with its value when beyond"),
        "no rejected marks"
    );
    // The After legend quotes the report's RMS over the kept samples.
    let kept = v["rms_after_kept"].as_f64().unwrap();
    let legend = format!(
        "RMS {} nT over the kept samples",
        fluxcal::report::plot::significant(kept, 4)
    );
    assert!(svg.contains(&legend), "no '{legend}' in the legend");
    // The three bad samples (about -400 nT after) sit beyond the axis the
    // kept ones set, at its edge, each with its value beside it.
    let after_panel = &svg[svg.find("|B| - F — RMS").expect("After caption")..];
    let nums = svg_numbers(after_panel);
    let beyond: Vec<f64> = nums.iter().copied().filter(|x| *x < -300.0).collect();
    assert_eq!(beyond.len(), 3, "{nums:?}");
    // The lowest y tick (the x ticks are positive sample numbers).
    let edge = nums
        .iter()
        .copied()
        .filter(|x| *x < 0.0 && *x > -300.0)
        .fold(0.0f64, |a, x| a.max(x.abs()));
    assert!(
        edge < 100.0,
        "after axis reaches {edge}: set by the rejected samples"
    );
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

/// A calibration with temperature terms: the report applies the drifts
/// (its RMS after is the fit's in-sample figure, not the static part's) and
/// adds the scalar error against temperature before and after.
#[test]
fn report_with_covariates_plots_the_error_against_temperature() {
    let d0 = fresh_dir("report_temperature");
    let csv = d0.join("warm.csv");
    ok(bin()
        .args([
            "simulate",
            "--strategy",
            "random",
            "-n",
            "3000",
            "--temp-range",
            "20,40",
            "--seed",
            "5",
            "-o",
        ])
        .arg(&csv));
    let cal = d0.join("cal.json");
    let fit = json(&ok(bin()
        .arg("fit")
        .arg(&csv)
        .args(["--temp-col", "T", "--json", "-o"])
        .arg(&cal)));
    let out = d0.join("rep");
    let v = json(&ok(bin()
        .arg("report")
        .arg(&cal)
        .arg(&csv)
        .arg("--out")
        .arg(&out)
        .arg("--json")));
    let (a, b) = (
        v["rms_after"].as_f64().unwrap(),
        fit["rms_after"].as_f64().unwrap(),
    );
    assert!((a - b).abs() < 1e-9 * b, "report {a} vs fit {b}");
    let svg = std::fs::read_to_string(out.join("error_vs_T.svg")).unwrap();
    for want in [
        "before calibration: |m| - F",
        "static part only",
        "after, with the drifts",
        "temperature, column T (K)",
    ] {
        assert!(svg.contains(want), "error_vs_T.svg lacks '{want}'");
    }
    let html = std::fs::read_to_string(out.join("index.html")).unwrap();
    assert!(html.contains("Scalar error against temperature (column &#39;T&#39;)"));
    // The model comparison refits linear and poly3 with the same
    // temperature terms, and says so.
    assert!(html.contains(
        "Linear and poly3 with the calibration&#39;s temperature (column &#39;T&#39;) drift terms, and the calibration&#39;s model, on one scale"
    ));
    let models = std::fs::read_to_string(out.join("models_compared.svg"))
        .unwrap()
        .replace("&#39;", "'")
        .replace("&apos;", "'");
    for name in ["linear", "poly3"] {
        let want = format!(
            "{name} + the file's temperature (column 'T') drift, refitted on these 3000 samples"
        );
        assert!(models.contains(&want), "models_compared.svg lacks '{want}'");
    }
    // A static calibration of the same data has no such figure.
    let stat = d0.join("static.json");
    ok(bin().arg("fit").arg(&csv).arg("-o").arg(&stat));
    ok(bin()
        .arg("report")
        .arg(&stat)
        .arg(&csv)
        .arg("--out")
        .arg(d0.join("rep_static")));
    assert!(!d0.join("rep_static/error_vs_T.svg").exists());
}

/// The report of a vector-reference calibration (`fit --ref-cols` on a
/// simulated coil run) shows the vector RMS in all and per component, as
/// `eval` prints it on the same data, and the fitted alignment as `fit`
/// stored it; `--json` carries eval's keys.
#[test]
fn report_of_a_vector_calibration_shows_the_vector_rms_and_the_alignment() {
    let d0 = fresh_dir("report_vector");
    let csv = d0.join("coil.csv");
    ok(bin()
        .args(["simulate", "--strategy", "coil", "-o"])
        .arg(&csv));
    let cal = d0.join("v3.json");
    ok(bin()
        .arg("fit")
        .arg(&csv)
        .args(["--ref-cols", "bx,by,bz", "--model", "poly3", "-o"])
        .arg(&cal));
    let eval = ok(bin().arg("eval").arg(&cal).arg(&csv));
    let eval = String::from_utf8(eval.stdout).unwrap();
    let out = d0.join("rep");
    let rep = ok(bin()
        .arg("report")
        .arg(&cal)
        .arg(&csv)
        .arg("--out")
        .arg(&out));
    let rep = String::from_utf8(rep.stdout).unwrap();
    let vector_lines = |t: &str| -> Vec<String> {
        t.lines()
            .filter(|l| l.contains("vector RMS"))
            .map(String::from)
            .collect()
    };
    assert_eq!(vector_lines(&eval).len(), 2, "{eval}");
    assert_eq!(vector_lines(&rep), vector_lines(&eval), "{rep}");
    // The JSON figures are eval's.
    let ej = json(&ok(bin().arg("eval").arg(&cal).arg(&csv).arg("--json")));
    let rj = json(&ok(bin()
        .arg("report")
        .arg(&cal)
        .arg(&csv)
        .arg("--out")
        .arg(&out)
        .arg("--json")));
    for key in [
        "rms_vector_before",
        "rms_vector_after",
        "rms_components_before",
        "rms_components_after",
        "frame",
    ] {
        assert!(!ej[key].is_null(), "eval lacks {key}");
        assert_eq!(rj[key], ej[key], "{key}");
    }
    assert_eq!(rj["frame"], "reference");
    // The page: the figures (to 4 decimals, nT) and the file's alignment.
    let html = std::fs::read_to_string(out.join("index.html")).unwrap();
    assert!(html.contains("<h2>Vector reference (columns bx, by, bz)</h2>"));
    let after = rj["rms_vector_after"].as_f64().unwrap();
    assert!(after < 2.0, "{after}");
    let mut want = vec![format!("<td>{after:.4} nT</td>")];
    for c in rj["rms_components_after"].as_array().unwrap() {
        want.push(format!("<td>{:.4} nT</td>", c.as_f64().unwrap()));
    }
    let file: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&cal).unwrap()).unwrap();
    for a in file["alignment"]["angles_deg"].as_array().unwrap() {
        want.push(format!("<td>{:.5}</td>", a.as_f64().unwrap()));
    }
    for w in want {
        assert!(html.contains(&w), "page lacks '{w}'");
    }
    // A scalar calibration of the same run has no vector section.
    let scalar = d0.join("p3.json");
    ok(bin()
        .arg("fit")
        .arg(&csv)
        .args(["--model", "poly3", "-o"])
        .arg(&scalar));
    let s = ok(bin()
        .arg("report")
        .arg(&scalar)
        .arg(&csv)
        .arg("--out")
        .arg(d0.join("rep_scalar")));
    assert!(vector_lines(&String::from_utf8(s.stdout).unwrap()).is_empty());
    let html = std::fs::read_to_string(d0.join("rep_scalar/index.html")).unwrap();
    assert!(!html.contains("Vector reference"));
}

/// Unit-sphere data in counts (`--field 1 --units counts`): every RMS is a
/// fraction of the field (unit F), in fit, eval, report and the plots, and
/// the JSON says so; eval and report take the file's units.
#[test]
fn unit_sphere_figures_are_labelled_in_f_not_counts() {
    let d0 = fresh_dir("report_unit_sphere");
    let mut d = rotation(&nonlinear_sensor(), 600, 5.0, 8);
    // Raw counts of a sensor whose field is about 2000 counts: no f column
    // is needed, the reference is --field 1.
    for m in d.m.iter_mut() {
        for c in m.iter_mut() {
            *c *= 0.04;
        }
    }
    let csv = d0.join("counts.csv");
    write_csv(&csv, &d);
    let cal = d0.join("cal.json");
    let text = String::from_utf8(
        ok(bin()
            .arg("fit")
            .arg(&csv)
            .args(["--field", "1", "--units", "counts", "-o"])
            .arg(&cal))
        .stdout,
    )
    .unwrap();
    let after = text
        .lines()
        .find(|l| l.contains("RMS after, in-sample"))
        .unwrap();
    assert!(after.trim_end().ends_with(" F"), "{after}");
    // |m| - F subtracts a unit-sphere F from counts: both units are named.
    let before = text.lines().find(|l| l.contains("RMS before")).unwrap();
    assert!(
        before.ends_with("(counts against F: the raw readings are in another unit)"),
        "{before}"
    );
    assert!(
        !text.contains(" counts (") && text.contains("readings and offsets in counts"),
        "{text}"
    );
    assert!(text.contains("Er1") && text.contains(" counts"), "{text}");
    let v = json(&ok(bin()
        .arg("fit")
        .arg(&csv)
        .args(["--field", "1", "--units", "counts", "--json"])));
    assert_eq!(
        (v["units"].as_str(), v["reference_units"].as_str()),
        (Some("counts"), Some("F"))
    );
    // eval without --units: the file's counts, no "implausible in nT".
    let e = ok(bin().arg("eval").arg(&cal).arg(&csv).args(["--field", "1"]));
    let (out, err) = (
        String::from_utf8_lossy(&e.stdout),
        String::from_utf8_lossy(&e.stderr),
    );
    assert!(!err.contains("implausible"), "{err}");
    assert!(
        out.lines()
            .all(|l| !l.contains("RMS after") || l.trim_end().ends_with(" F"))
            && out.contains("(counts against F: the raw readings are in another unit)"),
        "{out}"
    );
    let r = ok(bin()
        .arg("report")
        .arg(&cal)
        .arg(&csv)
        .args(["--field", "1", "--out"])
        .arg(d0.join("rep")));
    assert!(String::from_utf8_lossy(&r.stdout).contains(" F\n"));
    let svg = std::fs::read_to_string(d0.join("rep/error_per_sample.svg")).unwrap();
    assert!(
        svg.contains("scalar error |B| - F (F)") && !svg.contains("(counts)"),
        "labels"
    );
    // The Before panel is raw counts against F = 1: it says so, and its
    // axis spans the counts (about 2000) instead of ±2500 about zero.
    assert!(
        svg.contains("scalar error |m| - F (counts − F)")
            && svg.contains("not comparable with After"),
        "Before panel units"
    );
    // No tick of the after panel reads -0, and they are not all alike.
    let ticks: Vec<&str> = svg
        .split("<text")
        .filter_map(|t| t.split('>').nth(1))
        .map(|t| t.trim_end_matches("</text").trim())
        .filter(|t| t.parse::<f64>().is_ok())
        .collect();
    assert!(!ticks.contains(&"-0"), "{ticks:?}");
    assert!(
        ticks
            .iter()
            .any(|t| t.starts_with("0.0") || t.starts_with("-0.0")),
        "{ticks:?}"
    );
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
        5,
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

/// `text` as one CSV field (quoted, quotes doubled).
fn csv_field(text: &str) -> String {
    format!("\"{}\"", text.replace('"', "\"\""))
}

/// Issue 30, classes 4 and 7: a covariate column of any name gives a
/// report whose files are bounded, sanitised and distinct (no "File name
/// too long" for 300 characters), whose every SVG is well-formed XML
/// (control characters included) and whose page escapes the name.
#[test]
fn report_of_any_column_name_writes_bounded_files_and_well_formed_svg() {
    let d0 = fresh_dir("report_names");
    let csv = d0.join("warm.csv");
    ok(bin()
        .args([
            "simulate",
            "--strategy",
            "random",
            "-n",
            "2000",
            "--temp-range",
            "20,40",
            "--seed",
            "6",
            "-o",
        ])
        .arg(&csv));
    let text = std::fs::read_to_string(&csv).unwrap();
    let (header, rows) = text.split_once('\n').unwrap();
    assert_eq!(header, "t,x,y,z,f,T");
    let long = "x".repeat(300);
    // (column name, how the page shows it)
    let names: [(&str, String); 5] = [
        ("a/b", "a/b".into()),
        // (U+0085 inside the name: the reader trims white space, which
        // U+0085 is, from a header's ends.)
        (
            "T\u{1}\u{1b}[31m\u{7f}\u{85}x",
            "T\u{FFFD}\u{FFFD}[31m\u{FFFD}\u{FFFD}x".into(),
        ),
        ("<&>\"' T", "&lt;&amp;&gt;&quot;&#39; T".into()),
        ("température °C 温度", "température °C 温度".into()),
        (&long, long.clone()),
    ];
    for (k, (name, shown)) in names.iter().enumerate() {
        let d = d0.join(format!("case{k}"));
        std::fs::create_dir_all(&d).unwrap();
        let input = d.join("in.csv");
        std::fs::write(&input, format!("t,x,y,z,f,{}\n{rows}", csv_field(name))).unwrap();
        let cal = d.join("cal.json");
        ok(bin()
            .arg("fit")
            .arg(&input)
            .args(["--temp-col", name, "-o"])
            .arg(&cal));
        let out = d.join("rep");
        let v = json(&ok(bin()
            .arg("report")
            .arg(&cal)
            .arg(&input)
            .arg("--out")
            .arg(&out)
            .arg("--json")));
        let written: Vec<PathBuf> = v["written"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| PathBuf::from(p.as_str().unwrap()))
            .collect();
        let files: Vec<String> = written
            .iter()
            .map(|p| p.file_name().unwrap().to_str().unwrap().to_string())
            .collect();
        // Every file the report names is on disk, distinct, and bounded.
        let mut on_disk: Vec<String> = std::fs::read_dir(&out)
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        on_disk.sort();
        let mut listed = files.clone();
        listed.sort();
        assert_eq!(on_disk, listed, "case {k}");
        let folded: std::collections::HashSet<String> =
            files.iter().map(|f| f.to_ascii_lowercase()).collect();
        assert_eq!(folded.len(), files.len(), "{files:?}");
        let cov_plot = files
            .iter()
            .find(|f| f.starts_with("error_vs_"))
            .unwrap_or_else(|| panic!("case {k}: no covariate plot in {files:?}"));
        for f in &files {
            assert!(
                f.len() <= fluxcal::report::MAX_FILE_NAME_BYTES
                    && f.chars()
                        .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c)),
                "case {k}: {f}"
            );
        }
        for (path, f) in written.iter().zip(&files) {
            if f.ends_with(".svg") {
                let svg = std::fs::read_to_string(path).unwrap();
                if let Err(e) = roxmltree::Document::parse(&svg) {
                    panic!("case {k}: {f} is not well-formed XML: {e}");
                }
            }
        }
        // The covariate plot names the column as the page does (the SVG
        // backend writes the apostrophe and the quote its own way).
        let svg = std::fs::read_to_string(out.join(cov_plot)).unwrap();
        let doc = roxmltree::Document::parse(&svg).unwrap();
        let texts: String = doc
            .descendants()
            .filter_map(|n| n.text())
            .collect::<Vec<_>>()
            .join("\n");
        let plain = name
            .chars()
            .map(|c| if c.is_control() { '\u{FFFD}' } else { c })
            .collect::<String>();
        assert!(
            texts.contains(&plain),
            "case {k}: {cov_plot} lacks {plain:?}"
        );
        let html = std::fs::read_to_string(out.join("index.html")).unwrap();
        assert!(
            html.contains(&format!("(column &#39;{shown}&#39;)")),
            "case {k}: page lacks {shown:?}"
        );
        assert!(
            !html
                .chars()
                .any(|c| c.is_control() && !matches!(c, '\n' | '\t' | '\r')),
            "case {k}: a control character in the page"
        );
        if name.contains('<') {
            assert!(!html.contains(name), "case {k}: unescaped in the page");
        }
    }
}
