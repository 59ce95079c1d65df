//! `simulate --temp-range` (a temperature column for the turntable
//! strategies), `fit --temp-col T` on it, and the C and Rust exports of the
//! drift calibration against `fluxcal apply`.

use crate::common;

use common::{bin, compile, exported_and_applied, fresh_dir, json, need, ok, with_stdin};
use std::path::Path;
use std::process::Command;

fn p(path: &Path) -> &str {
    path.to_str().unwrap()
}

fn run(args: &[&str]) -> String {
    String::from_utf8(ok(bin().args(args)).stdout).unwrap()
}

#[test]
fn default_simulation_is_unchanged_and_temp_range_adds_a_column() {
    let d = fresh_dir("drift_sim_export/columns");
    let plain = run(&[
        "simulate",
        "--strategy",
        "random",
        "-n",
        "50",
        "--seed",
        "4",
    ]);
    assert!(plain.starts_with("t,x,y,z,f\n"), "{plain}");
    let warm = run(&[
        "simulate",
        "--strategy",
        "random",
        "-n",
        "50",
        "--seed",
        "4",
        "--temp-range",
        "20,40",
    ]);
    assert!(warm.starts_with("t,x,y,z,f,T\n"), "{warm}");
    // Same times and reference; the readings differ only by the drift.
    for (a, b) in plain.lines().zip(warm.lines()).skip(1) {
        let a: Vec<&str> = a.split(',').collect();
        let b: Vec<&str> = b.split(',').collect();
        assert_eq!((a[0], a[4]), (b[0], b[4]));
        assert_eq!(b.len(), 6);
    }
    let sym = run(&["simulate", "--temp-range", "10,30"]);
    assert!(sym.starts_with("t,x,y,z,f,T\n"));
    assert_eq!(sym.lines().count(), 37);
    let raw = run(&["simulate", "--raw", "--dwell", "1", "--temp-range", "10,30"]);
    assert!(raw.starts_with("t,position,x,y,z,f,T\n"));
    let out = bin()
        .args(["simulate", "--temp-range", "20"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--temp-range"));
    let out = bin()
        .args(["simulate", "--strategy", "coil", "--temp-range", "20,40"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--thermal"));
    let _ = d;
}

/// Largest difference of the `x y z` lines printed by exported code from
/// the calibrated columns of `apply`'s output, relative to `|B|`.
fn worst(exported: &str, applied: &str) -> f64 {
    // apply's columns: t, x, y, z, f, T, b.
    exported_and_applied(exported, applied)
        .iter()
        .flat_map(|(g, w)| (0..3).map(move |i| (g[i] - w[1 + i]).abs() / w[6]))
        .fold(0.0, f64::max)
}

#[test]
fn drift_fit_on_simulated_ramp_and_its_exports_match_apply() {
    let d = fresh_dir("drift_sim_export/export");
    let input = d.join("warm.csv");
    ok(bin().args([
        "simulate",
        "--strategy",
        "random",
        "-n",
        "20000",
        "--seed",
        "3",
        "--temp-range",
        "20,40",
        "-o",
        p(&input),
    ]));
    let cal = d.join("cal.json");
    let out = ok(bin().args([
        "fit",
        p(&input),
        "--model",
        "poly3",
        "--temp-col",
        "T",
        "--json",
        "-o",
        p(&cal),
    ]));
    let j = json(&out);
    let text = serde_json::to_string(&j).unwrap();
    assert!(text.contains("\"T\""), "{text}");
    // The MAG3300's offset drift (15, -12, 18 nT/K) is recovered to 1 nT/K.
    let file: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&cal).unwrap()).unwrap();
    let d_off = &file["covariates"][0]["coefficients"]["offset"];
    for (i, want) in [15.0, -12.0, 18.0].iter().enumerate() {
        let got = d_off[i][0].as_f64().unwrap();
        assert!((got - want).abs() < 1.0, "axis {i}: {got} vs {want}");
    }

    // Rows inside and outside the fitted range (clamped by both).
    let csv = std::fs::read_to_string(&input).unwrap();
    let mut check = String::from("t,x,y,z,f,T\n");
    for (k, line) in csv.lines().skip(1).step_by(97).enumerate() {
        let mut f: Vec<String> = line.split(',').map(String::from).collect();
        match k % 7 {
            0 => f[5] = "-40".into(),
            1 => f[5] = "95.5".into(),
            _ => {}
        }
        check.push_str(&f.join(","));
        check.push('\n');
    }
    let check_path = d.join("check.csv");
    std::fs::write(&check_path, &check).unwrap();
    let applied = d.join("applied.csv");
    ok(bin().args(["apply", p(&cal), p(&check_path), "-o", p(&applied)]));
    let applied = std::fs::read_to_string(&applied).unwrap();
    let rows: String = check
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            format!("{} {} {} {}\n", f[1], f[2], f[3], f[5])
        })
        .collect();

    let c_code = run(&["export", p(&cal), "--lang", "c", "--name", "mag"]);
    assert!(!c_code.contains("#include"));
    assert!(c_code.contains("void mag_apply(const double m[3], double temperature, double b[3])"));
    let r_code = run(&["export", p(&cal), "--lang", "rust"]);
    assert!(r_code.contains("pub fn fluxcal_apply(m: [f64; 3], temperature: f64) -> [f64; 3]"));
    need("gcc");
    need("rustc");
    let c_main = format!(
        "{c_code}\n#include <stdio.h>\nint main(void)\n{{\n    double m[3], t, b[3];\n    while (scanf(\"%lf %lf %lf %lf\", &m[0], &m[1], &m[2], &t) == 4) {{\n        mag_apply(m, t, b);\n        printf(\"%.17g %.17g %.17g\\n\", b[0], b[1], b[2]);\n    }}\n    return 0;\n}}\n"
    );
    std::fs::write(d.join("main.c"), c_main).unwrap();
    compile(
        Command::new("gcc")
            .args(["-std=c99", "-O2", "-Wall", "-Werror", "-o"])
            .arg(d.join("c_apply"))
            .arg(d.join("main.c")),
    );
    let out = with_stdin(&mut Command::new(d.join("c_apply")), rows.as_bytes());
    let c_worst = worst(&String::from_utf8(out.stdout).unwrap(), &applied);
    let rs_main = format!(
        "{r_code}\nfn main() {{\n    use std::io::BufRead;\n    for line in std::io::stdin().lock().lines() {{\n        let v: Vec<f64> = line.unwrap().split_whitespace().map(|x| x.parse().unwrap()).collect();\n        let b = fluxcal_apply([v[0], v[1], v[2]], v[3]);\n        println!(\"{{:?}} {{:?}} {{:?}}\", b[0], b[1], b[2]);\n    }}\n}}\n"
    );
    std::fs::write(d.join("main.rs"), rs_main).unwrap();
    compile(
        Command::new("rustc")
            .args(["--edition", "2021", "-O", "-D", "warnings", "-o"])
            .arg(d.join("rs_apply"))
            .arg(d.join("main.rs")),
    );
    let out = with_stdin(&mut Command::new(d.join("rs_apply")), rows.as_bytes());
    let r_worst = worst(&String::from_utf8(out.stdout).unwrap(), &applied);
    eprintln!("exported vs apply, relative: C {c_worst:e}, Rust {r_worst:e}");
    assert!(
        c_worst <= 1e-9 && r_worst <= 1e-9,
        "C {c_worst}, Rust {r_worst}"
    );
}

/// The library names its options in the export's refusals (`precision`,
/// `temp_terms`); the program shows them as its flags, in the words it
/// has always printed.
#[test]
fn export_refusals_name_the_flags() {
    let d = fresh_dir("drift_sim_export/refusals");
    let input = d.join("warm.csv");
    ok(bin().args([
        "simulate",
        "--strategy",
        "random",
        "-n",
        "3000",
        "--seed",
        "3",
        "--temp-range",
        "20,40",
        "-o",
        p(&input),
    ]));
    let angles = d.join("angles.json");
    ok(bin().args([
        "fit",
        p(&input),
        "--model",
        "linear",
        "--temp-col",
        "T",
        "--temp-terms",
        "offset,scale,angles",
        "-o",
        p(&angles),
    ]));
    let refused = |args: &[&str]| {
        let out = bin().args(args).output().unwrap();
        assert_eq!(out.status.code(), Some(1), "{out:?}");
        assert!(out.stdout.is_empty());
        String::from_utf8(out.stderr).unwrap()
    };
    let e = refused(&["export", p(&angles), "--lang", "c"]);
    assert!(
        e.contains("the export writes offset and scale drifts only; refit with --temp-terms offset,scale (or --time-terms) to export it"),
        "{e}"
    );
    assert!(!e.contains('`'), "{e}");

    let plain = d.join("plain.json");
    ok(bin().args(["fit", p(&input), "--model", "linear", "-o", p(&plain)]));
    let mut file: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&plain).unwrap()).unwrap();
    file["params"]["offset"][0] = serde_json::json!(1e39);
    let big = d.join("big.json");
    std::fs::write(&big, serde_json::to_string(&file).unwrap()).unwrap();
    let e = refused(&["export", p(&big), "--lang", "rust", "--precision", "f32"]);
    assert!(
        e.contains("the constant 1e39 is outside the f32 range; use --precision f64"),
        "{e}"
    );
    assert!(!e.contains('`'), "{e}");
    // In double precision the same file exports.
    let code = run(&["export", p(&big), "--lang", "rust"]);
    assert!(code.contains("1e39"), "{code}");
}
