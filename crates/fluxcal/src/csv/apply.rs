//! Streaming apply: calibrated CSV out, row by row, on the fast path or the
//! csv-crate path, with the same bytes either way.

use super::fast;
use super::input::*;
use super::output::*;
use super::read::*;
use crate::calibrate::extrapolation::{OutsideCounter, FIELD_MARGIN};
use crate::error::{Error, Result};
use crate::model::Params;
use rayon::prelude::*;
use std::io::{self, Write};
use std::path::Path;

/// Counts of an [`apply`] run.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ApplySummary {
    /// Rows written.
    pub rows: u64,
    /// The first [`SKIPPED_KEPT`] rows skipped with `skip_bad` (memory stays
    /// constant however many rows are malformed).
    pub skipped: Vec<SkippedRow>,
    /// How many rows were skipped with `skip_bad`, in all.
    pub skipped_rows: u64,
    /// Rows written whose calibrated vector points in a direction the fit
    /// never saw (counted with [`ApplyOptions::extrapolation`]; else 0).
    pub outside_directions: u64,
    /// Rows written whose calibrated magnitude lies outside the fit's
    /// field range widened by
    /// [`crate::calibrate::extrapolation::FIELD_MARGIN`] (counted with
    /// [`ApplyOptions::extrapolation`]; else 0).
    pub outside_field: u64,
    /// With [`ApplyOptions::drift`]: per covariate, how many values lay
    /// outside the fitted range; empty otherwise.
    pub outside: Vec<u64>,
}

pub use crate::samples::SKIPPED_KEPT;

impl ApplySummary {
    /// Counts a skipped row, keeping it if it is among the first.
    fn skip(&mut self, row: SkippedRow) {
        self.skipped_rows += 1;
        if self.skipped.len() < SKIPPED_KEPT {
            self.skipped.push(row);
        }
    }
}

/// What [`apply`] reads besides the calibration, and what it adds.
#[derive(Debug, Clone, PartialEq)]
pub struct ApplyOptions {
    /// Names of the three vector columns, replaced by the calibrated
    /// components.
    pub vector: [String; 3],
    /// Name of the appended column with the calibrated magnitude.
    pub mag_column: String,
    /// Skip malformed rows (not written; listed in the summary) instead of
    /// stopping at the first.
    pub skip_bad: bool,
    /// Lines before the header to ignore, as [`ReadOptions::skip_lines`];
    /// they are not copied: the output starts with the header.
    pub skip_lines: u64,
    /// A rotation applied after the calibration (row-major; e.g. a
    /// calibration file's [`crate::model::alignment::Alignment::matrix`]),
    /// so that the components are written in the reference's frame;
    /// `None`: the sensor's orthogonalised frame.
    pub rotation: Option<[[f64; 3]; 3]>,
    /// What the fit saw (a calibration file's `fit.extrapolation`): when
    /// given, the rows outside it are counted during the pass
    /// ([`ApplySummary::outside_directions`], [`ApplySummary::outside_field`]),
    /// as [`crate::calibrate::extrapolation::outside`] counts them.
    pub extrapolation: Option<crate::calibrate::extrapolation::Extrapolation>,
    /// Decimal places of the calibrated components and magnitude (at most
    /// [`MAX_DIGITS`]; rounded half to even as Rust's `{:.N}` formats);
    /// `None`: the shortest text that reads back to the same `f64`.
    pub digits: Option<usize>,
    /// For a calibration with covariates: the parameters at each row's
    /// covariate values ([`ApplyDrift`]); `None`: the same parameters for
    /// every row.
    pub drift: Option<ApplyDrift>,
    /// Use the csv crate only, without the block-parallel fast path: the
    /// same output bytes, counts and errors; the reference that the tests
    /// compare the fast path against.
    pub exact: bool,
    /// Told the number of input bytes read after each batch of rows (see
    /// [`input_len`] for the total).
    pub progress: Option<crate::samples::Observer<u64>>,
}

/// The most decimal places [`ApplyOptions::digits`] accepts.
pub const MAX_DIGITS: usize = 17;

/// Appends `v` to `out`: the shortest round-trip text, or `digits` decimal
/// places.
#[inline]
fn push_number(out: &mut Vec<u8>, buf: &mut ryu::Buffer, v: f64, digits: Option<usize>) {
    match digits {
        None => out.extend_from_slice(buf.format(v).as_bytes()),
        Some(d) => {
            let _ = write!(out, "{v:.d$}");
        }
    }
}

/// `v` as [`push_number`] writes it, in `scratch` (for a csv-crate field).
#[inline]
fn number<'a>(
    scratch: &'a mut Vec<u8>,
    buf: &'a mut ryu::Buffer,
    v: f64,
    digits: Option<usize>,
) -> &'a [u8] {
    match digits {
        None => buf.format(v).as_bytes(),
        Some(d) => {
            scratch.clear();
            let _ = write!(scratch, "{v:.d$}");
            scratch
        }
    }
}

/// The covariates of [`ApplyOptions::drift`]: each row is calibrated with
/// the parameters at its covariate values
/// ([`crate::model::covariate::params_at`]), read from `columns` (one per
/// covariate, in the order of `covariates`), with values outside the
/// fitted range handled as `outside` says.
#[derive(Debug, Clone, PartialEq)]
pub struct ApplyDrift {
    /// The calibration's covariates (its file's covariate block).
    pub covariates: Vec<crate::model::covariate::Covariate>,
    /// The input's column of each covariate.
    pub columns: Vec<String>,
    /// What to do with a value outside the fitted range.
    pub outside: crate::model::covariate::Outside,
}

impl Default for ApplyOptions {
    /// Columns `x`, `y`, `z`; magnitude column `b`; stop at a bad row; no
    /// lines skipped.
    fn default() -> Self {
        ApplyOptions {
            vector: ["x", "y", "z"].map(String::from),
            mag_column: "b".into(),
            skip_bad: false,
            skip_lines: 0,
            rotation: None,
            extrapolation: None,
            digits: None,
            drift: None,
            exact: false,
            progress: None,
        }
    }
}

/// Streams `input` to `output` in constant memory: the vector columns are
/// replaced by the calibrated components and a column `mag_column` with the
/// calibrated magnitude is appended; every other column passes through
/// unchanged.
///
/// Rows are read in batches on the calling thread while the previous batch
/// is calibrated and formatted in parallel; the output is written in input
/// order, and at most two batches are held at a time. With
/// [`ApplyOptions::drift`] the pass is serial on the csv crate (no fast
/// path yet), with the same layout.
///
/// ```
/// use fluxcal::csv::{apply, ApplyOptions};
/// use fluxcal::Params;
///
/// let dir = std::env::temp_dir().join(format!("fluxcal-apply-doc-{}", std::process::id()));
/// std::fs::create_dir_all(&dir)?;
/// let (input, output) = (dir.join("raw.csv"), dir.join("cal.csv"));
/// std::fs::write(&input, "t,x,y,z\n0,3,4,0\n")?;
/// // The identity calibration: components unchanged, magnitude appended.
/// let summary = apply(&Params::identity(), &input, &output, &ApplyOptions::default())?;
/// assert_eq!(summary.rows, 1);
/// assert_eq!(std::fs::read_to_string(&output)?, "t,x,y,z,b\n0,3.0,4.0,0.0,5.0\n");
/// std::fs::remove_dir_all(&dir)?;
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn apply(
    params: &Params,
    input: &Path,
    output: &Path,
    options: &ApplyOptions,
) -> Result<ApplySummary> {
    if let Some(d) = &options.drift {
        let (mut summary, counts) = apply_drift(
            params,
            &d.covariates,
            &d.columns,
            d.outside,
            input,
            output,
            options,
        )?;
        summary.outside = counts;
        return Ok(summary);
    }
    let route = if options.exact {
        Route::Exact
    } else {
        Route::Fast(fast::Sizes::DEFAULT)
    };
    let mut progress = |b: u64| crate::samples::notify(&options.progress, &b);
    apply_impl(params, input, output, options, &mut progress, route)
}

/// A malformed row of `apply`'s fast path: line breaks before it in its
/// piece, the index of the vector column (`None`: the calibrated value
/// overflows) and what is wrong.
pub(super) type ApplyProblem = (u64, Option<usize>, String);

/// What `apply`'s fast path makes of one piece: the output text, the
/// malformed rows, the number of rows written and of those outside what
/// the fit saw (directions, magnitudes).
pub(super) type ApplyPart = (Vec<u8>, Vec<ApplyProblem>, u64, [u64; 2]);

/// What [`apply`] says when the calibrated magnitude is not finite.
pub(super) const OVERFLOW: &str = "the calibrated value overflows: the reading is far outside the range this calibration was fitted on";

/// [`apply`] on either path: the fast path
/// ([`fast::drive`]) until the end or a block it does not handle, and from
/// there (or from the start on the exact path) the csv-crate path
/// ([`apply_exact`]).
pub(super) fn apply_impl(
    params: &Params,
    input: &Path,
    output: &Path,
    options: &ApplyOptions,
    progress: &mut dyn FnMut(u64),
    route: Route,
) -> Result<ApplySummary> {
    let ApplyOptions {
        vector,
        mag_column,
        skip_bad,
        rotation,
        extrapolation,
        digits,
        ..
    } = options;
    let digits = *digits;
    check_digits(digits)?;
    let counter = extrapolation
        .as_ref()
        .map(|x| OutsideCounter::new(x, FIELD_MARGIN, *rotation));
    let counter = counter.as_ref();
    let (mag_column, skip_bad) = (mag_column.as_str(), *skip_bad);
    let (reader, idx, mut out) = open_io(input, output, options)?;
    let base = reader.base;
    let werr = |e: csv::Error| Error::Io {
        path: output.into(),
        error: io::Error::other(e.to_string()),
    };
    let ioerr = |e: io::Error| Error::Io {
        path: output.into(),
        error: e,
    };
    {
        let mut header = reader.headers().clone();
        header.push_field(mag_column.as_bytes());
        let mut w = csv::WriterBuilder::new().from_writer(&mut out);
        w.write_byte_record(&header).map_err(werr)?;
        w.flush().map_err(ioerr)?;
    }
    let ap = params.applier().rotated(*rotation);
    let mut summary = ApplySummary::default();
    let blocks = match route {
        Route::Fast(sizes) => fast::Blocks::new(reader, sizes),
        Route::Exact => Err(Box::new(reader)),
    };
    let exact = ApplyExact {
        ap: &ap,
        idx,
        vector,
        input,
        output,
        skip_bad,
        counter,
        digits,
    };
    match blocks {
        Err(mut reader) => {
            exact.run(&mut reader, &mut out, &mut summary, &|b| b + base, progress)?;
        }
        Ok(blocks) => {
            // The vector component written in place of each field, if any.
            let mut slot = vec![None; blocks.width()];
            let mut wanted = vec![false; blocks.width()];
            for (i, &k) in idx.iter().enumerate().rev() {
                slot[k] = Some(i);
                wanted[k] = true;
            }
            let pool = fast::Pool::<Vec<u8>>::default();
            let part = |piece: &[u8]| {
                let mut text = pool.take();
                text.clear();
                text.reserve(piece.len() + piece.len() / 2);
                let mut problems: Vec<ApplyProblem> = Vec::new();
                let mut rows = 0u64;
                let mut outside = [0u64; 2];
                let mut buf = ryu::Buffer::new();
                let breaks = fast::scan(piece, &wanted, |line, bytes, ends, values| {
                    let mut m = [0.0; 3];
                    for i in 0..3 {
                        let v = values[idx[i]];
                        let v = if v.is_nan() {
                            parse_field(fast::field(bytes, ends, idx[i]))
                        } else {
                            Ok(v)
                        };
                        match v {
                            Ok(v) => m[i] = v,
                            Err(e) => return problems.push((line, Some(i), e)),
                        }
                    }
                    let b = ap.apply(m);
                    let mag = crate::model::norm(b);
                    if !mag.is_finite() {
                        // Writing inf or NaN would be silently wrong output.
                        return problems.push((line, None, OVERFLOW.to_string()));
                    }
                    if let Some(c) = counter {
                        let (d, f) = c.check(b, mag);
                        outside[0] += u64::from(d);
                        outside[1] += u64::from(f);
                    }
                    // The csv crate writes these fields unquoted: none holds
                    // a comma, quote or line break.
                    for (k, s) in slot.iter().enumerate() {
                        if k > 0 {
                            text.push(b',');
                        }
                        match s {
                            Some(i) => push_number(&mut text, &mut buf, b[*i], digits),
                            None => text.extend_from_slice(fast::field(bytes, ends, k)),
                        }
                    }
                    text.push(b',');
                    push_number(&mut text, &mut buf, mag, digits);
                    text.push(b'\n');
                    rows += 1;
                })?;
                Ok(((text, problems, rows, outside), breaks))
            };
            let piece = blocks.piece();
            let process = |block: &[u8]| fast::parse_block(block, piece, part);
            let ioerr = |e: io::Error| Error::Io {
                path: output.into(),
                error: e,
            };
            let out_ref = &mut out;
            let summary_ref = &mut summary;
            let consume = |parts: Vec<(u64, ApplyPart)>, first_line: u64, _end: u64| {
                for (before, (_, problems, _, _)) in &parts {
                    for (line, col, message) in problems {
                        let line = first_line + before + line;
                        let column = col.map(|i| vector[i].as_str());
                        if !skip_bad {
                            return Err(data_err(input, line, column, message.as_str()));
                        }
                        summary_ref.skip(SkippedRow {
                            line,
                            reason: match column {
                                Some(c) => format!("column '{c}': {message}"),
                                None => message.clone(),
                            },
                        });
                    }
                }
                for (_, (text, _, rows, outside)) in parts {
                    summary_ref.rows += rows;
                    summary_ref.outside_directions += outside[0];
                    summary_ref.outside_field += outside[1];
                    out_ref.write_all(&text).map_err(ioerr)?;
                    pool.give(text);
                }
                Ok(())
            };
            if let fast::Outcome::Fallback(mut fb) =
                fast::drive(blocks, process, consume, progress)?
            {
                let at = fb.offsets();
                exact.run(&mut fb.input, &mut out, &mut summary, &at, progress)?;
            }
        }
    }
    if summary.rows == 0 && summary.skipped_rows > 0 {
        // An output of only a header would pass for a calibrated log.
        let first = &summary.skipped[0];
        return Err(data_err(
            input,
            first.line,
            None,
            format!(
                "no row could be calibrated: all {} data rows are malformed, this one first: {}",
                summary.skipped_rows, first.reason
            ),
        ));
    }
    out.commit()?;
    Ok(summary)
}

/// Refuses more decimal places than [`MAX_DIGITS`].
fn check_digits(digits: Option<usize>) -> Result<()> {
    match digits {
        Some(d) if d > MAX_DIGITS => Err(Error::option(
            "digits",
            format!("{d} decimal places: at most {MAX_DIGITS} (an f64 holds about 16 significant digits)"),
        )),
        _ => Ok(()),
    }
}

/// The csv-crate path of [`apply_impl`].
pub(super) struct ApplyExact<'a> {
    ap: &'a crate::model::Applier<'a>,
    idx: [usize; 3],
    vector: &'a [String; 3],
    input: &'a Path,
    output: &'a Path,
    skip_bad: bool,
    counter: Option<&'a OutsideCounter>,
    digits: Option<usize>,
}

impl ApplyExact<'_> {
    /// Rows are read in batches on the calling thread while the previous
    /// batch is calibrated and formatted in parallel ([`pipelined`]); `at`
    /// maps the reader's byte offsets to the file's.
    fn run(
        &self,
        reader: &mut CsvInput,
        out: &mut AtomicFile,
        summary: &mut ApplySummary,
        at: &dyn Fn(u64) -> u64,
        progress: &mut dyn FnMut(u64),
    ) -> Result<()> {
        let (ap, idx, vector, input, output, skip_bad, counter) = (
            self.ap,
            self.idx,
            self.vector,
            self.input,
            self.output,
            self.skip_bad,
            self.counter,
        );
        let digits = self.digits;
        let werr = |e: csv::Error| Error::Io {
            path: output.into(),
            error: io::Error::other(e.to_string()),
        };
        let ioerr = |e: io::Error| Error::Io {
            path: output.into(),
            error: e,
        };
        // One part of a batch: its CSV text, its malformed rows and the
        // rows outside what the fit saw.
        type Part = (Vec<u8>, Vec<RowProblem>, [u64; 2]);
        let process_part = |first: usize, part: &[csv::ByteRecord]| -> Result<Part> {
            let mut w = csv::WriterBuilder::new().from_writer(Vec::with_capacity(part.len() * 96));
            let mut problems = Vec::new();
            let mut outside = [0u64; 2];
            let mut scratch = Vec::new();
            let mut row = csv::ByteRecord::new();
            let mut buf = [
                ryu::Buffer::new(),
                ryu::Buffer::new(),
                ryu::Buffer::new(),
                ryu::Buffer::new(),
            ];
            'rows: for (j, rec) in part.iter().enumerate() {
                let mut m = [0.0; 3];
                for i in 0..3 {
                    match parse_field(&rec[idx[i]]) {
                        Ok(v) => m[i] = v,
                        Err(message) => {
                            problems.push(RowProblem {
                                index: first + j,
                                line: record_line(rec),
                                column: Some(vector[i].clone()),
                                message,
                            });
                            continue 'rows;
                        }
                    }
                }
                let b = ap.apply(m);
                let mag = crate::model::norm(b);
                if !mag.is_finite() {
                    // Writing inf or NaN would be silently wrong output.
                    problems.push(RowProblem {
                        index: first + j,
                        line: record_line(rec),
                        column: None,
                        message: OVERFLOW.to_string(),
                    });
                    continue 'rows;
                }
                if let Some(c) = counter {
                    let (d, f) = c.check(b, mag);
                    outside[0] += u64::from(d);
                    outside[1] += u64::from(f);
                }
                row.clear();
                for (k, field) in rec.iter().enumerate() {
                    match idx.iter().position(|&c| c == k) {
                        Some(i) => row.push_field(number(&mut scratch, &mut buf[i], b[i], digits)),
                        None => row.push_field(field),
                    }
                }
                row.push_field(number(&mut scratch, &mut buf[3], mag, digits));
                w.write_byte_record(&row).map_err(werr)?;
            }
            let bytes = w.into_inner().map_err(|e| ioerr(e.into_error()))?;
            Ok((bytes, problems, outside))
        };
        let process = |records: &[csv::ByteRecord]| -> (usize, Vec<Result<Part>>) {
            let parts = records
                .par_chunks(PART)
                .enumerate()
                .map(|(c, part)| process_part(c * PART, part))
                .collect();
            (records.len(), parts)
        };
        pipelined(reader, process, |(records, parts), read_errors, bytes| {
            let parts = parts.into_iter().collect::<Result<Vec<_>>>()?;
            let problems = parts.iter().flat_map(|(_, p, _)| p.iter());
            for event in in_order(read_errors, problems) {
                match event {
                    Event::Read(Error::Data { line, message, .. }) if skip_bad => {
                        summary.skip(SkippedRow {
                            line,
                            reason: message,
                        })
                    }
                    Event::Row(p) if skip_bad => summary.skip(SkippedRow {
                        line: p.line,
                        reason: p.reason(),
                    }),
                    Event::Read(e) => return Err(e),
                    Event::Row(p) => {
                        return Err(data_err(
                            input,
                            p.line,
                            p.column.as_deref(),
                            p.message.clone(),
                        ))
                    }
                }
            }
            let malformed: usize = parts.iter().map(|(_, p, _)| p.len()).sum();
            summary.rows += (records - malformed) as u64;
            for (text, _, outside) in &parts {
                summary.outside_directions += outside[0];
                summary.outside_field += outside[1];
                out.write_all(text).map_err(ioerr)?;
            }
            progress(at(bytes));
            Ok(())
        })?;
        Ok(())
    }
}

/// The input and output of an apply run: refuses an output that is the
/// input, opens the input past `skip_lines`, finds the vector columns,
/// refuses a header that already has the magnitude column, and creates the
/// output (exclusively, under a temporary name until it is complete).
fn open_io(
    input: &Path,
    output: &Path,
    options: &ApplyOptions,
) -> Result<(CsvInput, [usize; 3], AtomicFile)> {
    ensure_distinct(output, &[input])?;
    let reader = CsvInput::open_skipping(input, options.skip_lines)?;
    let idx = [
        reader.column(&options.vector[0])?,
        reader.column(&options.vector[1])?,
        reader.column(&options.vector[2])?,
    ];
    let mag_column = options.mag_column.as_str();
    if reader.header_names().iter().any(|h| h == mag_column) {
        return Err(data_err(
            input,
            reader.header_line(),
            Some(mag_column),
            "the input already has a column of this name; choose another name for the calibrated magnitude",
        ));
    }
    let out = AtomicFile::create(output)?;
    Ok((reader, idx, out))
}

/// [`apply`] for a calibration with covariates ([`ApplyDrift`]). A serial
/// csv-crate pass (no fast path yet); the output has the layout of
/// [`apply`]'s. Returns the summary and the counts of values outside the
/// range (under [`crate::model::covariate::Outside::Error`] the first one
/// is an error naming its line).
fn apply_drift(
    params: &Params,
    covariates: &[crate::model::covariate::Covariate],
    columns: &[String],
    outside: crate::model::covariate::Outside,
    input: &Path,
    output: &Path,
    options: &ApplyOptions,
) -> Result<(ApplySummary, Vec<u64>)> {
    use crate::model::covariate::Outside;
    check_digits(options.digits)?;
    let corrector =
        crate::model::corrector::Corrector::new(params, covariates, outside, options.rotation);
    let counter = options
        .extrapolation
        .as_ref()
        .map(|x| OutsideCounter::new(x, FIELD_MARGIN, options.rotation));
    let (mut reader, idx, mut out) = open_io(input, output, options)?;
    let cidx = columns
        .iter()
        .map(|c| reader.column(c))
        .collect::<Result<Vec<usize>>>()?;
    let werr = |e: csv::Error| Error::Io {
        path: output.into(),
        error: io::Error::other(e.to_string()),
    };
    let mut summary = ApplySummary::default();
    let mut counts = vec![0u64; covariates.len()];
    {
        let mut w = csv::WriterBuilder::new().from_writer(&mut out);
        let mut header = reader.headers().clone();
        header.push_field(options.mag_column.as_bytes());
        w.write_byte_record(&header).map_err(werr)?;
        let mut rec = csv::ByteRecord::new();
        let mut row = csv::ByteRecord::new();
        let mut buf = ryu::Buffer::new();
        let mut scratch = Vec::new();
        let mut values = vec![0.0; covariates.len()];
        while reader.next_record(&mut rec)? {
            let line = record_line(&rec);
            let field = |k: usize, name: &str| -> std::result::Result<f64, (String, String)> {
                let bytes = rec.get(k).ok_or_else(|| {
                    (
                        name.to_string(),
                        "the row has no field in this column".to_string(),
                    )
                })?;
                parse_field(bytes).map_err(|e| (name.to_string(), e))
            };
            let parsed = (|| {
                let mut m = [0.0; 3];
                for i in 0..3 {
                    m[i] = field(idx[i], &options.vector[i])?;
                }
                for (c, cov) in covariates.iter().enumerate() {
                    let v = field(cidx[c], &columns[c])?;
                    if cov.offset_of(v, outside).1 {
                        if outside == Outside::Error {
                            return Err((
                                columns[c].clone(),
                                format!(
                                    "{} {v} is outside the fitted range {} to {} {} (`outside` error)",
                                    cov.kind, cov.range[0], cov.range[1], cov.unit
                                ),
                            ));
                        }
                        counts[c] += 1;
                    }
                    values[c] = v;
                }
                Ok(m)
            })();
            let m = match parsed {
                Ok(m) => m,
                Err((column, message)) => {
                    if !options.skip_bad {
                        return Err(data_err(input, line, Some(&column), message));
                    }
                    summary.skip(SkippedRow {
                        line,
                        reason: format!("column '{column}': {message}"),
                    });
                    continue;
                }
            };
            let b = corrector.apply(&values, m);
            let mag = crate::model::norm(b);
            if !mag.is_finite() {
                if !options.skip_bad {
                    return Err(data_err(input, line, None, OVERFLOW));
                }
                summary.skip(SkippedRow {
                    line,
                    reason: OVERFLOW.to_string(),
                });
                continue;
            }
            if let Some(c) = &counter {
                let (d, f) = c.check(b, mag);
                summary.outside_directions += u64::from(d);
                summary.outside_field += u64::from(f);
            }
            row.clear();
            for (k, f) in rec.iter().enumerate() {
                match idx.iter().position(|&i| i == k) {
                    Some(i) => row.push_field(number(&mut scratch, &mut buf, b[i], options.digits)),
                    None => row.push_field(f),
                }
            }
            row.push_field(number(&mut scratch, &mut buf, mag, options.digits));
            w.write_byte_record(&row).map_err(werr)?;
            summary.rows += 1;
        }
        w.flush().map_err(|e| Error::Io {
            path: output.into(),
            error: e,
        })?;
    }
    out.commit()?;
    Ok((summary, counts))
}
