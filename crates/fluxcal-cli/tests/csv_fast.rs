//! The block-parallel CSV fast path against the csv-crate path on inputs of
//! several 1 MiB blocks (the unit tests in `csv::fast_equivalence` use tiny
//! blocks): same samples to the bit, same line numbers, skipped rows and
//! errors (also after a skipped preamble), same `apply` bytes, whether the
//! fast path handles everything or hands over to the csv crate in a later
//! block; and standard input streams through the same path.

use crate::common;
use common::with_stdin;
use fluxcal::csv::{self, ReadOptions};
use fluxcal::model::Params;
use fluxcal::Samples as Table;
use std::path::{Path, PathBuf};
use std::process::Command;

fn dir(name: &str) -> PathBuf {
    common::fresh_dir(Path::new("csv_fast").join(name))
}

fn sensor() -> Params {
    Params {
        k: [vec![1.01, 2e-9], vec![0.98], vec![1.0, 0.0, 1e-13]],
        alpha_deg: 0.2,
        beta_deg: -0.1,
        gamma_deg: 0.3,
        offset: [120.0, -80.0, 45.0],
    }
}

/// A CSV of `n` rows (about 60 bytes each) with a time and a text column
/// around the readings; `edit(i, row)` may change row `i` (0-based).
fn big_csv(n: usize, eol: &str, edit: impl Fn(usize, String) -> String) -> Vec<u8> {
    let mut rng = fluxcal::sim::simulate::rng(5);
    let fields = fluxcal::sim::simulate::random_fields(n, 49_000.0, &mut rng);
    let s = fluxcal::sim::simulate::synthesize(&sensor(), &fields, 1.0, &mut rng);
    let mut t = format!("t,x,y,z,f,note{eol}");
    for (i, (m, f)) in s.m.iter().zip(&s.f).enumerate() {
        let row = format!(
            "{:.2},{:.3},{:.3},{:.3},{:.2},r{i}",
            i as f64 * 0.05,
            m[0],
            m[1],
            m[2],
            f
        );
        t.push_str(&edit(i, row));
        t.push_str(eol);
    }
    t.into_bytes()
}

fn bits(t: &Table) -> Vec<u64> {
    t.m.iter()
        .flatten()
        .chain(&t.f)
        .map(|v| v.to_bits())
        .collect()
}

/// Reads `text` (written to a file) both ways and applies it both ways;
/// asserts the same outcome; returns the fast path's table (or error).
fn both_ways(d: &Path, name: &str, text: &[u8], skip_bad: bool) -> Result<Table, String> {
    both_ways_skipping(d, name, text, skip_bad, 0)
}

/// [`both_ways`] with the first `skip_lines` lines skipped.
fn both_ways_skipping(
    d: &Path,
    name: &str,
    text: &[u8],
    skip_bad: bool,
    skip_lines: u64,
) -> Result<Table, String> {
    let input = d.join(format!("{name}.csv"));
    std::fs::write(&input, text).unwrap();
    let options = ReadOptions {
        skip_bad,
        skip_lines,
        ..ReadOptions::default()
    };
    let fast = csv::read_samples(&input, &options).map_err(|e| e.to_string());
    let file = std::fs::File::open(&input).unwrap();
    let exact_options = ReadOptions {
        exact: true,
        ..options.clone()
    };
    let exact = csv::read_samples(csv::Source::reader(file, &input), &exact_options)
        .map_err(|e| e.to_string());
    if let (Ok(a), Ok(b)) = (&fast, &exact) {
        assert_eq!(bits(a), bits(b), "{name}: values differ");
    }
    assert_eq!(fast, exact, "{name}: read");

    let options = csv::ApplyOptions {
        skip_bad,
        skip_lines,
        ..csv::ApplyOptions::default()
    };
    let (out_fast, out_exact) = (
        d.join(format!("{name}.fast")),
        d.join(format!("{name}.exact")),
    );
    let a = csv::apply(&sensor(), &input, &out_fast, &options).map_err(|e| e.to_string());
    let exact_options = csv::ApplyOptions {
        exact: true,
        ..options.clone()
    };
    let b = csv::apply(&sensor(), &input, &out_exact, &exact_options).map_err(|e| e.to_string());
    assert_eq!(a, b, "{name}: apply");
    if a.is_ok() {
        let (x, y) = (
            std::fs::read(&out_fast).unwrap(),
            std::fs::read(&out_exact).unwrap(),
        );
        assert!(x == y, "{name}: apply output differs");
    }
    fast
}

#[test]
fn several_blocks_match_the_csv_crate() {
    let d = dir("blocks");
    let n = 60_000; // ~3.6 MB: four blocks
    let plain = big_csv(n, "\n", |_, r| r);
    assert!(plain.len() > 3 << 20);
    let t = both_ways(&d, "plain", &plain, false).unwrap();
    assert_eq!(t.m.len(), n);
    assert_eq!(t.lines.first(), Some(&2));
    assert_eq!(t.lines.last(), Some(&(n as u64 + 1)));

    let crlf = big_csv(n, "\r\n", |_, r| r);
    assert_eq!(both_ways(&d, "crlf", &crlf, false).unwrap().m.len(), n);

    // Blank lines every 1000 rows shift the line numbers.
    let blanks = big_csv(
        n,
        "\n",
        |i, r| {
            if i % 1000 == 999 {
                format!("{r}\n")
            } else {
                r
            }
        },
    );
    let t = both_ways(&d, "blanks", &blanks, false).unwrap();
    // 59 blank lines come before the last row (the 60th follows it).
    assert_eq!(t.lines.last(), Some(&(n as u64 + 1 + 59)));

    // A quoted note in the fourth block: the csv crate takes over there.
    let quoted = big_csv(n, "\n", |i, r| {
        if i == 50_000 {
            r.replace(",r50000", ",\"r50000, quoted\"")
        } else {
            r
        }
    });
    assert_eq!(both_ways(&d, "quoted", &quoted, false).unwrap().m.len(), n);

    // Bad fields in several blocks: the first one is the error; with
    // --skip-bad all are listed, in order, with their lines.
    let bad = |i: usize, r: String| match i {
        100 | 20_000 | 45_000 => r.replacen(",", ",oops", 1),
        30_000 => r.replace(",r30000", ",r30000,extra"),
        _ => r,
    };
    let text = big_csv(n, "\n", bad);
    let err = both_ways(&d, "bad", &text, false).unwrap_err();
    assert!(err.contains(":102: column 'x'"), "{err}");
    let t = both_ways(&d, "bad_skip", &text, true).unwrap();
    let lines: Vec<u64> = t.skipped.iter().map(|s| s.line).collect();
    assert_eq!(lines, vec![102, 20_002, 30_002, 45_002]);
    assert_eq!(t.m.len(), n - 4);

    // After a preamble of three lines (a quote, a lone CR): the same rows
    // and problems, three lines later, also where the csv crate has taken
    // over (from the block of row 30 000's extra field on).
    let mut pre = b"device,\"QMC\r\nrate 50 Hz\rstart\n".to_vec();
    pre.extend_from_slice(&text);
    let alone = both_ways(&d, "alone", &text, true).unwrap();
    let t = both_ways_skipping(&d, "preamble", &pre, true, 3).unwrap();
    let shifted: Vec<u64> = alone.lines.iter().map(|l| l + 3).collect();
    assert_eq!(t.lines, shifted);
    let lines: Vec<u64> = t.skipped.iter().map(|s| s.line).collect();
    assert_eq!(lines, vec![105, 20_005, 30_005, 45_005]);
    assert_eq!(bits(&t), bits(&alone));
    let err = both_ways_skipping(&d, "preamble_strict", &pre, false, 3).unwrap_err();
    assert!(err.contains(":105: column 'x'"), "{err}");

    // No final line break, and a last line that is a lone CR.
    let mut text = plain.clone();
    text.pop();
    assert_eq!(
        both_ways(&d, "no_final_break", &text, false)
            .unwrap()
            .m
            .len(),
        n
    );
    text.push(b'\r');
    both_ways(&d, "final_cr", &text, false).unwrap();
}

#[test]
fn standard_input_streams_through_the_fast_path() {
    let d = dir("stdin");
    let text = big_csv(40_000, "\n", |_, r| r);
    let input = d.join("in.csv");
    std::fs::write(&input, &text).unwrap();
    let bin = env!("CARGO_BIN_EXE_fluxcal");
    let from_file = Command::new(bin)
        .args([
            "fit",
            input.to_str().unwrap(),
            "--model",
            "linear",
            "--json",
        ])
        .output()
        .unwrap();
    assert!(from_file.status.success());
    let from_stdin = with_stdin(
        Command::new(bin).args(["fit", "-", "--model", "linear", "--json"]),
        &text,
    );
    assert!(
        from_stdin.status.success(),
        "{}",
        String::from_utf8_lossy(&from_stdin.stderr)
    );
    let (a, b): (serde_json::Value, serde_json::Value) = (
        serde_json::from_slice(&from_file.stdout).unwrap(),
        serde_json::from_slice(&from_stdin.stdout).unwrap(),
    );
    assert_eq!(a["params"], b["params"]);
    assert_eq!(b["n"], 40_000);

    let cal = d.join("cal.json");
    fluxcal::format::CalibrationFile {
        format: fluxcal::format::FORMAT.into(),
        version: fluxcal::format::VERSION,
        covariates: None,
        alignment: None,
        layout: None,
        model: "poly3".into(),
        units: "nT".into(),
        params: Params {
            k: [
                vec![1.01, 2e-9, 0.0, 0.0],
                vec![0.98, 0.0, 0.0, 0.0],
                vec![1.0, 0.0, 1e-13, 0.0],
            ],
            ..sensor()
        },
        uncertainty: None,
        fit: None,
    }
    .write(&cal)
    .unwrap();
    let piped = with_stdin(
        Command::new(bin).args(["apply", cal.to_str().unwrap(), "-", "-o", "-"]),
        &text,
    );
    assert!(
        piped.status.success(),
        "{}",
        String::from_utf8_lossy(&piped.stderr)
    );
    let out = d.join("out.csv");
    let status = Command::new(bin)
        .args([
            "apply",
            cal.to_str().unwrap(),
            input.to_str().unwrap(),
            "-o",
        ])
        .arg(&out)
        .status()
        .unwrap();
    assert!(status.success());
    assert!(piped.stdout == std::fs::read(&out).unwrap());
}
