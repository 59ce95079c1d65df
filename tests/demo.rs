//! End-to-end: `fluxcal demo` reproduces the paper's experiment in size.

use std::process::Command;

#[test]
fn demo_json_has_both_groups_at_the_papers_sizes_and_writes_figures() {
    let d = std::env::temp_dir().join(format!("fluxcal-test-demo-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_fluxcal"))
        .current_dir(&d)
        .args(["demo", "--json", "--out", "figs"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let groups = v["groups"].as_array().unwrap();
    assert_eq!(groups.len(), 2);
    for (g, name, n) in [(&groups[0], "symmetric", 36), (&groups[1], "random", 500)] {
        assert_eq!(g["name"], name);
        assert_eq!(g["n"], n);
        let f = |k: &str| {
            g[k].as_f64()
                .unwrap_or_else(|| panic!("{k} missing in {g}"))
        };
        let ratio = f("rms_poly3") / f("rms_linear");
        assert!(
            (0.22..0.47).contains(&ratio),
            "{name}: poly3/linear {ratio}"
        );
        assert!((1050.0..1900.0).contains(&f("rms_raw")), "{g}");
        assert!((135.0..225.0).contains(&f("rms_linear")), "{g}");
        assert!(f("rms_poly3_holdout") > f("rms_poly3"), "{g}");
        assert!(f("rms_linear_holdout") > f("rms_poly3_holdout"), "{g}");
    }
    assert_eq!(groups[0]["paper"]["rms_raw"], 1725.059);
    assert_eq!(groups[1]["paper"]["rms_linear"], 171.814);
    let figs = v["figures"].as_array().unwrap();
    assert_eq!(figs.len(), 4);
    for f in figs {
        let svg = std::fs::read_to_string(d.join(f.as_str().unwrap())).unwrap();
        assert!(svg.contains("measurement number") && svg.contains("(nT)"));
    }
    // The human-readable form prints the table beside the paper's figures.
    let o = Command::new(env!("CARGO_BIN_EXE_fluxcal"))
        .current_dir(&d)
        .args(["demo", "--out", "figs"])
        .output()
        .unwrap();
    let text = String::from_utf8(o.stdout).unwrap();
    for s in [
        "1725.059",
        "198.855",
        "68.152",
        "holdout",
        "Table I",
        "fig7_random_poly3.svg",
    ] {
        assert!(text.contains(s), "missing '{s}' in\n{text}");
    }
}
