//! End-to-end: `fluxcal demo` reproduces the paper's experiment in size.

use crate::common;
use common::{bin, fresh_dir, json, ok};

#[test]
fn demo_json_has_both_groups_at_the_papers_sizes_and_writes_figures() {
    let d = fresh_dir("demo");
    let v = json(&ok(bin()
        .current_dir(&d)
        .args(["demo", "--json", "--out", "figs"])));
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
        // Temperature terms cannot raise the in-sample RMS; the holdout is
        // scored at its own temperatures.
        assert!(f("rms_poly3_temp") <= f("rms_poly3") * (1.0 + 1e-9), "{g}");
        assert!(f("rms_poly3_temp_holdout").is_finite(), "{g}");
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
    let o = ok(bin().current_dir(&d).args(["demo", "--out", "figs"]));
    let text = String::from_utf8(o.stdout).unwrap();
    for s in [
        "1725.059",
        "198.855",
        "68.152",
        "holdout",
        "poly3+T",
        "temperature terms, random",
        "Table I",
        "fig7_random_poly3.svg",
    ] {
        assert!(text.contains(s), "missing '{s}' in\n{text}");
    }
}
