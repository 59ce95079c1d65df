//! What the fuzz targets check, shared with `tests/fuzz_regressions.rs`,
//! which replays every saved crashing input through the same functions.
//!
//! Each function takes arbitrary bytes and panics only when fluxcal breaks a
//! promise: a panic inside the library, an error that does not name the file,
//! a table with non-finite values, or a calibration file that does not
//! round-trip exactly.

use fluxcal::csv::{read_samples, Columns, ReadOptions, Source};
use fluxcal::format::export::{self, ExportOptions, Lang};
use fluxcal::format::CalibrationFile;
use fluxcal::Samples as Table;
use fluxcal::{Error, FitOptions, ModelSpec};
use std::path::Path;

/// The name the inputs are given in error messages.
pub const CSV_NAME: &str = "fuzz.csv";
/// The name of a fuzzed calibration file in error messages.
pub const JSON_NAME: &str = "fuzz.json";

/// Options chosen by the first byte, so one corpus covers the reader's
/// branches: named or default columns, reference column or constant field,
/// strict or `skip_bad`, with or without a temperature column and a
/// reference vector read beside the samples.
fn options(selector: u8) -> ReadOptions {
    let mut columns = if selector & 1 == 0 {
        Columns::default()
    } else {
        Columns {
            vector: ["a", "b", "c"].map(String::from),
            reference: Some("x".into()),
            ..Columns::default()
        }
    };
    // Columns of the samples again: the corpus's headers have no others.
    if selector & 8 != 0 {
        columns.temperature = Some(fluxcal::csv::NamedColumn {
            name: columns.reference.clone().unwrap_or_default(),
            unit: "K".into(),
        });
        let [a, b, c] = columns.vector.clone();
        columns.reference_vector = Some([c, b, a]);
    }
    let field = (selector & 2 != 0).then_some(49_000.0);
    ReadOptions {
        columns: Columns {
            reference: if field.is_some() {
                None
            } else {
                columns.reference
            },
            ..columns
        },
        field,
        skip_bad: selector & 4 != 0,
        skip_lines: 0,
        ..ReadOptions::default()
    }
}

fn read(data: &[u8]) -> (ReadOptions, fluxcal::Result<Table>) {
    let (selector, body) = data.split_first().map_or((0, &[][..]), |(s, b)| (*s, b));
    let options = options(selector);
    let reader = std::io::Cursor::new(body.to_vec());
    let result = read_samples(Source::reader(reader, CSV_NAME), &options);
    (options, result)
}

/// Checks the invariants of a successfully read table.
fn check_table(options: &ReadOptions, table: &Table) {
    let n = table.m.len();
    assert!(n > 0, "a table without samples must be an error");
    assert_eq!(table.f.len(), n);
    assert_eq!(table.lines.len(), n);
    for (m, f) in table.m.iter().zip(&table.f) {
        assert!(m.iter().all(|v| v.is_finite()), "non-finite reading {m:?}");
        assert!(f.is_finite() && *f > 0.0, "bad reference {f}");
    }
    // Every record ends with a line break ('\n', "\r\n" or a lone '\r'), so
    // no two records share a line.
    assert!(
        table.lines.windows(2).all(|w| w[0] < w[1]),
        "line numbers must increase: {:?}",
        table.lines
    );
    assert!(table.lines.iter().all(|&l| l >= 2), "data starts at line 2");
    // Columns read beside the samples: one finite value per sample.
    let c = &options.columns;
    assert_eq!(
        table.temperature.as_ref().map(|t| t.values.len()),
        c.temperature.as_ref().map(|_| n)
    );
    assert_eq!(
        table.reference.as_ref().map(|r| r.values.len()),
        c.reference_vector.as_ref().map(|_| n)
    );
    let temperature = table.temperature.iter().flat_map(|t| &t.values);
    let reference = table
        .reference
        .iter()
        .flat_map(|r| r.values.iter().flatten());
    assert!(temperature.chain(reference).all(|v| v.is_finite()));
    if !options.skip_bad {
        assert!(table.skipped.is_empty());
    }
}

/// Every error about the data names the file it came from.
fn check_error(e: &Error, name: &str) {
    let text = e.to_string();
    assert!(!text.is_empty());
    match e {
        Error::Io { .. } | Error::Data { .. } | Error::CalibrationFile { .. } => {
            assert!(text.contains(name), "error does not name the file: {text}")
        }
        _ => {}
    }
}

/// The CSV reader on arbitrary bytes (after a first byte choosing options);
/// and its block-parallel fast path gives what the csv-crate path gives
/// (same samples to the bit, same skipped rows, same error text), also
/// with blocks and pieces of a few bytes (chosen by the first byte's high
/// bits) so that short inputs cross their boundaries.
pub fn csv_reader(data: &[u8]) {
    let (options, result) = read(data);
    match &result {
        Ok(table) => check_table(&options, table),
        Err(e) => check_error(e, CSV_NAME),
    }
    let (selector, body) = data.split_first().map_or((0, &[][..]), |(s, b)| (*s, b));
    let reader = || Source::reader(std::io::Cursor::new(body.to_vec()), CSV_NAME);
    let exact = ReadOptions {
        exact: true,
        ..options.clone()
    };
    let exact = read_samples(reader(), &exact);
    let block = [7, 64, 1 << 20][usize::from(selector >> 3) % 3];
    let piece = [1, 16, 1 << 16][usize::from(selector >> 5) % 3];
    let sized = ReadOptions {
        block_sizes: Some((block, piece)),
        ..options.clone()
    };
    let sized = read_samples(reader(), &sized);
    let text = |r: &fluxcal::Result<Table>| match r {
        Ok(t) => {
            let bits: Vec<u64> =
                t.m.iter()
                    .flatten()
                    .chain(&t.f)
                    .map(|v| v.to_bits())
                    .collect();
            format!("{bits:?} {:?} {:?}", t.lines, t.skipped)
        }
        Err(e) => e.to_string(),
    };
    let want = text(&exact);
    assert_eq!(text(&result), want, "fast path differs from the csv crate");
    assert_eq!(
        text(&sized),
        want,
        "fast path with blocks of {block} and pieces of {piece} bytes differs"
    );
}

/// Reading, then fitting a small table: no panic and no non-finite result on
/// numerically hostile readings (identical, collinear, huge, tiny).
pub fn fit_csv(data: &[u8]) {
    let (options, result) = read(data);
    let table = match result {
        Ok(t) => t,
        Err(e) => return check_error(&e, CSV_NAME),
    };
    check_table(&options, &table);
    // Larger tables only make the run slower, not the input more hostile.
    if table.m.len() > 300 {
        return;
    }
    let model = [
        ModelSpec::OFFSET,
        ModelSpec::DIAG,
        ModelSpec::LINEAR,
        ModelSpec::poly(3).expect("poly3 is a model"),
    ][usize::from(data[0] >> 3) % 4];
    if let Ok(report) = fluxcal::fit(&table, &FitOptions::new(model)) {
        report
            .params
            .validate()
            .unwrap_or_else(|e| panic!("fit returned invalid parameters: {e}"));
        assert!(
            report.rms_before.is_finite(),
            "rms_before {}",
            report.rms_before
        );
        assert!(
            report.rms_after.is_finite(),
            "rms_after {}",
            report.rms_after
        );
    }
}

/// The calibration-file reader on arbitrary text: an error naming the file,
/// or a file that writes back and reads back identically.
pub fn calibration_file(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let path = Path::new(JSON_NAME);
    match CalibrationFile::from_json(text, path) {
        Ok(file) => {
            let again = CalibrationFile::from_json(&file.to_json(), path)
                .unwrap_or_else(|e| panic!("a file fluxcal wrote does not read back: {e}"));
            assert_eq!(again, file, "the calibration file does not round-trip");
            // Only known unit names pass (they reach generated code).
            assert!(
                fluxcal::format::KNOWN_UNITS.contains(&file.units.as_str()),
                "units {:?} accepted",
                file.units
            );
            // A valid file must be usable.
            let ap = file.params.applier();
            let _ = ap.apply([1.0, -2.0, 3.0]);
            let _ = file.params.invert([1.0, -2.0, 3.0]);
            // The validator's promises: an uncertainty section in the
            // parameters' layout (the report indexes it), and strings that
            // cannot leave the comments of exported code.
            if let Some(u) = &file.uncertainty {
                // The model's parameters, then one per fitted drift term
                // of the covariates.
                let np = file.spec().expect("a valid file names a model").n_params();
                let n = u.names.len();
                assert!(
                    n == np || (file.covariates.is_some() && n > np),
                    "uncertainty names: {n} for {np} parameters"
                );
                assert!(
                    u.correlation.iter().all(|r| r.len() == n),
                    "correlation rows"
                );
                assert_eq!(u.correlation.len(), n, "correlation size");
            }
            // A layout the validator passed reads no column as two things
            // (vector axis, reference, covariate).
            if let Some(l) = &file.layout {
                let mut names: Vec<&str> = l.columns.iter().map(String::as_str).collect();
                names.extend(l.reference_column.as_deref());
                names.extend(l.reference_columns.iter().flatten().map(String::as_str));
                names.extend(file.covariates.iter().flatten().map(|c| c.column.as_str()));
                let mut sorted = names.clone();
                sorted.sort_unstable();
                sorted.dedup();
                assert_eq!(sorted.len(), names.len(), "a column read twice: {names:?}");
            }
            for lang in [Lang::C, Lang::Rust] {
                let options = ExportOptions {
                    name: "f".into(),
                    source: Some(JSON_NAME.into()),
                    ..ExportOptions::new(lang)
                };
                let code = export::export(&file, &options)
                    .unwrap_or_else(|e| panic!("a valid file does not export: {e}"));
                let header: Vec<&str> = code.lines().take_while(|l| !l.is_empty()).collect();
                let (first, rest) = if lang == Lang::C {
                    ("/*", " *")
                } else {
                    ("//", "//")
                };
                assert!(header[0].starts_with(first));
                assert!(
                    header[1..]
                        .iter()
                        .all(|l| l.starts_with(rest) || *l == " */"),
                    "a string left the comment: {code}"
                );
                let closes = header
                    .iter()
                    .map(|l| l.matches("*/").count())
                    .sum::<usize>();
                assert_eq!(closes, usize::from(lang == Lang::C), "{code}");
            }
        }
        Err(e) => check_error(&e, JSON_NAME),
    }
}
