//! The calibration file's input layout (issue 16 item 5): `fit` records
//! the columns, the reference and the preamble lines, and `apply`, `eval`
//! and `report` read their input the same way unless the options say
//! otherwise; and the firmware export (item 6): a C header that two
//! translation units include under strict warnings, and its f32 variant.

use crate::common;
use common::{bin, compile, exported_and_applied, fresh_dir, need};

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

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

fn fails(args: &[&str]) -> String {
    let out = run(args);
    assert!(!out.status.success(), "fluxcal {args:?} succeeded");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn json(s: &str) -> serde_json::Value {
    serde_json::from_str(s.trim()).unwrap_or_else(|e| panic!("not JSON ({e}): {s}"))
}

/// Two figures equal to rounding (the fit and eval sum in different orders).
fn close(a: &serde_json::Value, b: &serde_json::Value) {
    let (a, b) = (a.as_f64().unwrap(), b.as_f64().unwrap());
    assert!((a - b).abs() <= 1e-12 * a.abs().max(b.abs()), "{a} vs {b}");
}

fn p(path: &Path) -> &str {
    path.to_str().unwrap()
}

fn broad() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/data/broad_myon_rotation/01_slow_rotation_mag_every10.csv")
}

const BROAD_COLS: &str = "mag_x_uT,mag_y_uT,mag_z_uT";

#[test]
fn broad_calibration_is_applied_evaluated_and_reported_without_repeating_its_layout() {
    let d = fresh_dir("layout/broad");
    let input = broad();
    let cal = d.join("broad.json");
    let fit = [
        "fit",
        p(&input),
        "--cols",
        BROAD_COLS,
        "--field",
        "43.1",
        "--units",
        "uT",
        "--model",
        "linear",
        "-o",
        p(&cal),
        "--json",
    ];
    let (fit_out, _) = ok(&fit);
    let file = json(&std::fs::read_to_string(&cal).unwrap());
    assert_eq!(
        file["layout"],
        serde_json::json!({"columns": ["mag_x_uT", "mag_y_uT", "mag_z_uT"], "field": 43.1})
    );
    // apply: the file's columns, the same bytes as with --cols repeated.
    let (a, b) = (d.join("a.csv"), d.join("b.csv"));
    ok(&["apply", p(&cal), p(&input), "-o", p(&a)]);
    ok(&[
        "apply",
        p(&cal),
        p(&input),
        "--cols",
        BROAD_COLS,
        "-o",
        p(&b),
    ]);
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
    // eval: the file's columns and constant field reproduce the fit's RMS.
    let (ev, se) = ok(&["eval", p(&cal), p(&input), "--json"]);
    assert!(
        !se.contains("implausible"),
        "the file's unit (uT) is used: {se}"
    );
    let (ev, fit_out) = (json(&ev), json(&fit_out));
    close(&ev["rms_after"], &fit_out["rms_after"]);
    close(&ev["rms_before"], &fit_out["rms_before"]);
    // Options still win: another constant field changes the figures.
    let (ev2, _) = ok(&["eval", p(&cal), p(&input), "--field", "45", "--json"]);
    assert_ne!(json(&ev2)["rms_before"], ev["rms_before"]);
    // A column that does not exist is still an error naming it.
    let se = fails(&["eval", p(&cal), p(&input), "--cols", "x,y,z"]);
    assert!(se.contains("column 'x'"), "{se}");
    // report without --cols or --field.
    let (rep, _) = ok(&[
        "report",
        p(&cal),
        p(&input),
        "--out",
        p(&d.join("rep")),
        "--json",
    ]);
    close(&json(&rep)["rms_after"], &fit_out["rms_after"]);
}

/// A simulated recording with a two-line preamble and renamed columns.
fn preamble_file(d: &Path) -> PathBuf {
    let raw = d.join("raw.csv");
    ok(&[
        "simulate",
        "--strategy",
        "random",
        "-n",
        "800",
        "--seed",
        "11",
        "-o",
        p(&raw),
    ]);
    let text = std::fs::read_to_string(&raw).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("t,x,y,z,f"));
    let mut out = String::from("logger v2\nrate,10 Hz\ntime,bx,by,bz,proton\n");
    for l in lines {
        out.push_str(l);
        out.push('\n');
    }
    let path = d.join("log.csv");
    std::fs::write(&path, out).unwrap();
    path
}

#[test]
fn reference_column_and_preamble_are_remembered() {
    let d = fresh_dir("layout/sim");
    let input = preamble_file(&d);
    let cal = d.join("cal.json");
    let (fit, _) = ok(&[
        "fit",
        p(&input),
        "--skip-lines",
        "2",
        "--cols",
        "bx,by,bz",
        "--ref-col",
        "proton",
        "--model",
        "poly3",
        "-o",
        p(&cal),
        "--json",
    ]);
    let fit = json(&fit);
    let file = json(&std::fs::read_to_string(&cal).unwrap());
    assert_eq!(
        file["layout"],
        serde_json::json!({"columns": ["bx", "by", "bz"], "reference_column": "proton", "skip_lines": 2})
    );
    let (ev, _) = ok(&["eval", p(&cal), p(&input), "--json"]);
    let ev = json(&ev);
    assert_eq!(ev["n"], 800);
    close(&ev["rms_after"], &fit["rms_after"]);
    // The calibrated file starts at the header (the preamble is not copied).
    let out = d.join("out.csv");
    ok(&["apply", p(&cal), p(&input), "-o", p(&out)]);
    let applied = std::fs::read_to_string(&out).unwrap();
    assert!(
        applied.starts_with("time,bx,by,bz,proton,b\n"),
        "{applied:.80}"
    );
    assert_eq!(applied.lines().count(), 801);
    // --skip-lines 0 given: the preamble's first line is the header.
    let se = fails(&[
        "apply",
        p(&cal),
        p(&input),
        "--skip-lines",
        "0",
        "-o",
        p(&out),
    ]);
    assert!(se.contains("column 'bx'"), "{se}");
}

#[test]
fn files_without_a_layout_keep_the_defaults_and_bad_layouts_are_refused() {
    let d = fresh_dir("layout/old");
    let input = preamble_file(&d);
    let cal = d.join("cal.json");
    ok(&[
        "fit",
        p(&input),
        "--skip-lines",
        "2",
        "--cols",
        "bx,by,bz",
        "--ref-col",
        "proton",
        "--model",
        "linear",
        "-o",
        p(&cal),
    ]);
    let mut file = json(&std::fs::read_to_string(&cal).unwrap());
    // A file written before the layout was recorded: the defaults (x,y,z,
    // f, no preamble) as before.
    let old = d.join("old.json");
    file.as_object_mut().unwrap().remove("layout");
    std::fs::write(&old, serde_json::to_string_pretty(&file).unwrap()).unwrap();
    let se = fails(&["eval", p(&old), p(&input)]);
    assert!(se.contains("column 'x'"), "{se}");
    let (ev, _) = ok(&[
        "eval",
        p(&old),
        p(&input),
        "--skip-lines",
        "2",
        "--cols",
        "bx,by,bz",
        "--ref-col",
        "proton",
    ]);
    assert!(ev.contains("on 800 samples"), "{ev}");
    // Two references in one layout, or a repeated column, are refused.
    let bad = d.join("bad.json");
    for (key, value) in [
        ("field", serde_json::json!(1.0)),
        ("columns", serde_json::json!(["bx", "bx", "bz"])),
    ] {
        let mut f = json(&std::fs::read_to_string(&cal).unwrap());
        f["layout"][key] = value;
        std::fs::write(&bad, serde_json::to_string_pretty(&f).unwrap()).unwrap();
        let se = fails(&["eval", p(&bad), p(&input)]);
        assert!(se.contains("layout"), "{se}");
    }
}

/// The largest `|B_exported - B_apply| / |B_apply|` over the rows of
/// `applied` (columns t,x,y,z,f,b) and the `x y z` lines of `exported`.
fn worst_relative(exported: &str, applied: &Path) -> f64 {
    let text = std::fs::read_to_string(applied).unwrap();
    exported_and_applied(exported, &text)
        .iter()
        .map(|(g, w)| {
            ((g[0] - w[1]).powi(2) + (g[1] - w[2]).powi(2) + (g[2] - w[3]).powi(2)).sqrt() / w[5]
        })
        .fold(0.0, f64::max)
}

#[test]
fn c_header_is_included_by_two_units_and_f32_error_is_as_stated() {
    need("gcc");
    need("rustc");
    let d = fresh_dir("layout/export");
    let input = d.join("rnd.csv");
    ok(&[
        "simulate",
        "--strategy",
        "random",
        "-n",
        "1000",
        "--seed",
        "5",
        "-o",
        p(&input),
    ]);
    let cal = d.join("p3.json");
    ok(&["fit", p(&input), "--model", "poly3", "-o", p(&cal)]);
    let applied = d.join("applied.csv");
    ok(&["apply", p(&cal), p(&input), "-o", p(&applied)]);
    let rows: String = std::fs::read_to_string(&input)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split(',').skip(1).take(3).collect::<Vec<_>>().join(" ") + "\n")
        .collect();
    for (precision, ty, fmt, limit) in [
        ("f64", "double", "%lf", 1e-12),
        ("f32", "float", "%f", 1e-6),
    ] {
        let (h, _) = ok(&[
            "export",
            p(&cal),
            "--lang",
            "c",
            "--name",
            "mag",
            "--precision",
            precision,
        ]);
        assert!(h.contains("#ifndef MAG_CALIBRATION_H\n#define MAG_CALIBRATION_H\n"));
        assert!(h.trim_end().ends_with("#endif /* MAG_CALIBRATION_H */"));
        assert!(h.contains(&format!(
            "static inline void mag_apply(const {ty} m[3], {ty} b[3])"
        )));
        assert_eq!(h.contains("Single precision"), precision == "f32", "{h}");
        std::fs::write(d.join("mag.h"), &h).unwrap();
        // Two translation units include the header (one twice) and link.
        std::fs::write(
            d.join("unit.c"),
            format!("#include \"mag.h\"\nvoid unit_apply(const {ty} m[3], {ty} b[3]);\nvoid unit_apply(const {ty} m[3], {ty} b[3])\n{{\n    mag_apply(m, b);\n}}\n"),
        )
        .unwrap();
        std::fs::write(
            d.join("main.c"),
            format!("#include <stdio.h>\n#include \"mag.h\"\n#include \"mag.h\"\nvoid unit_apply(const {ty} m[3], {ty} b[3]);\nint main(void)\n{{\n    {ty} m[3], b[3], c[3];\n    while (scanf(\"{fmt} {fmt} {fmt}\", &m[0], &m[1], &m[2]) == 3) {{\n        unit_apply(m, b);\n        mag_apply(m, c);\n        if (b[0] != c[0] || b[1] != c[1] || b[2] != c[2]) return 1;\n        printf(\"%.17g %.17g %.17g\\n\", (double)b[0], (double)b[1], (double)b[2]);\n    }}\n    return 0;\n}}\n"),
        )
        .unwrap();
        let exe = d.join(format!("c_{precision}"));
        compile(
            Command::new("gcc")
                .args([
                    "-std=c99",
                    "-O2",
                    "-Wall",
                    "-Wextra",
                    "-Wmissing-prototypes",
                    "-Werror",
                    "-o",
                ])
                .arg(&exe)
                .arg(d.join("main.c"))
                .arg(d.join("unit.c")),
        );
        let out = common::with_stdin(&mut Command::new(&exe), rows.as_bytes());
        assert!(out.status.success());
        let worst = worst_relative(&String::from_utf8(out.stdout).unwrap(), &applied);
        assert!(worst <= limit, "{precision}: relative error {worst}");
        if precision == "f32" {
            // f32 is not f64: the error is real, and of the size stated.
            assert!(worst > 1e-9, "{worst}");
            let stated: f64 = h
                .split("at most ")
                .nth(2)
                .and_then(|s| s.split(' ').next())
                .and_then(|s| s.parse().ok())
                .unwrap_or_else(|| panic!("no relative error stated:\n{h}"));
            assert!(
                worst <= 4.0 * stated && stated <= 1e-6,
                "measured {worst}, stated {stated}"
            );
        }
    }
    // Rust f32 compiles without warnings and gives the C f32 numbers' size
    // of error.
    let (rs, _) = ok(&["export", p(&cal), "--lang", "rust", "--precision", "f32"]);
    assert!(
        rs.contains("pub fn fluxcal_apply(m: [f32; 3]) -> [f32; 3]"),
        "{rs}"
    );
    let main = format!(
        "{rs}\nfn main() {{\n    use std::io::BufRead;\n    for line in std::io::stdin().lock().lines() {{\n        let v: Vec<f32> = line.unwrap().split_whitespace().map(|x| x.parse().unwrap()).collect();\n        let b = fluxcal_apply([v[0], v[1], v[2]]);\n        println!(\"{{}} {{}} {{}}\", b[0] as f64, b[1] as f64, b[2] as f64);\n    }}\n}}\n"
    );
    std::fs::write(d.join("main.rs"), main).unwrap();
    let exe = d.join("rs_f32");
    compile(
        Command::new("rustc")
            .args(["--edition", "2021", "-O", "-D", "warnings", "-o"])
            .arg(&exe)
            .arg(d.join("main.rs")),
    );
    let out = common::with_stdin(&mut Command::new(&exe), rows.as_bytes());
    assert!(out.status.success());
    let worst = worst_relative(&String::from_utf8(out.stdout).unwrap(), &applied);
    assert!(worst <= 1e-6 && worst > 1e-9, "{worst}");
}

/// The count in `fluxcal: warning: N of the ...` lines about directions.
fn directions_warned(stderr: &str) -> Option<u64> {
    stderr
        .lines()
        .find(|l| l.contains("point in directions the fit never saw"))
        .map(|l| {
            l.trim_start_matches("fluxcal: warning: ")
                .split(' ')
                .next()
                .unwrap()
                .parse()
                .unwrap()
        })
}

#[test]
fn apply_warns_about_directions_the_fit_never_saw_as_eval_does() {
    let d = fresh_dir("layout/outside");
    let all = d.join("all.csv");
    ok(&[
        "simulate",
        "--strategy",
        "random",
        "-n",
        "2000",
        "--seed",
        "7",
        "-o",
        p(&all),
    ]);
    // The first 200 samples of a random rotation: part of the sphere.
    let text = std::fs::read_to_string(&all).unwrap();
    let part = d.join("part.csv");
    std::fs::write(
        &part,
        text.lines().take(201).collect::<Vec<_>>().join("\n") + "\n",
    )
    .unwrap();
    let (cal, full) = (d.join("part.json"), d.join("full.json"));
    ok(&["fit", p(&part), "--model", "linear", "-o", p(&cal)]);
    ok(&["fit", p(&all), "--model", "linear", "-o", p(&full)]);
    let out = d.join("out.csv");
    let (_, apply_err) = ok(&["apply", p(&cal), p(&all), "-o", p(&out)]);
    let (ev, eval_err) = ok(&["eval", p(&cal), p(&all), "--json"]);
    let counted = json(&ev)["outside_directions"].as_u64().unwrap();
    assert!(counted > 100, "{counted}");
    assert_eq!(directions_warned(&apply_err), Some(counted), "{apply_err}");
    assert_eq!(directions_warned(&eval_err), Some(counted), "{eval_err}");
    // The same count on the csv-crate path (a quoted field sends the
    // rows after it there) and on standard output.
    let quoted = d.join("quoted.csv");
    let mut q = String::new();
    for (i, l) in text.lines().enumerate() {
        q.push_str(&if i == 1 {
            format!("\"{l}").replacen(',', "\",", 1)
        } else {
            l.to_string()
        });
        q.push('\n');
    }
    std::fs::write(&quoted, q).unwrap();
    let (_, quoted_err) = ok(&["apply", p(&cal), p(&quoted), "-o", "-"]);
    assert_eq!(
        directions_warned(&quoted_err),
        Some(counted),
        "{quoted_err}"
    );
    // The samples' own fit saw every direction: no warning.
    let (_, se) = ok(&["apply", p(&full), p(&all), "-o", p(&out)]);
    assert!(!se.contains("warning"), "{se}");
}

#[test]
fn apply_digits_rounds_the_calibrated_columns_only() {
    let d = fresh_dir("layout/digits");
    let input = d.join("rnd.csv");
    ok(&[
        "simulate",
        "--strategy",
        "random",
        "-n",
        "300",
        "--seed",
        "3",
        "-o",
        p(&input),
    ]);
    let cal = d.join("cal.json");
    ok(&["fit", p(&input), "--model", "linear", "-o", p(&cal)]);
    let (full, short) = (d.join("full.csv"), d.join("short.csv"));
    ok(&["apply", p(&cal), p(&input), "-o", p(&full)]);
    ok(&[
        "apply",
        p(&cal),
        p(&input),
        "-o",
        p(&short),
        "--digits",
        "3",
    ]);
    let (a, b) = (
        std::fs::read_to_string(&full).unwrap(),
        std::fs::read_to_string(&short).unwrap(),
    );
    assert!(b.len() < a.len());
    for (la, lb) in a.lines().zip(b.lines()).skip(1) {
        let (fa, fb): (Vec<&str>, Vec<&str>) = (la.split(',').collect(), lb.split(',').collect());
        assert_eq!(fa[0], fb[0], "the time column passes through");
        assert_eq!(fa[4], fb[4], "the reference column passes through");
        for k in [1, 2, 3, 5] {
            let (x, y): (f64, f64) = (fa[k].parse().unwrap(), fb[k].parse().unwrap());
            assert_eq!(fb[k].split('.').nth(1).map(str::len), Some(3), "{lb}");
            assert!((x - y).abs() <= 0.0005 + 1e-9, "{x} vs {y}");
        }
    }
    let out = run(&[
        "apply",
        p(&cal),
        p(&input),
        "-o",
        p(&short),
        "--digits",
        "18",
    ]);
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn simulate_refuses_step_without_a_turntable() {
    let d = fresh_dir("layout/step");
    let out = run(&[
        "simulate",
        "--strategy",
        "random",
        "--step",
        "30",
        "-o",
        p(&d.join("x.csv")),
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--step"));
    ok(&["simulate", "--step", "30", "-o", p(&d.join("y.csv"))]);
}

/// A 600-sample random rotation warming from 20 to 40 °C in `d`
/// (`warm.csv`) and its linear fit with a temperature drift (`cal.json`).
fn warm_calibration(d: &Path) -> (PathBuf, PathBuf) {
    let warm = d.join("warm.csv");
    let cal = d.join("cal.json");
    ok(&[
        "simulate",
        "--strategy",
        "random",
        "-n",
        "600",
        "--temp-range",
        "20,40",
        "-o",
        p(&warm),
    ]);
    ok(&[
        "fit",
        p(&warm),
        "--model",
        "linear",
        "--temp-col",
        "T",
        "-o",
        p(&cal),
    ]);
    (warm, cal)
}

/// A layout that reads one column as two things (a vector column as the
/// reference, a covariate as an axis), or names a site the World Magnetic
/// Model does not cover, is refused on read by every command, naming the
/// file and exiting 1 (not 2: the user named no option), before anything
/// is read or written.
#[test]
fn contradictory_layouts_are_refused_on_read_by_every_command() {
    let d = fresh_dir("layout/contradictory");
    let (warm, cal) = warm_calibration(&d);
    let bad = d.join("bad.json");
    let cases: [(&str, serde_json::Value, &str); 6] = [
        (
            "reference_column",
            serde_json::json!("x"),
            "layout.reference_column",
        ),
        (
            "columns",
            serde_json::json!(["x", "y", "f"]),
            "layout.reference_column",
        ),
        (
            "columns",
            serde_json::json!(["x", "y", "T"]),
            "covariates[].column",
        ),
        (
            "reference_column",
            serde_json::json!("T"),
            "covariates[].column",
        ),
        ("wmm", serde_json::json!("garbage"), "layout.wmm"),
        (
            "wmm",
            serde_json::json!("0,0,0,2099-01-01"),
            "model validity",
        ),
    ];
    for (key, value, word) in cases {
        let mut f = json(&std::fs::read_to_string(&cal).unwrap());
        if key == "wmm" {
            f["layout"]
                .as_object_mut()
                .unwrap()
                .remove("reference_column");
        }
        f["layout"][key] = value;
        std::fs::write(&bad, serde_json::to_string_pretty(&f).unwrap()).unwrap();
        let out_csv = d.join("o.csv");
        // A site outside the model's dates is found by the readers that
        // use the reference (apply does not).
        let rep = d.join("rep");
        let mut commands = vec![
            vec!["eval", p(&bad), p(&warm)],
            vec!["report", p(&bad), p(&warm), "--out", p(&rep)],
        ];
        if word != "model validity" {
            commands.push(vec!["apply", p(&bad), p(&warm), "-o", p(&out_csv)]);
        }
        for args in commands {
            let out = run(&args);
            let se = String::from_utf8_lossy(&out.stderr);
            assert_eq!(out.status.code(), Some(1), "{args:?}: {se}");
            let file = if word == "model validity" {
                "the calibration file's layout.wmm"
            } else {
                "bad.json"
            };
            assert!(se.contains(file) && se.contains(word), "{args:?}: {se}");
            assert!(!out_csv.exists() && !d.join("rep").exists());
        }
    }
    // A valid southern site (negative latitude) is adopted.
    let mut f = json(&std::fs::read_to_string(&cal).unwrap());
    f["layout"]
        .as_object_mut()
        .unwrap()
        .remove("reference_column");
    f["layout"]["wmm"] = serde_json::json!("-32.89,-68.84,750,2025-08-17");
    std::fs::write(&bad, serde_json::to_string_pretty(&f).unwrap()).unwrap();
    let (_, se) = ok(&["eval", p(&bad), p(&warm)]);
    assert!(
        se.contains("-32.8900°") && se.contains("from --wmm"),
        "{se}"
    );
}

/// A column the layout supplies that collides with an option names the
/// layout, not a flag the user did not give; and the file's covariate
/// columns collide with options like given ones (no `--cols x,y,T` that
/// reads the temperature as an axis).
#[test]
fn layout_and_covariate_columns_collide_with_options_by_name() {
    let d = fresh_dir("layout/collide");
    let (warm, cal) = warm_calibration(&d);
    let o = d.join("o.csv");
    for (args, words) in [
        (
            vec!["eval", p(&cal), p(&warm), "--temp-col", "x"],
            vec!["layout.columns", "--temp-col"],
        ),
        (
            vec!["apply", p(&cal), p(&warm), "--temp-col", "y", "-o", p(&o)],
            vec!["layout.columns", "--temp-col"],
        ),
        (
            vec!["apply", p(&cal), p(&warm), "--cols", "x,y,T", "-o", p(&o)],
            vec!["--cols", "covariate column"],
        ),
        (
            vec!["eval", p(&cal), p(&warm), "--ref-col", "T"],
            vec!["--ref-col", "covariate column"],
        ),
        (
            vec![
                "report",
                p(&cal),
                p(&warm),
                "--cols",
                "T,y,z",
                "--out",
                p(&d.join("rep")),
            ],
            vec!["--cols", "covariate column"],
        ),
        (
            vec!["apply", p(&cal), p(&warm), "--mag-col", "T", "-o", p(&o)],
            vec!["--mag-col", "covariate column"],
        ),
    ] {
        let out = run(&args);
        let se = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {se}");
        assert!(se.contains("column '"), "{args:?}: {se}");
        for w in words {
            assert!(se.contains(w), "{args:?}: no '{w}' in {se}");
        }
        assert!(!se.contains("by both --cols and --temp-col"), "{se}");
        assert!(!o.exists());
    }
}

/// The report of a calibration fitted to a vector reference reads that
/// reference from the layout (its magnitude is the scalar reference), as
/// eval does: no column `f` the user never named is needed.
#[test]
fn report_of_a_vector_calibration_uses_the_layouts_reference_columns() {
    let d = fresh_dir("layout/vector_report");
    let coil = d.join("coil.csv");
    let cal = d.join("cal.json");
    ok(&["simulate", "--strategy", "coil", "-o", p(&coil)]);
    ok(&["fit", p(&coil), "--ref-cols", "bx,by,bz", "-o", p(&cal)]);
    // The coil log without its scalar column f.
    let text = std::fs::read_to_string(&coil).unwrap();
    let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    let f = header.iter().position(|h| *h == "f").unwrap();
    let nof: String = text
        .lines()
        .map(|l| {
            let mut v: Vec<&str> = l.split(',').collect();
            v.remove(f);
            v.join(",") + "\n"
        })
        .collect();
    let input = d.join("nof.csv");
    std::fs::write(&input, nof).unwrap();
    let (ev, _) = ok(&["eval", p(&cal), p(&input), "--json"]);
    let (rep, _) = ok(&[
        "report",
        p(&cal),
        p(&input),
        "--out",
        p(&d.join("rep")),
        "--json",
    ]);
    let (ev, rep) = (json(&ev), json(&rep));
    close(&ev["rms_after"], &rep["rms_after"]);
    close(&ev["rms_before"], &rep["rms_before"]);
}
