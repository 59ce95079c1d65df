//! CSV files: samples in, calibrated CSV out.
//!
//! CSV input has a header row; the vector columns (default `x,y,z`) and the
//! reference column (default `f`) are found by name. Plain numeric CSV is
//! read by a block-parallel fast path (`csv/fast.rs`); anything else, from
//! the first block the fast path does not handle, goes through
//! `csv::ByteRecord`, with the same results and messages either way and no
//! allocation per field on both. A preamble before the header can be
//! skipped (`skip_lines`). Every error names the file, the line (1-based,
//! the file's own numbering: the header is line 1, or the line after a
//! skipped preamble) and, where it applies, the column. Outputs are written
//! to a temporary file in the destination's folder and renamed into place
//! on success, so a failed run never leaves a half-written file or destroys
//! an existing one.

mod apply;
mod fast;
mod input;
pub mod merge;
mod output;
pub mod prep;
mod read;

pub use apply::{apply, ApplyDrift, ApplyOptions, ApplySummary, MAX_DIGITS, SKIPPED_KEPT};
pub(crate) use input::display;
pub use input::{
    input_len, max_line_bytes, open_input, parse_field, read_json_text, set_max_line_bytes,
    Columns, CsvInput, NamedColumn, ReadOptions, Samples, SkippedRow, DEFAULT_MAX_LINE_BYTES,
    MAX_JSON_BYTES, STDIO,
};
pub use output::{
    ensure_distinct, ensure_distinct_all, remove_temporary_files, write_atomic, AtomicFile,
    OutputSet,
};
pub use read::{read_samples, sample_columns, Source};

#[cfg(test)]
mod tests {
    use super::apply::*;
    use super::input::*;
    use super::read::*;
    use crate::format::*;
    use crate::model::Params;
    use std::path::{Path, PathBuf};

    /// A CSV of `n` good rows with the given bad lines (1-based line →
    /// text) put in place of rows.
    fn csv_with(name: &str, n: usize, bad: &[(u64, &str)]) -> PathBuf {
        let path =
            std::env::temp_dir().join(format!("fluxcal-io-{}-{name}.csv", std::process::id()));
        let mut text = String::from("x,y,z,f,id\n");
        for k in 0..n {
            let line = k as u64 + 2;
            match bad.iter().find(|(l, _)| *l == line) {
                Some((_, row)) => text.push_str(row),
                None => text.push_str(&format!(
                    "{}.5,{},-{},{},r{k}",
                    k,
                    2 * k + 1,
                    k + 3,
                    1000 + k
                )),
            }
            text.push('\n');
        }
        std::fs::write(&path, text).unwrap();
        path
    }

    /// Across batch boundaries, the reader keeps every row in order, the
    /// first error names its line and column, and `skip_bad` lists read
    /// errors and malformed fields in input order.
    #[test]
    fn batched_reading_keeps_order_lines_and_errors() {
        let n = 3 * BATCH + 77;
        let good = csv_with("good", n, &[]);
        let t = read_samples(&good, &ReadOptions::default()).unwrap();
        assert_eq!(t.m.len(), n);
        assert!(t.m.iter().enumerate().all(|(k, m)| m[0] == k as f64 + 0.5));
        assert!(t.lines.iter().enumerate().all(|(k, l)| *l == k as u64 + 2));
        assert!(t.f.iter().enumerate().all(|(k, f)| *f == 1000.0 + k as f64));

        let late = (BATCH + 5000) as u64;
        let bad = [
            (late, "1,2,3"),
            (late + 1, "1,abc,3,4,x"),
            (2 * BATCH as u64 + 9, "1,2,3,-4,x"),
        ];
        let path = csv_with("bad", n, &bad);
        let err = read_samples(&path, &ReadOptions::default())
            .unwrap_err()
            .to_string();
        assert!(err.contains(&format!(":{late}:")), "{err}");
        assert!(err.contains("3 fields but the header has 5"), "{err}");
        let t = read_samples(
            &path,
            &ReadOptions {
                skip_bad: true,
                ..ReadOptions::default()
            },
        )
        .unwrap();
        assert_eq!(t.m.len(), n - 3);
        let lines: Vec<u64> = t.skipped.iter().map(|s| s.line).collect();
        assert_eq!(lines, bad.map(|b| b.0).to_vec());
        assert!(t.skipped[1]
            .reason
            .contains("column 'y': 'abc' is not a number"));
        assert!(t.skipped[2].reason.contains("not positive"));

        // apply: the same rows, in order, and the same errors.
        let out = good.with_extension("out.csv");
        let params = Params::identity();
        let opts = |skip_bad| ApplyOptions {
            skip_bad,
            ..ApplyOptions::default()
        };
        let s = apply(&params, &good, &out, &opts(false)).unwrap();
        assert_eq!(s.rows, n as u64);
        let text = std::fs::read_to_string(&out).unwrap();
        let mut lines = text.lines();
        assert_eq!(lines.next(), Some("x,y,z,f,id,b"));
        for (k, row) in lines.enumerate() {
            assert!(row.starts_with(&format!("{}.5,", k)), "{row}");
            assert!(row.contains(&format!(",r{k},")), "{row}");
        }
        let err = apply(&params, &path, &out, &opts(false))
            .unwrap_err()
            .to_string();
        assert!(err.contains(&format!(":{late}:")), "{err}");
        let s = apply(&params, &path, &out, &opts(true)).unwrap();
        assert_eq!(s.rows, n as u64 - 2);
        let lines: Vec<u64> = s.skipped.iter().map(|s| s.line).collect();
        assert_eq!(lines, vec![late, late + 1]);
        for p in [good, path, out] {
            let _ = std::fs::remove_file(p);
        }
    }

    #[test]
    fn parse_field_messages() {
        assert_eq!(parse_field(b" 1.5e3 ").unwrap(), 1500.0);
        assert!(parse_field(b"abc")
            .unwrap_err()
            .contains("'abc' is not a number"));
        assert!(parse_field(b"NaN")
            .unwrap_err()
            .contains("not a finite number"));
        assert!(parse_field(b"inf")
            .unwrap_err()
            .contains("not a finite number"));
        assert!(parse_field(b"").unwrap_err().contains("empty"));
        assert!(parse_field(&[0xff, 0x31]).unwrap_err().contains("UTF-8"));
    }

    #[test]
    fn calibration_file_round_trips_exactly() {
        let file = CalibrationFile {
            format: FORMAT.into(),
            version: VERSION,
            covariates: None,
            alignment: None,
            layout: None,
            model: "poly3".into(),
            units: "nT".into(),
            params: Params {
                k: [
                    vec![0.9668, -4.9e-9, -9.8e-14, 4.1e-23],
                    vec![0.1 + 0.2, 6.9e-9, 4.1e-14, -1.1e-23],
                    vec![1.0036, 1.5e-6, 4.5e-14, std::f64::consts::PI * 1e-22],
                ],
                alpha_deg: -0.06628,
                beta_deg: -0.01718,
                gamma_deg: -0.25009,
                offset: [-1009.3, -799.2, 1.0 / 3.0],
            },
            uncertainty: None,
            fit: None,
        };
        let back = CalibrationFile::from_json(&file.to_json(), Path::new("t.json")).unwrap();
        assert_eq!(back, file);
    }

    #[test]
    fn calibration_file_errors_say_what_is_wrong() {
        let p = Path::new("c.json");
        let err = |s: &str| CalibrationFile::from_json(s, p).unwrap_err().to_string();
        assert!(err("{\"format\": \"other\"}").contains("format is 'other'"));
        assert!(err("{\"format\": \"fluxcal-calibration\", \"version\": 3}")
            .contains("version 3 is not supported"));
        // Version 2 is the file with covariates: without them it is refused.
        assert!(err("{\"format\": \"fluxcal-calibration\", \"version\": 2, \"model\": \"linear\", \"units\": \"nT\", \"params\": {\"k\": [[1],[1],[1]], \"alpha_deg\": 0, \"beta_deg\": 0, \"gamma_deg\": 0, \"offset\": [0,0,0]}}").contains("needs a \"covariates\" block"));
        assert!(err("{\"format\": \"fluxcal-calibration\", \"version\": 1, \"model\": \"linear\", \"units\": \"nT\", \"params\": {\"k\": [[1],[1],[1]], \"alpha_deg\": 0, \"beta_deg\": 0, \"gamma_deg\": 0, \"offset\": [0,0,0]}, \"extra\": 1}").contains("unknown field"));
        assert!(err("{\"format\": \"fluxcal-calibration\", \"vers").contains("truncated"));
        assert!(err("{\"format\": \"fluxcal-calibration\", \"version\": 1, \"model\": \"poly3\", \"units\": \"nT\", \"params\": {\"k\": [[1],[1],[1]], \"alpha_deg\": 0, \"beta_deg\": 0, \"gamma_deg\": 0, \"offset\": [0,0,0]}}").contains("orders"));
    }
}

/// The fast path against the csv-crate path: same tables, skipped rows,
/// errors and `apply` output bytes on generated inputs, with block and
/// piece sizes small enough that every input crosses many boundaries.
#[cfg(test)]
mod fast_equivalence {
    use super::apply::*;
    use super::input::*;
    use super::read::*;
    use super::*;
    use crate::error::{Error, Result};
    use crate::model::Params;
    use proptest::prelude::*;
    use std::io::{self, Read};
    use std::path::Path;

    /// A reader giving `data` in chunks of `chunk` bytes, then (when
    /// `fail_at` is set) an I/O error once that many bytes have been read.
    struct Chunked {
        data: Vec<u8>,
        pos: usize,
        chunk: usize,
        fail_at: Option<usize>,
    }

    impl Read for Chunked {
        fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
            let end = self.fail_at.unwrap_or(usize::MAX).min(self.data.len());
            if self.pos >= end {
                return match self.fail_at {
                    Some(_) => Err(io::Error::other("device unplugged")),
                    None => Ok(0),
                };
            }
            let k = buf.len().min(self.chunk).min(end - self.pos);
            buf[..k].copy_from_slice(&self.data[self.pos..self.pos + k]);
            self.pos += k;
            Ok(k)
        }
    }

    /// One generated line (without its line break).
    fn line() -> impl Strategy<Value = Vec<u8>> {
        let number = prop_oneof![
            6 => (-60_000.0f64..60_000.0).prop_map(|v| format!("{v:.3}")),
            2 => (-1e6f64..1e6).prop_map(|v| format!("{v}")),
            1 => (-1e6f64..1e6).prop_map(|v| format!("{v:e}")),
            1 => prop_oneof![
                Just(" 12.5".to_string()),
                Just("+.5".to_string()),
                Just("-0".to_string()),
                Just("7.".to_string()),
                Just("00000000000000000000012.25".to_string()),
                Just("9007199254740993".to_string()),
                Just("0.1234567890123456789012".to_string()),
                Just("".to_string()),
                Just("abc".to_string()),
                Just("1e999".to_string()),
                Just("-49000".to_string()),
                Just("inf".to_string()),
                Just("1.5.2".to_string()),
                Just("\u{a0}3".to_string()),
            ],
        ];
        let row = prop::collection::vec(number, 4).prop_map(|f| f.join(",").into_bytes());
        prop_oneof![
            12 => row,
            1 => Just(Vec::new()),
            1 => Just(b"1,2,3".to_vec()),
            1 => Just(b"1,2,3,4,5".to_vec()),
            1 => Just(b"\"1.5\",2,3,49000".to_vec()),
            1 => Just(b"1,\"2\n3\",4,49000".to_vec()),
            1 => Just(b"1,2\r3,49000".to_vec()),
            1 => Just(b"1,2,\xff,49000".to_vec()),
            1 => Just(b"1,2,3,49000 ".to_vec()),
            1 => Just(b"1.25,-2.5,3.75,1000000.0000000000000000000000001".to_vec()),
        ]
    }

    /// A CSV text: header, lines with `\n` or `\r\n`, maybe no final break.
    fn csv_text() -> impl Strategy<Value = Vec<u8>> {
        (
            prop::bool::ANY,
            prop_oneof![Just("x,y,z,f"), Just("z,f,x,y"), Just("x,y,\"z\",f")],
            prop::collection::vec((line(), prop::bool::ANY), 0..40),
            prop::bool::ANY,
            prop::bool::ANY,
        )
            .prop_map(|(bom, header, lines, crlf_header, final_break)| {
                let mut t = Vec::new();
                if bom {
                    t.extend_from_slice("\u{feff}".as_bytes());
                }
                t.extend_from_slice(header.as_bytes());
                t.extend_from_slice(if crlf_header { b"\r\n" } else { b"\n" });
                let n = lines.len();
                for (i, (l, crlf)) in lines.into_iter().enumerate() {
                    t.extend_from_slice(&l);
                    if i + 1 < n || final_break {
                        t.extend_from_slice(if crlf { b"\r\n" } else { b"\n" });
                    }
                }
                t
            })
    }

    /// A preamble of up to four lines of any text (commas, quotes, bytes
    /// that are not UTF-8) ended by `\n`, `\r\n` or a lone `\r`, and its
    /// number of lines as a text editor counts them: a lone `\r` followed by
    /// an empty line ended by `\n` is one `\r\n`.
    fn preamble() -> impl Strategy<Value = (Vec<u8>, u64)> {
        let text = prop::collection::vec(
            prop_oneof![
                Just(b','),
                Just(b'"'),
                Just(b'x'),
                Just(b'1'),
                Just(b' '),
                Just(0xff)
            ],
            0..6,
        );
        let end = prop_oneof![Just(&b"\n"[..]), Just(&b"\r\n"[..]), Just(&b"\r"[..])];
        prop::collection::vec((text, end), 0..5).prop_map(|lines| {
            let merged = lines
                .windows(2)
                .filter(|w| w[0].1 == b"\r" && w[1].0.is_empty() && w[1].1 == b"\n")
                .count();
            let bytes = lines.iter().flat_map(|(t, e)| t.iter().chain(*e)).copied();
            (bytes.collect(), (lines.len() - merged) as u64)
        })
    }

    /// `r` as read from the same text after a preamble of `k` lines, in the
    /// file `as_path`: every line number `k` higher.
    fn shifted<T>(
        r: Result<T>,
        k: u64,
        as_path: &Path,
        lines: impl Fn(&mut T) -> Vec<&mut u64>,
    ) -> std::result::Result<T, String> {
        match r {
            Ok(mut t) => {
                for l in lines(&mut t) {
                    *l += k;
                }
                Ok(t)
            }
            Err(Error::Data {
                line,
                column,
                message,
                option,
                ..
            }) => Err(Error::Data {
                path: as_path.to_path_buf(),
                line: if line > 0 { line + k } else { 0 },
                column,
                message,
                option,
            }
            .to_string()),
            Err(e) => Err(e.to_string()),
        }
    }

    /// The line numbers of a table.
    fn table_lines(t: &mut Samples) -> Vec<&mut u64> {
        t.lines
            .iter_mut()
            .chain(t.skipped.iter_mut().map(|s| &mut s.line))
            .collect()
    }

    fn sizes() -> impl Strategy<Value = fast::Sizes> {
        (
            prop_oneof![Just(8usize), Just(33), Just(100), Just(400), Just(1 << 20)],
            prop_oneof![Just(1usize), Just(20), Just(64 << 10)],
        )
            .prop_map(|(block, piece)| fast::Sizes { block, piece })
    }

    /// Options by `selector`: reference column or constant field (bit 0),
    /// `skip_bad` (bit 1), a temperature column and a reference vector read
    /// beside the samples (bit 2; columns of the samples again, which only
    /// needs both paths to read them alike; with bit 0 the vector's
    /// magnitude is the reference instead of a constant field).
    fn options(selector: u8) -> ReadOptions {
        let beside = selector & 4 != 0;
        let constant = selector & 1 == 1 && !beside;
        ReadOptions {
            columns: Columns {
                vector: ["x", "y", "z"].map(String::from),
                reference: (selector & 1 == 0).then(|| "f".to_string()),
                temperature: beside.then(|| NamedColumn {
                    name: "f".into(),
                    unit: "K".into(),
                }),
                time: None,
                reference_vector: beside.then(|| ["z", "x", "y"].map(String::from)),
            },
            field: constant.then_some(49_000.0),
            skip_bad: selector & 2 != 0,
            skip_lines: 0,
            ..ReadOptions::default()
        }
    }

    /// A result as comparable text: the table, or the error's message.
    fn outcome(r: Result<Samples>) -> std::result::Result<Samples, String> {
        r.map_err(|e| e.to_string())
    }

    /// The table's values to the bit (`PartialEq` on f64 says -0 == 0).
    fn bits(t: &Samples) -> Vec<u64> {
        let temperature = t.temperature.iter().flat_map(|c| &c.values);
        let reference = t.reference.iter().flat_map(|r| r.values.iter().flatten());
        t.m.iter()
            .flatten()
            .chain(&t.f)
            .chain(temperature)
            .chain(reference)
            .map(|v| v.to_bits())
            .collect()
    }

    fn read_raw(
        text: &[u8],
        opts: &ReadOptions,
        route: Route,
        chunk: usize,
        fail: Option<usize>,
    ) -> Result<Samples> {
        let reader = Chunked {
            data: text.to_vec(),
            pos: 0,
            chunk,
            fail_at: fail,
        };
        let path = Path::new("gen.csv");
        read_samples_impl(Box::new(reader), path, opts, None, &mut |_| {}, route)
    }

    fn read(
        text: &[u8],
        opts: &ReadOptions,
        route: Route,
        chunk: usize,
        fail: Option<usize>,
    ) -> std::result::Result<Samples, String> {
        outcome(read_raw(text, opts, route, chunk, fail))
    }

    /// Covariate and reference-vector columns are read with the readings,
    /// on both paths: a field that is not a number, or a reference vector
    /// without a magnitude (its magnitude is then the reference), is a
    /// malformed row naming its column.
    #[test]
    fn beside_columns_are_read_with_the_readings() {
        let text = b"x,y,z,T,bx,by,bz\n1,2,3,20.5,3,4,0\n4,5,6,warm,0,0,1\n7,8,9,21,0,0,0\n1,1,1,22,0,2,0\n";
        let opts = |skip_bad| ReadOptions {
            columns: Columns {
                reference: None,
                temperature: Some(NamedColumn {
                    name: "T".into(),
                    unit: "degC".into(),
                }),
                reference_vector: Some(["bx", "by", "bz"].map(String::from)),
                ..Columns::default()
            },
            skip_bad,
            ..ReadOptions::default()
        };
        for route in [
            Route::Exact,
            Route::Fast(fast::Sizes { block: 8, piece: 1 }),
        ] {
            let err = read(text, &opts(false), route, 4096, None).unwrap_err();
            assert_eq!(
                err, "gen.csv:3: column 'T': 'warm' is not a number",
                "{route:?}"
            );
            let t = read(text, &opts(true), route, 4096, None).unwrap();
            assert_eq!((t.lines.clone(), t.f.clone()), (vec![2, 5], vec![5.0, 2.0]));
            let r = t.reference.as_ref().unwrap();
            assert_eq!(r.values, vec![[3.0, 4.0, 0.0], [0.0, 2.0, 0.0]]);
            assert_eq!(r.columns, ["bx", "by", "bz"]);
            let temp = t.temperature.as_ref().unwrap();
            assert_eq!(
                (temp.values.clone(), temp.unit.as_str()),
                (vec![20.5, 22.0], "degC")
            );
            let why: Vec<&str> = t.skipped.iter().map(|s| s.reason.as_str()).collect();
            assert_eq!(
                why,
                [
                    "column 'T': 'warm' is not a number",
                    "column 'bx': the reference vector (0, 0, 0) has no usable magnitude (0)"
                ],
                "{route:?}"
            );
        }
        // Averaged positions have no rule for them yet: refused.
        let path = std::env::temp_dir().join(format!("fluxcal-beside-{}.csv", std::process::id()));
        std::fs::write(&path, "p,x,y,z,T,bx,by,bz\nA,1,2,3,4,5,6,7\n").unwrap();
        let err = prep::read_labelled(&path, &opts(false), "p")
            .unwrap_err()
            .to_string();
        let _ = std::fs::remove_file(&path);
        assert!(err.contains("cannot carry temperature"), "{err}");
    }

    /// Skipped lines are counted as the csv crate ends records (`\n`,
    /// `\r\n`, a lone `\r`; a CRLF split over reads is one break), as text
    /// (a quote opens nothing), on both paths and whatever the reads' sizes;
    /// the header, rows, errors and progress keep the file's numbering.
    #[test]
    fn skipped_lines_keep_the_file_numbering() {
        let opts = |skip_lines, skip_bad| ReadOptions {
            skip_lines,
            skip_bad,
            ..ReadOptions::default()
        };
        let routes = [
            Route::Exact,
            Route::Fast(fast::Sizes::DEFAULT),
            Route::Fast(fast::Sizes { block: 8, piece: 1 }),
        ];
        let pre = b"Fs,50.00\n\"quoted, never closed\r\n\rInit,60\r";
        // Lines 1-4 are the preamble (the third is empty), 5 the header.
        let mut text = pre.to_vec();
        text.extend_from_slice(b"x,y,z,f\n1,2,3,4\r\n\n5,6,7,8\n9,x,1,2\n3,4,5,6\n");
        for route in routes {
            for chunk in [1, 2, 3, 4096] {
                let t = read(&text, &opts(4, true), route, chunk, None).unwrap();
                assert_eq!(t.lines, vec![6, 8, 10], "{route:?} {chunk}");
                assert_eq!(t.skipped[0].line, 9, "{route:?} {chunk}");
                let err = read(&text, &opts(4, false), route, chunk, None).unwrap_err();
                assert_eq!(err, "gen.csv:9: column 'y': 'x' is not a number");
                let err = read(&text, &opts(3, false), route, chunk, None).unwrap_err();
                assert!(
                    err.starts_with("gen.csv:4: column 'x': no such column"),
                    "{err}"
                );
                // A read error inside the preamble names its line.
                let err = read(&text, &opts(4, false), route, chunk, Some(12)).unwrap_err();
                assert_eq!(err, "gen.csv: read error at line 2: device unplugged");
            }
            // Progress ends at the file's length, preamble included.
            let mut last = 0;
            let reader = Box::new(io::Cursor::new(text.clone()));
            read_samples_impl(
                reader,
                Path::new("p.csv"),
                &opts(4, true),
                None,
                &mut |b| last = b,
                route,
            )
            .unwrap();
            assert_eq!(last, text.len() as u64, "{route:?}");
        }
        // Too few lines: how many there are (a last line without a break
        // counts); only empty lines after the preamble: where the header
        // should be.
        for (text, skip, want) in [
            (&b""[..], 1, "gen.csv: the file has only 0 lines; `skip_lines` 1 leaves no header"),
            (b"a\nb", 5, "gen.csv: the file has only 2 lines; `skip_lines` 5 leaves no header"),
            (b"a\nb\n", 2, "gen.csv: the file has only 2 lines; `skip_lines` 2 leaves no header"),
            (b"a\r\n", 1, "gen.csv: the file has only 1 line; `skip_lines` 1 leaves no header"),
            (b"a\r", 1, "gen.csv: the file has only 1 line; `skip_lines` 1 leaves no header"),
            (b"a\r\r", 1, "gen.csv:2: only empty lines follow the 1 skipped line: expected a header row such as 'x,y,z,f'"),
            (b"a\nb\n\n\r\n", 2, "gen.csv:3: only empty lines follow the 2 skipped lines: expected a header row such as 'x,y,z,f'"),
        ] {
            for route in routes {
                for chunk in [1, 4096] {
                    let err = read(text, &opts(skip, false), route, chunk, None).unwrap_err();
                    assert_eq!(err, want, "{:?}", String::from_utf8_lossy(text));
                }
            }
        }
        // Empty lines before the header (which the csv crate passes over)
        // count too, with or without a preamble.
        for (text, skip) in [
            (&b"\n\r\nx,y,z\n1,2,3\n"[..], 0),
            (b"p\r\r\nx,y,z\n1,2,3\n", 1),
        ] {
            for route in routes {
                let err = read(text, &opts(skip, false), route, 4096, None).unwrap_err();
                assert!(
                    err.starts_with("gen.csv:3: column 'f': no such column"),
                    "{err}"
                );
            }
        }
        // A byte order mark after the preamble is dropped as at the start.
        let t = read(
            b"p\n\xef\xbb\xbfx,y,z,f\n1,2,3,4\n",
            &opts(1, false),
            Route::Exact,
            1,
            None,
        );
        assert_eq!(t.unwrap().lines, vec![3]);
    }

    #[test]
    fn apply_skips_the_preamble_and_keeps_the_file_numbering() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path();
        let stem = "fluxcal-applyskip";
        let (plain, pre) = (
            dir.join(format!("{stem}.csv")),
            dir.join(format!("{stem}-pre.csv")),
        );
        let body = b"x,y,z,id\n1,2,3,a\n4,oops,6,b\n7,8,9,c\n";
        std::fs::write(&plain, body).unwrap();
        std::fs::write(&pre, [&b"logger v2\r\n\"serial\",\"7\r"[..], body].concat()).unwrap();
        let params = Params::identity();
        let options = |skip_lines| ApplyOptions {
            skip_lines,
            skip_bad: true,
            ..ApplyOptions::default()
        };
        let run = |input: &Path, skip, route, name: &str| {
            let out = dir.join(format!("{stem}-{name}.out"));
            let s = apply_impl(&params, input, &out, &options(skip), &mut |_| {}, route).unwrap();
            let bytes = std::fs::read(&out).unwrap();
            let _ = std::fs::remove_file(&out);
            (s, bytes)
        };
        let (want, want_bytes) = run(&plain, 0, Route::Exact, "plain");
        assert_eq!(want.skipped[0].line, 3);
        for route in [
            Route::Exact,
            Route::Fast(fast::Sizes { block: 8, piece: 1 }),
        ] {
            let (s, bytes) = run(&pre, 2, route, "pre");
            assert_eq!(s.rows, 2);
            assert_eq!(s.skipped[0].line, 5, "{route:?}");
            assert_eq!(
                bytes, want_bytes,
                "{route:?}: the output starts with the header"
            );
            let out = dir.join(format!("{stem}-err.out"));
            let strict = ApplyOptions {
                skip_bad: false,
                ..options(2)
            };
            let err = apply_impl(&params, &pre, &out, &strict, &mut |_| {}, route).unwrap_err();
            assert!(
                err.to_string()
                    .ends_with(":5: column 'y': 'oops' is not a number"),
                "{err}"
            );
            let named = ApplyOptions {
                mag_column: "id".into(),
                ..options(2)
            };
            let err = apply_impl(&params, &pre, &out, &named, &mut |_| {}, route).unwrap_err();
            assert!(err.to_string().contains(":3: column 'id'"), "{err}");
        }
        let _ = std::fs::remove_file(&plain);
        let _ = std::fs::remove_file(&pre);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(600))]

        #[test]
        fn read_matches_csv_crate(
            text in csv_text(),
            sizes in sizes(),
            selector in 0u8..8,
            chunk in prop_oneof![Just(1usize), Just(5), Just(4096)],
            fail in prop::option::weighted(0.15, 0usize..400),
            (pre, k) in preamble(),
        ) {
            let opts = options(selector);
            let exact = read(&text, &opts, Route::Exact, chunk, fail);
            let fast = read(&text, &opts, Route::Fast(sizes), chunk, fail);
            if let (Ok(a), Ok(b)) = (&exact, &fast) {
                prop_assert_eq!(bits(a), bits(b));
            }
            prop_assert_eq!(exact, fast, "{}", String::from_utf8_lossy(&text));

            // After a skipped preamble (the read may fail inside it): the
            // same on both paths, and what the text alone gives with every
            // line number k higher.
            let with = [&pre[..], &text].concat();
            let skip = ReadOptions { skip_lines: k, ..opts.clone() };
            let exact = read(&with, &skip, Route::Exact, chunk, fail);
            let fast = read(&with, &skip, Route::Fast(sizes), chunk, fail);
            prop_assert_eq!(&exact, &fast, "{}", String::from_utf8_lossy(&with));
            // (Whole reads: the csv crate keeps a byte order mark split
            // over reads; after a preamble it is always whole.)
            let alone = read_raw(&text, &opts, Route::Exact, 4096, None);
            let chunk = if k == 0 { 4096 } else { chunk };
            let after = read(&with, &skip, Route::Fast(sizes), chunk, None);
            prop_assert_eq!(after, shifted(alone, k, Path::new("gen.csv"), table_lines), "{}", String::from_utf8_lossy(&with));
        }

        #[test]
        fn apply_matches_csv_crate(
            text in csv_text(),
            sizes in sizes(),
            skip_bad: bool,
            case in 0u32..1_000_000,
            (pre, k) in preamble(),
        ) {
            // Removed with its files when dropped, also when a case fails.
            let tmp = tempfile::Builder::new().prefix("fluxcal-fasteq-").tempdir().unwrap();
            let dir = tmp.path();
            let stem = format!("case-{case}");
            let input = dir.join(format!("{stem}.csv"));
            std::fs::write(&input, &text).unwrap();
            let with_pre = dir.join(format!("{stem}-pre.csv"));
            std::fs::write(&with_pre, [&pre[..], &text].concat()).unwrap();
            let params = Params {
                k: [vec![1.01, 1e-7], vec![0.99], vec![1.0, 0.0, 1e-12]],
                alpha_deg: 0.1,
                beta_deg: -0.2,
                gamma_deg: 0.3,
                offset: [10.0, -20.0, 30.0],
            };
            let options = ApplyOptions {
                skip_bad,
                ..ApplyOptions::default()
            };
            let run = |input: &Path, skip_lines: u64, route: Route, name: &str| {
                let out = dir.join(format!("{stem}-{name}.out"));
                let options = ApplyOptions { skip_lines, ..options.clone() };
                let r = apply_impl(&params, input, &out, &options, &mut |_| {}, route);
                let bytes = std::fs::read(&out).ok();
                let _ = std::fs::remove_file(&out);
                (r, bytes)
            };
            let text_of = |(r, bytes): (Result<ApplySummary>, _)| (r.map_err(|e| e.to_string()), bytes);
            let exact = text_of(run(&input, 0, Route::Exact, "exact"));
            let fast = text_of(run(&input, 0, Route::Fast(sizes), "fast"));
            prop_assert_eq!(&exact, &fast, "{}", String::from_utf8_lossy(&text));
            // After a skipped preamble: the same output (the preamble is not
            // copied) and summary, with line numbers k higher.
            let (alone, alone_bytes) = run(&input, 0, Route::Exact, "alone");
            let alone = shifted(alone, k, &with_pre, |s: &mut ApplySummary| {
                s.skipped.iter_mut().map(|s| &mut s.line).collect()
            });
            for route in [Route::Exact, Route::Fast(sizes)] {
                let (r, bytes) = run(&with_pre, k, route, "pre");
                prop_assert_eq!(&r.map_err(|e| e.to_string()), &alone, "{:?}", route);
                prop_assert_eq!(&bytes, &alone_bytes);
            }
            let _ = std::fs::remove_file(&input);
            let _ = std::fs::remove_file(&with_pre);
        }
    }
}
