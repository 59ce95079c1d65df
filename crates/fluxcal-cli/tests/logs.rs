//! End-to-end tests of the real-log workflows, running the built binary:
//! per-position averaging, still-segment detection, time merge, constant and
//! WMM reference, unit warnings, firmware export (compiled with gcc and
//! rustc), and calibrations of the real recordings in `tests/data/`.

use crate::common;
use common::{bin, compile, exported_and_applied, fresh_dir, need, with_stdin};

use fluxcal::numeric::SeededRng;
use fluxcal::sim::simulate::{self, random_direction};
use fluxcal::Params;
use rand_distr::{Distribution, Normal};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// A fresh, empty folder for one test.
fn dir(name: &str) -> PathBuf {
    fresh_dir(Path::new("logs").join(name))
}

fn run(args: &[&str]) -> Output {
    bin().args(args).output().expect("run fluxcal")
}

fn ok(args: &[&str]) -> (String, String) {
    let out = run(args);
    let (so, se) = (
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    );
    assert!(out.status.success(), "fluxcal {args:?} failed:\n{se}\n{so}");
    (so, se)
}

fn json(s: &str) -> serde_json::Value {
    serde_json::from_str(s.trim()).unwrap_or_else(|e| panic!("not JSON ({e}): {s}"))
}

fn p(path: &Path) -> &str {
    path.to_str().unwrap()
}

/// A fluxgate-like sensor: offsets of ~1000 nT, percent-level scale errors,
/// sub-degree angles; `nonlinear` adds cubic scale-factor terms.
fn sensor(nonlinear: bool) -> Params {
    let k = if nonlinear {
        [
            vec![0.9668, 2e-8, 4e-13, 2e-17],
            vec![1.0150, -1e-8, -4e-13, 2e-17],
            vec![1.0036, 3e-8, 4e-13, -2e-17],
        ]
    } else {
        [vec![0.9668], vec![1.0150], vec![1.0036]]
    };
    Params {
        k,
        alpha_deg: -0.3,
        beta_deg: 0.2,
        gamma_deg: -0.25,
        offset: [-1009.3, -799.2, 430.0],
    }
}

/// Raw reading of a true field `b`, plus noise of `sigma` per axis.
fn raw(truth: &Params, b: [f64; 3], sigma: f64, rng: &mut SeededRng) -> [f64; 3] {
    let n = Normal::new(0.0, sigma).unwrap();
    let m = truth.invert(b).expect("invertible sensor");
    m.map(|c| c + n.sample(rng))
}

/// Rotates `v` towards `w` (unit vectors) by the fraction `t` of the angle.
fn slerp(v: [f64; 3], w: [f64; 3], t: f64) -> [f64; 3] {
    let dot = (v[0] * w[0] + v[1] * w[1] + v[2] * w[2]).clamp(-1.0, 1.0);
    let om = dot.acos();
    if om < 1e-9 {
        return v;
    }
    let (a, b) = (((1.0 - t) * om).sin() / om.sin(), (t * om).sin() / om.sin());
    [0, 1, 2].map(|i| a * v[i] + b * w[i])
}

const F0: f64 = 49_000.0;

#[test]
fn average_by_label_averages_positions_and_drops_the_moved_one() {
    let d = dir("average_by");
    let truth = sensor(false);
    let mut rng = simulate::rng(11);
    let mut csv = String::from("pos,x,y,z,f\n");
    for pos in 0..36 {
        let u = random_direction(&mut rng);
        let moved = random_direction(&mut rng);
        for k in 0..60 {
            // Position 17 was bumped halfway through its recording.
            let dir = if pos == 17 && k >= 30 {
                slerp(u, moved, 0.05)
            } else {
                u
            };
            let m = raw(&truth, dir.map(|c| c * F0), 20.0, &mut rng);
            writeln!(csv, "P{pos:02},{},{},{},{F0}", m[0], m[1], m[2]).unwrap();
        }
        // The turntable moves on: no position label.
        let next = random_direction(&mut rng);
        for k in 1..=10 {
            let v = slerp(u, next, k as f64 / 10.0).map(|c| c * F0);
            let m = raw(&truth, v, 20.0, &mut rng);
            writeln!(csv, ",{},{},{},{F0}", m[0], m[1], m[2]).unwrap();
        }
    }
    let input = d.join("positions.csv");
    std::fs::write(&input, csv).unwrap();
    let (so, se) = ok(&[
        "fit",
        p(&input),
        "--average-by",
        "pos",
        "--model",
        "linear",
        "--json",
    ]);
    let avg = json(&so);
    assert_eq!(avg["n"], 35, "{se}");
    assert!(
        se.contains("36 positions labelled by column 'pos' in 2520 samples"),
        "{se}"
    );
    assert!(se.contains("360 samples with an empty label"), "{se}");
    assert!(se.contains("35 kept, 1 dropped"), "{se}");
    let line17 = se
        .lines()
        .find(|l| l.contains(" P17 "))
        .expect("P17 reported");
    assert!(line17.contains("not still"), "{line17}");
    // Averaging 60 samples cuts the 20 nT noise about sevenfold.
    let (so, _) = ok(&["fit", p(&input), "--model", "linear", "--json"]);
    let all = json(&so);
    let (ra, rr) = (
        avg["rms_after"].as_f64().unwrap(),
        all["rms_after"].as_f64().unwrap(),
    );
    assert!(ra < rr / 3.0, "averaged {ra} vs raw {rr}");
    // The same file, averaged, evaluates the raw fit at the averaged noise.
    let cal = d.join("cal.json");
    ok(&["fit", p(&input), "--average-by", "pos", "-o", p(&cal)]);
    let (so, _) = ok(&["eval", p(&cal), p(&input), "--average-by", "pos", "--json"]);
    assert_eq!(json(&so)["n"], 35);
}

/// A raw 20 Hz stream: `still` samples at each of `positions` directions,
/// 3 s of rotation between them; the position `creep` drifts slowly.
fn raw_stream(positions: usize, still: usize, creep: usize, rng: &mut SeededRng) -> String {
    let truth = sensor(false);
    let mut csv = String::from("t,x,y,z\n");
    let mut t = 0.0;
    let mut row = |b: [f64; 3], rng: &mut SeededRng, csv: &mut String| {
        let m = raw(&truth, b, 2.0, rng);
        writeln!(csv, "{t:.2},{},{},{}", m[0], m[1], m[2]).unwrap();
        t += 0.05;
    };
    let mut u = random_direction(rng);
    for j in 0..positions {
        for k in 0..still {
            let b = if j == creep {
                // 1 nT per sample: too slow for one window, plain over the segment.
                let drift = random_direction(&mut simulate::rng(99));
                [0, 1, 2].map(|i| u[i] * F0 + drift[i] * k as f64)
            } else {
                u.map(|c| c * F0)
            };
            row(b, rng, &mut csv);
        }
        if j + 1 < positions {
            let w = random_direction(rng);
            for s in 1..60 {
                let v = slerp(u, w, s as f64 / 60.0);
                row(v.map(|c| c * F0), rng, &mut csv);
            }
            u = w;
        }
    }
    csv
}

#[test]
fn detect_stationary_finds_the_still_positions_of_a_raw_stream() {
    let d = dir("stationary");
    let mut rng = simulate::rng(12);
    let input = d.join("stream.csv");
    std::fs::write(&input, raw_stream(13, 400, 6, &mut rng)).unwrap();
    let (so, se) = ok(&[
        "fit",
        p(&input),
        "--detect-stationary",
        "--field",
        "49000",
        "--model",
        "linear",
        "--json",
    ]);
    let fit = json(&so);
    assert_eq!(fit["n"], 12, "{se}");
    assert!(se.contains("13 still segments (window 20 samples)"), "{se}");
    assert!(se.contains("12 kept, 1 dropped"), "{se}");
    let rows: Vec<&str> = se
        .lines()
        .filter(|l| l.trim_start().starts_with(|c: char| c.is_ascii_digit()))
        .collect();
    assert_eq!(rows.len(), 13, "{se}");
    assert!(rows[6].contains("not still"), "{}", rows[6]);
    for r in rows.iter().filter(|r| r.ends_with("kept")) {
        let n: usize = r.split_whitespace().nth(3).unwrap().parse().unwrap();
        // 400 still samples, less about half a window next to each rotation.
        assert!((375..=400).contains(&n), "{r}");
    }
    // 12 averaged positions of a linear sensor: the fit is at the averaged
    // noise level (2 nT per axis over ~380 samples), far below the raw noise.
    assert!(fit["rms_after"].as_f64().unwrap() < 1.0, "{so}");
}

#[test]
fn merge_interpolates_with_lag_and_does_not_bridge_gaps() {
    let d = dir("merge");
    let truth = sensor(false);
    let mut rng = simulate::rng(13);
    let field = |t: f64| F0 + 30.0 * (2.0 * std::f64::consts::PI * t / 40.0).sin();
    // Vector log: 20 Hz from -2 s to 102 s, slow rotation.
    let mut vec_csv = String::from("t,x,y,z\n");
    let mut u = random_direction(&mut rng);
    for j in -40i32..=2040 {
        let t = j as f64 / 20.0;
        if j % 20 == 0 {
            u = slerp(u, random_direction(&mut rng), 0.5);
        }
        let m = raw(&truth, u.map(|c| c * field(t)), 1.0, &mut rng);
        writeln!(vec_csv, "{t},{},{},{}", m[0], m[1], m[2]).unwrap();
    }
    // Scalar log: 1 Hz, stamped 0.5 s late, with no reading from 60.5 to 70.5 s.
    let mut sc_csv = String::from("t,f\n");
    for k in 0..=100 {
        if (61..=69).contains(&k) {
            continue;
        }
        writeln!(sc_csv, "{},{}", k as f64 + 0.5, field(k as f64)).unwrap();
    }
    let (v, s, out) = (
        d.join("vec.csv"),
        d.join("scalar.csv"),
        d.join("merged.csv"),
    );
    std::fs::write(&v, vec_csv).unwrap();
    std::fs::write(&s, sc_csv).unwrap();
    let args = [
        "merge",
        p(&v),
        p(&s),
        "-o",
        p(&out),
        "--time",
        "t",
        "--lag",
        "0.5",
        "--max-gap",
        "2",
        "--json",
    ];
    let (so, _) = ok(&args);
    let c = json(&so);
    assert_eq!(c["vector_rows"], 2081);
    assert_eq!(c["dropped_before"], 40);
    assert_eq!(c["dropped_after"], 40);
    assert_eq!(c["dropped_gap"], 199);
    assert_eq!(c["used"], 1802);
    assert_eq!(c["gaps"], 1);
    let max_err = |path: &Path, lagged: bool| {
        let text = std::fs::read_to_string(path).unwrap();
        let mut lines = text.lines();
        assert_eq!(lines.next(), Some("t,x,y,z,f"));
        lines
            .map(|l| {
                let f: Vec<f64> = l.split(',').map(|x| x.parse().unwrap()).collect();
                if lagged {
                    assert!(!(60.0 < f[0] && f[0] < 70.0), "bridged the gap at {}", f[0]);
                }
                (f[4] - field(f[0])).abs()
            })
            .fold(0.0, f64::max)
    };
    // Linear interpolation of the 40 s sine at 1 s spacing: error under
    // h²/8 · max|F''| = 0.09 nT.
    let e = max_err(&out, true);
    assert!(e < 0.1, "{e}");
    // Ignoring the lag costs up to 0.5 s times the slope of 4.7 nT/s.
    let nolag = d.join("nolag.csv");
    let (_, se) = ok(&["merge", p(&v), p(&s), "-o", p(&nolag), "--max-gap", "2"]);
    assert!(se.contains("used"), "{se}");
    assert!(max_err(&nolag, false) > 1.0);
    // The merged file calibrates at the noise level.
    let (so, _) = ok(&["fit", p(&out), "--json"]);
    assert!(json(&so)["rms_after"].as_f64().unwrap() < 2.0, "{so}");
    // An existing output is untouched when the merge fails.
    std::fs::write(d.join("bad.csv"), "t,f\n1,49000\n0.5,49000\n").unwrap();
    let before = std::fs::read(&out).unwrap();
    let bad = run(&["merge", p(&v), p(&d.join("bad.csv")), "-o", p(&out)]);
    assert_eq!(bad.status.code(), Some(1));
    let msg = String::from_utf8_lossy(&bad.stderr);
    assert!(
        msg.contains("bad.csv:3: column 't'") && msg.contains("does not increase"),
        "{msg}"
    );
    assert_eq!(std::fs::read(&out).unwrap(), before);
}

/// Simulated rotation with constant |B| = `field`: 600 random orientations.
fn rotation_file(path: &Path, field: f64, sigma: f64, nonlinear: bool, seed: u64) {
    let truth = sensor(nonlinear);
    let mut rng = simulate::rng(seed);
    let mut csv = String::from("x,y,z\n");
    for _ in 0..600 {
        let m = raw(
            &truth,
            random_direction(&mut rng).map(|c| c * field),
            sigma,
            &mut rng,
        );
        writeln!(csv, "{},{},{}", m[0], m[1], m[2]).unwrap();
    }
    std::fs::write(path, csv).unwrap();
}

/// Mean of the last column (the calibrated magnitude) of an applied file.
fn mean_magnitude(path: &Path) -> f64 {
    let text = std::fs::read_to_string(path).unwrap();
    let v: Vec<f64> = text
        .lines()
        .skip(1)
        .map(|l| l.rsplit(',').next().unwrap().parse().unwrap())
        .collect();
    v.iter().sum::<f64>() / v.len() as f64
}

#[test]
fn field_and_wmm_references_set_the_calibrated_magnitude() {
    let d = dir("reference");
    let site = "52.51,13.32,50,2026-06-01";
    let wmm = fluxcal::reference::wmm_field(&site.parse().unwrap()).unwrap();
    let input = d.join("rot.csv");
    rotation_file(&input, wmm.f_nt, 1.0, false, 14);
    let cal = d.join("wmm.json");
    let (so, se) = ok(&["fit", p(&input), "--wmm", site, "-o", p(&cal), "--json"]);
    assert!(se.contains("reference WMM2025 (epoch 2025.0)"), "{se}");
    assert!(
        se.contains(&format!("± {:.0} nT (1σ", wmm.f_sigma_nt)),
        "{se}"
    );
    assert!(json(&so)["rms_after"].as_f64().unwrap() < 2.0, "{so}");
    let out = d.join("applied.csv");
    ok(&["apply", p(&cal), p(&input), "-o", p(&out)]);
    assert!((mean_magnitude(&out) - wmm.f_nt).abs() < 1.0);
    // A constant --field scales the output to that field instead.
    let cal2 = d.join("field.json");
    ok(&["fit", p(&input), "--field", "45000", "-o", p(&cal2)]);
    let out2 = d.join("applied2.csv");
    ok(&["apply", p(&cal2), p(&input), "-o", p(&out2)]);
    assert!((mean_magnitude(&out2) - 45000.0).abs() < 1.0);
    // The WMM in µT when the readings are in µT.
    let (_, se) = ok(&["fit", p(&input), "--wmm", site, "--units", "uT", "--json"]);
    assert!(se.contains("reference in uT: F = 50.0"), "{se}");
    // Bad site or date: a usage error (exit 2) naming the option.
    let bad = run(&["fit", p(&input), "--wmm", "52,13,50,2010-01-01"]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("invalid option --wmm"));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("validity range"));
    let bad = run(&["fit", p(&input), "--wmm", "52,13"]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("LAT,LON,ALT_M,YYYY-MM-DD"));
}

#[test]
fn implausible_units_are_warned_about() {
    let d = dir("units");
    let input = d.join("gauss.csv");
    rotation_file(&input, 50_000.0, 1.0, false, 15);
    // The same readings in gauss (about 0.5), still called nT by default.
    let text = std::fs::read_to_string(&input).unwrap();
    let mut g = String::from("x,y,z\n");
    for l in text.lines().skip(1) {
        let v: Vec<f64> = l.split(',').map(|x| x.parse().unwrap()).collect();
        writeln!(g, "{},{},{}", v[0] * 1e-5, v[1] * 1e-5, v[2] * 1e-5).unwrap();
    }
    std::fs::write(&input, g).unwrap();
    let (_, se) = ok(&["fit", p(&input), "--field", "1", "--json"]);
    assert!(se.contains("implausible in nT"), "{se}");
    assert!(se.contains("in G it would be"), "{se}");
    let (_, se) = ok(&["fit", p(&input), "--field", "1", "--units", "G", "--json"]);
    assert!(!se.contains("warning"), "{se}");
    let (_, se) = ok(&[
        "fit",
        p(&input),
        "--field",
        "1",
        "--units",
        "counts",
        "--json",
    ]);
    assert!(!se.contains("warning"), "{se}");
    let bad = run(&["fit", p(&input), "--units", "tesla"]);
    assert_eq!(bad.status.code(), Some(2));
}

/// Runs the compiled `program` on `input`; returns its standard output.
fn run_with_stdin(program: &Path, input: &str) -> String {
    let out = with_stdin(&mut Command::new(program), input.as_bytes());
    assert!(
        out.status.success(),
        "{}: {}",
        program.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

/// Compares `x y z` lines printed by exported code with `fluxcal apply`.
fn compare(exported: &str, applied: &Path) {
    let text = std::fs::read_to_string(applied).unwrap();
    let worst = exported_and_applied(exported, &text)
        .iter()
        .flat_map(|(g, w)| (0..3).map(move |i| (g[i] - w[i]).abs() / w[3]))
        .fold(0.0, f64::max);
    assert!(worst <= 1e-9, "relative difference {worst}");
}

#[test]
fn exported_c_and_rust_match_apply() {
    need("gcc");
    need("rustc");
    let d = dir("export");
    let input = d.join("rot.csv");
    rotation_file(&input, F0, 1.0, true, 16);
    let cal = d.join("poly3.json");
    ok(&[
        "fit",
        p(&input),
        "--model",
        "poly3",
        "--field",
        "49000",
        "-o",
        p(&cal),
    ]);
    let applied = d.join("applied.csv");
    ok(&["apply", p(&cal), p(&input), "-o", p(&applied)]);
    let rows: String = std::fs::read_to_string(&input)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.replace(',', " ") + "\n")
        .collect();

    let (c_code, _) = ok(&["export", p(&cal), "--lang", "c", "--name", "mag"]);
    assert!(!c_code.contains("#include"));
    let c_main = format!(
        "{c_code}\n#include <stdio.h>\nint main(void)\n{{\n    double m[3], b[3];\n    while (scanf(\"%lf %lf %lf\", &m[0], &m[1], &m[2]) == 3) {{\n        mag_apply(m, b);\n        printf(\"%.17g %.17g %.17g\\n\", b[0], b[1], b[2]);\n    }}\n    return 0;\n}}\n"
    );
    std::fs::write(d.join("main.c"), c_main).unwrap();
    compile(
        Command::new("gcc")
            .args(["-std=c99", "-O2", "-Wall", "-Werror", "-o"])
            .arg(d.join("c_apply"))
            .arg(d.join("main.c")),
    );
    compare(&run_with_stdin(&d.join("c_apply"), &rows), &applied);

    let (rs_code, _) = ok(&["export", p(&cal), "--lang", "rust"]);
    let rs_main = format!(
        "{rs_code}\nfn main() {{\n    use std::io::BufRead;\n    for line in std::io::stdin().lock().lines() {{\n        let v: Vec<f64> = line.unwrap().split_whitespace().map(|x| x.parse().unwrap()).collect();\n        let b = fluxcal_apply([v[0], v[1], v[2]]);\n        println!(\"{{:?}} {{:?}} {{:?}}\", b[0], b[1], b[2]);\n    }}\n}}\n"
    );
    std::fs::write(d.join("main.rs"), rs_main).unwrap();
    compile(
        Command::new("rustc")
            .args(["--edition", "2021", "-O", "-D", "warnings", "-o"])
            .arg(d.join("rs_apply"))
            .arg(d.join("main.rs")),
    );
    compare(&run_with_stdin(&d.join("rs_apply"), &rows), &applied);
}

/// Relative spread std/mean of magnitudes.
fn relative_spread(mags: &[f64]) -> f64 {
    let n = mags.len() as f64;
    let mean = mags.iter().sum::<f64>() / n;
    let var = mags.iter().map(|m| (m - mean).powi(2)).sum::<f64>() / (n - 1.0);
    var.sqrt() / mean
}

fn magnitudes(path: &Path, cols: [usize; 3]) -> Vec<f64> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<f64> = l.split(',').map(|x| x.parse().unwrap()).collect();
            fluxcal::model::norm(cols.map(|c| f[c]))
        })
        .collect()
}

fn data(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/data")
        .join(path)
}

/// The real QMC5883L recording, copied into `d` without the two preamble
/// lines (Fs, initialisation time) before its header; returns the copy.
fn qmc5883l_log(d: &Path) -> PathBuf {
    let text = std::fs::read_to_string(data("qmc5883l_uncuyo/filtered_raw_data.csv")).unwrap();
    let input = d.join("qmc.csv");
    std::fs::write(
        &input,
        text.lines().skip(2).collect::<Vec<_>>().join("\n") + "\n",
    )
    .unwrap();
    input
}

/// Fits `model` to a real recording, applies it to the same file and returns
/// the factor by which the relative spread of |B| shrank.
fn spread_factor(input: &Path, cols: &str, reference: &[&str], model: &str, d: &Path) -> f64 {
    let cal = d.join(format!("{model}.json"));
    let mut args = vec![
        "fit",
        p(input),
        "--cols",
        cols,
        "--model",
        model,
        "-o",
        p(&cal),
    ];
    args.extend_from_slice(reference);
    ok(&args);
    let out = d.join(format!("{model}.csv"));
    ok(&["apply", p(&cal), p(input), "--cols", cols, "-o", p(&out)]);
    let header = std::fs::read_to_string(input).unwrap();
    let names: Vec<&str> = header.lines().next().unwrap().split(',').collect();
    let idx = |c: &str| names.iter().position(|n| *n == c).unwrap();
    let c: Vec<usize> = cols.split(',').map(idx).collect();
    let before = relative_spread(&magnitudes(input, [c[0], c[1], c[2]]));
    let after = relative_spread(&magnitudes(&out, [c[0], c[1], c[2]]));
    eprintln!(
        "{}: {model}: relative spread of |B| {before:.5} raw -> {after:.5} (factor {:.3})",
        input.display(),
        before / after
    );
    before / after
}

/// Fits linear and poly3 to a real recording ([`spread_factor`]): each
/// shrinks the relative spread of |B| by more than its factor in `more_than`
/// (linear, poly3), and poly3 (which nests linear) by no less than linear.
fn assert_linear_and_poly3_shrink_the_spread(
    input: &Path,
    cols: &str,
    reference: &[&str],
    d: &Path,
    more_than: (f64, f64),
) {
    let lin = spread_factor(input, cols, reference, "linear", d);
    let poly = spread_factor(input, cols, reference, "poly3", d);
    assert!(
        lin > more_than.0,
        "linear shrank the spread of |B| by {lin}"
    );
    assert!(
        poly > more_than.1,
        "poly3 shrank the spread of |B| by {poly}"
    );
    assert!(poly >= lin * 0.999, "poly3 {poly} vs linear {lin}");
}

#[test]
fn real_qmc5883l_log_calibrates() {
    let d = dir("qmc5883l");
    let input = qmc5883l_log(&d);
    let reference = ["--field", "1", "--units", "counts"];
    // Measured: std(|B|)/mean(|B|) 9.52 % raw, 2.80 % linear, 2.71 % poly3
    // (factors 3.40 and 3.52); the bounds leave a small margin below those.
    assert_linear_and_poly3_shrink_the_spread(&input, "mx,my,mz", &reference, &d, (3.2, 3.3));
}

#[test]
fn real_broad_log_calibrates() {
    let d = dir("broad");
    let input = data("broad_myon_rotation/01_slow_rotation_mag_every10.csv");
    let reference = ["--field", "43.1", "--units", "uT"];
    // Measured: std(|B|)/mean(|B|) 3.61 % raw, 2.81 % linear, 2.21 % poly3
    // (factors 1.28 and 1.64): the sensor was close to calibrated already,
    // and the indoor field is not uniform.
    let cols = "mag_x_uT,mag_y_uT,mag_z_uT";
    assert_linear_and_poly3_shrink_the_spread(&input, cols, &reference, &d, (1.2, 1.5));
}

#[test]
fn simulated_turntable_stream_gives_36_positions_both_ways() {
    let d = dir("simulated_stream");
    let raw_csv = d.join("raw.csv");
    ok(&["simulate", "--raw", "--seed", "3", "-o", p(&raw_csv)]);
    let (so, se) = ok(&[
        "fit",
        p(&raw_csv),
        "--average-by",
        "position",
        "--model",
        "poly3",
        "--json",
    ]);
    assert!(
        se.contains("36 positions labelled by column 'position'"),
        "{se}"
    );
    assert!(se.contains("36 kept, 0 dropped"), "{se}");
    let by_label = json(&so);
    assert_eq!(by_label["n"], 36);
    let (so, se) = ok(&[
        "fit",
        p(&raw_csv),
        "--detect-stationary",
        "--model",
        "poly3",
        "--json",
    ]);
    assert!(se.contains("36 still segments"), "{se}");
    assert!(se.contains("36 kept, 0 dropped"), "{se}");
    let detected = json(&so);
    assert_eq!(detected["n"], 36);
    // The detected segments lose only their edges: the averages, and so the
    // fits, agree closely with the labelled ones.
    let (a, b) = (
        by_label["rms_after"].as_f64().unwrap(),
        detected["rms_after"].as_f64().unwrap(),
    );
    assert!((a - b).abs() < 0.05 * a, "labelled {a} vs detected {b}");
}

/// On a 50 Hz log, a shuffled split puts near-copies of every held-out
/// sample into the training set; contiguous blocks do not, and give the
/// larger, more honest CV RMS (measured: poly3 0.0271 shuffled, 0.0283
/// blocks, 0.0271 in-sample, counts of the unit sphere). By default fluxcal
/// sees that the log is a time series and uses blocks.
#[test]
fn block_cross_validation_is_more_honest_on_a_time_series() {
    let d = dir("qmc5883l_cv");
    let input = qmc5883l_log(&d);
    let cv = |extra: &[&str]| -> (f64, f64, String) {
        let out = bin()
            .arg("fit")
            .arg(&input)
            .args([
                "--cols", "mx,my,mz", "--field", "1", "--units", "counts", "--model", "poly3",
                "--json",
            ])
            .args(extra)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        (
            v["cv_rms"].as_f64().unwrap(),
            v["rms_after"].as_f64().unwrap(),
            v["cv"]["split"].to_string(),
        )
    };
    let (shuffled, in_sample, s1) = cv(&["--cv-shuffle"]);
    let (blocks, _, s2) = cv(&["--cv-blocks"]);
    let (default, _, s3) = cv(&[]);
    assert_eq!(
        (s1.as_str(), s2.as_str(), s3.as_str()),
        ("\"shuffled\"", "\"blocks\"", "\"blocks\"")
    );
    assert_eq!(default, blocks);
    assert!(
        shuffled < in_sample * 1.01,
        "shuffled {shuffled} in-sample {in_sample}"
    );
    assert!(
        blocks > shuffled * 1.03,
        "blocks {blocks} shuffled {shuffled}"
    );
}
