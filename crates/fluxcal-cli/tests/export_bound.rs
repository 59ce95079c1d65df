//! Issue 30, class 7: an f32 export meets the bound it states. A drift
//! calibration (a simulated thermal ramp, `fit --temp-col T`) exported in
//! single precision, compiled with gcc and run on its own fit data and on
//! temperatures outside the fitted range, stays within the header's
//! "at most" of `fluxcal apply` on every row. (The header used to state the
//! largest error on sampled readings: 9.897e-3 nT here, against 1.117e-2
//! on the fit data.)

use crate::common;

use common::{bin, compile, fresh_dir, need, ok, with_stdin};
use std::path::Path;
use std::process::Command;

fn p(path: &Path) -> &str {
    path.to_str().unwrap()
}

/// The first number after `key` in `text`.
fn number_after(text: &str, key: &str) -> f64 {
    text.split(key)
        .nth(1)
        .and_then(|s| s.split([' ', ')', ',', '\n']).next())
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("no number after '{key}' in:\n{text}"))
}

#[test]
fn f32_export_of_a_drift_calibration_meets_its_stated_bound() {
    need("gcc");
    let d = fresh_dir("export_bound/drift");
    let input = d.join("warm.csv");
    ok(bin().args([
        "simulate",
        "--strategy",
        "random",
        "-n",
        "4000",
        "--temp-range",
        "20,40",
        "--seed",
        "3",
        "-o",
        p(&input),
    ]));
    let cal = d.join("cal.json");
    ok(bin().args([
        "fit",
        p(&input),
        "--model",
        "poly3",
        "--temp-col",
        "T",
        "-o",
        p(&cal),
    ]));
    // The fit data, and every 9th row again 30 K beyond each end of the
    // fitted range (clamped by the code and by apply).
    let text = std::fs::read_to_string(&input).unwrap();
    let mut check = String::from("t,x,y,z,f,T\n");
    for (k, line) in text.lines().skip(1).enumerate() {
        check.push_str(line);
        check.push('\n');
        if k % 9 == 0 {
            let f: Vec<&str> = line.split(',').collect();
            for t in ["-10", "70"] {
                check.push_str(&format!(
                    "{},{},{},{},{},{t}\n",
                    f[0], f[1], f[2], f[3], f[4]
                ));
            }
        }
    }
    let check_path = d.join("check.csv");
    std::fs::write(&check_path, &check).unwrap();
    let applied = d.join("applied.csv");
    ok(bin().args(["apply", p(&cal), p(&check_path), "-o", p(&applied)]));

    let h = String::from_utf8(
        ok(bin().args([
            "export",
            p(&cal),
            "--lang",
            "c",
            "--name",
            "mag",
            "--precision",
            "f32",
        ]))
        .stdout,
    )
    .unwrap();
    let bound = number_after(&h, "|B_f32 - B| is at most ");
    let measured = number_after(&h, "largest ");
    assert!(measured <= bound, "{h}");
    std::fs::write(d.join("mag.h"), &h).unwrap();
    std::fs::write(
        d.join("main.c"),
        "#include <stdio.h>\n#include \"mag.h\"\nint main(void)\n{\n    float m[3], t, b[3];\n    while (scanf(\"%f %f %f %f\", &m[0], &m[1], &m[2], &t) == 4) {\n        mag_apply(m, t, b);\n        printf(\"%.9g %.9g %.9g\\n\", (double)b[0], (double)b[1], (double)b[2]);\n    }\n    return 0;\n}\n",
    )
    .unwrap();
    let exe = d.join("c_f32");
    compile(
        Command::new("gcc")
            .args(["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-o"])
            .arg(&exe)
            .arg(d.join("main.c")),
    );
    let rows: String = check
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            format!("{} {} {} {}\n", f[1], f[2], f[3], f[5])
        })
        .collect();
    let out = with_stdin(&mut Command::new(&exe), rows.as_bytes());
    assert!(out.status.success());
    let got = String::from_utf8(out.stdout).unwrap();
    let want = std::fs::read_to_string(&applied).unwrap();
    // apply's columns: t, x, y, z, f, T, b.
    let mut worst = 0.0f64;
    let mut n = 0;
    for (g, w) in got.lines().zip(want.lines().skip(1)) {
        let g: Vec<f64> = g.split(' ').map(|x| x.parse().unwrap()).collect();
        let w: Vec<f64> = w.split(',').map(|x| x.parse().unwrap()).collect();
        let e = ((g[0] - w[1]).powi(2) + (g[1] - w[2]).powi(2) + (g[2] - w[3]).powi(2)).sqrt();
        worst = worst.max(e);
        n += 1;
    }
    assert_eq!(n, check.lines().count() - 1);
    eprintln!("f32 export vs apply on {n} rows: largest {worst:.4e}, stated bound {bound:.4e}, measured in the header {measured:.4e}");
    assert!(worst > 0.0, "f32 is not f64: the error is real");
    assert!(
        worst <= bound,
        "largest {worst} above the stated bound {bound}"
    );
    // A bound, not a wild one: within 20 times the error seen.
    assert!(bound < 20.0 * worst, "bound {bound} vs {worst}");
}
