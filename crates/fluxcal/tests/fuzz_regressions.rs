//! Replays every input the fuzzers (fuzz/, scripts/fuzz.sh) found crashing,
//! through the same checks as the fuzz targets (fuzz/harness.rs), so that a
//! fixed bug stays fixed without cargo-fuzz.
//!
//! `tests/fuzz_regressions/csv/` holds inputs of the `csv_reader` and
//! `fit_csv` targets (both are run on each), `calibration_file/` those of the
//! `calibration_file` target (the
//! adversarial sweep's hostile files among them: a short correlation matrix,
//! k0 = 0, code in units, names and a site in the layout, a layout column
//! that is a covariate).

#[path = "../fuzz/harness.rs"]
mod harness;

use std::path::Path;

fn inputs(folder: &str) -> Vec<(String, Vec<u8>)> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fuzz_regressions")
        .join(folder);
    // A folder with no inputs yet is not in git, so may not exist.
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return Vec::new();
    };
    let mut files: Vec<_> = entries.map(|e| e.unwrap().path()).collect();
    files.sort();
    files
        .into_iter()
        .map(|p| {
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            (name, std::fs::read(&p).unwrap())
        })
        .collect()
}

#[test]
fn csv_inputs_found_by_fuzzing() {
    let all = inputs("csv");
    assert!(!all.is_empty());
    for (name, data) in all {
        eprintln!("replaying csv/{name}");
        harness::csv_reader(&data);
        harness::fit_csv(&data);
    }
}

#[test]
fn calibration_files_found_by_fuzzing() {
    let all = inputs("calibration_file");
    assert!(!all.is_empty());
    for (name, data) in all {
        eprintln!("replaying calibration_file/{name}");
        harness::calibration_file(&data);
    }
}
