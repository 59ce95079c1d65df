//! Reading samples: the batched, pipelined csv-crate path, the
//! block-parallel fast path for plain numeric CSV (`fast.rs`) and the
//! switch between them at the first block the fast path does not handle.

use super::fast;
use super::input::*;
use crate::error::{Error, Result};
use crate::samples::{Column, VectorReference};
use rayon::prelude::*;
use std::io::Read;
use std::path::{Path, PathBuf};

/// Records read per batch of [`pipelined`].
pub(super) const BATCH: usize = 16 * 1024;
/// Records per parallel part of a batch.
pub(super) const PART: usize = 2048;

/// 1-based line of a record.
#[inline]
pub(super) fn record_line(rec: &csv::ByteRecord) -> u64 {
    rec.position().map(|p| p.line()).unwrap_or(0)
}

/// A batch of records read by [`pipelined`]: the first `len` of `records`
/// (kept between batches so that their buffers are reused), and the read
/// errors met, each with the index of the record it came before.
#[derive(Default)]
pub(super) struct Batch {
    pub(super) records: Vec<csv::ByteRecord>,
    pub(super) len: usize,
    pub(super) errors: Vec<(usize, Error)>,
    /// Input bytes read up to the end of the batch.
    pub(super) bytes: u64,
}

/// Reads `input` in batches on this thread while a second thread runs
/// `process` (which may use rayon) on the previous batch, then gives each
/// result, in input order, to `consume` with the batch's read errors and the
/// bytes read so far. Reading stops at the first read error that is not
/// [`Error::Data`] (it reaches `consume`, which decides); memory stays at
/// two batches whatever the input's length. `consume` returning an error
/// stops everything.
pub(super) fn pipelined<T, P, C>(input: &mut CsvInput, process: P, mut consume: C) -> Result<()>
where
    T: Send,
    P: Fn(&[csv::ByteRecord]) -> T + Sync,
    C: FnMut(T, Vec<(usize, Error)>, u64) -> Result<()>,
{
    let (to_worker, worker_in) = std::sync::mpsc::sync_channel::<Batch>(1);
    let (worker_out, from_worker) = std::sync::mpsc::sync_channel::<(Batch, T)>(1);
    std::thread::scope(|scope| {
        // Owned by this closure, so that returning (at the end or on an
        // error) closes both channels and the worker ends before the scope
        // joins it.
        let (to_worker, from_worker) = (to_worker, from_worker);
        let process = &process;
        scope.spawn(move || {
            for batch in worker_in {
                let out = process(&batch.records[..batch.len]);
                if worker_out.send((batch, out)).is_err() {
                    break;
                }
            }
        });
        // Two batches circulate: one being read here, one being processed.
        let mut free = vec![Batch::default(), Batch::default()];
        let mut in_flight = 0;
        let mut done = false;
        loop {
            if !done {
                if let Some(mut batch) = free.pop() {
                    done = fill(input, &mut batch);
                    to_worker
                        .send(batch)
                        .expect("the worker runs until its input closes");
                    in_flight += 1;
                    continue;
                }
            }
            if in_flight == 0 {
                return Ok(());
            }
            let (mut batch, out) = from_worker
                .recv()
                .expect("the worker answers every batch it receives");
            in_flight -= 1;
            consume(out, std::mem::take(&mut batch.errors), batch.bytes)?;
            free.push(batch);
        }
    })
}

/// Reads up to [`BATCH`] records into `batch`; returns whether the input
/// is finished (its end, or a read error other than [`Error::Data`]).
pub(super) fn fill(input: &mut CsvInput, batch: &mut Batch) -> bool {
    batch.len = 0;
    batch.errors.clear();
    let mut finished = false;
    while batch.len < BATCH {
        if batch.records.len() == batch.len {
            batch.records.push(csv::ByteRecord::new());
        }
        match input.next_record(&mut batch.records[batch.len]) {
            Ok(true) => batch.len += 1,
            Ok(false) => {
                finished = true;
                break;
            }
            Err(e @ Error::Data { .. }) => {
                batch.errors.push((batch.len, e));
                if batch.errors.len() >= BATCH {
                    // Bounded, even if the reader keeps failing at one place.
                    break;
                }
            }
            Err(e) => {
                batch.errors.push((batch.len, e));
                finished = true;
                break;
            }
        }
    }
    batch.bytes = input.reader.position().byte();
    finished
}

/// A malformed row found by a parallel part: its index in the batch, line,
/// column and what is wrong.
pub(super) struct RowProblem {
    pub(super) index: usize,
    pub(super) line: u64,
    /// The column, when the problem is in one field.
    pub(super) column: Option<String>,
    pub(super) message: String,
}

impl RowProblem {
    /// What a skipped row's entry says.
    pub(super) fn reason(&self) -> String {
        match &self.column {
            Some(c) => format!("column '{c}': {}", self.message),
            None => self.message.clone(),
        }
    }
}

/// The samples parsed from one part of a batch.
pub(super) struct ParsedPart {
    pub(super) m: Vec<[f64; 3]>,
    pub(super) f: Vec<f64>,
    pub(super) lines: Vec<u64>,
    /// The [`Beside`] columns' values, row after row.
    pub(super) beside: Vec<f64>,
    pub(super) problems: Vec<RowProblem>,
}

impl ParsedPart {
    fn with_capacity(n: usize) -> Self {
        ParsedPart {
            m: Vec::with_capacity(n),
            f: Vec::with_capacity(n),
            lines: Vec::with_capacity(n),
            beside: Vec::new(),
            problems: Vec::new(),
        }
    }
}

/// The columns read on the same rows as the samples
/// ([`Columns::temperature`], [`Columns::time`],
/// [`Columns::reference_vector`], in that order): their indices in the
/// record, and the values kept so far, one vector per column kind.
#[derive(Default)]
pub(super) struct Beside {
    pub(super) idx: Vec<usize>,
    temperature: Option<Vec<f64>>,
    time: Option<Vec<f64>>,
    reference: Option<Vec<[f64; 3]>>,
}

/// At most five columns are read beside the samples (temperature, time,
/// three reference components).
pub(super) const MAX_BESIDE: usize = 5;

impl Beside {
    /// The columns `cols` names beside the samples, found in `input`'s
    /// header, with their names appended to `names` (for messages).
    pub(super) fn new<'a>(
        input: &CsvInput,
        cols: &'a Columns,
        names: &mut Vec<&'a str>,
    ) -> Result<Beside> {
        let mut b = Beside::default();
        let mut add = |name: &'a str| -> Result<()> {
            b.idx.push(input.column(name)?);
            names.push(name);
            Ok(())
        };
        if let Some(c) = &cols.temperature {
            add(&c.name)?;
        }
        if let Some(c) = &cols.time {
            add(&c.name)?;
        }
        if let Some(r) = &cols.reference_vector {
            for c in r {
                add(c)?;
            }
        }
        b.temperature = cols.temperature.as_ref().map(|_| Vec::new());
        b.time = cols.time.as_ref().map(|_| Vec::new());
        b.reference = cols.reference_vector.as_ref().map(|_| Vec::new());
        Ok(b)
    }

    /// Keeps the values of the rows in `flat` (row after row, in the order
    /// of `idx`).
    fn extend(&mut self, flat: &[f64]) {
        let w = self.idx.len();
        if w == 0 {
            return;
        }
        for row in flat.chunks_exact(w) {
            let mut k = 0;
            if let Some(t) = &mut self.temperature {
                t.push(row[k]);
                k += 1;
            }
            if let Some(t) = &mut self.time {
                t.push(row[k]);
                k += 1;
            }
            if let Some(r) = &mut self.reference {
                r.push([row[k], row[k + 1], row[k + 2]]);
            }
        }
    }

    fn reserve_exact(&mut self, n: usize) {
        for v in [&mut self.temperature, &mut self.time]
            .into_iter()
            .flatten()
        {
            v.reserve_exact(n);
        }
        if let Some(r) = &mut self.reference {
            r.reserve_exact(n);
        }
    }

    /// Where the reference vector's components start in a row of values,
    /// when it is read and its magnitude is the scalar reference (no
    /// reference column, no constant field).
    fn magnitude_at(&self, options: &ReadOptions) -> Option<usize> {
        let c = &options.columns;
        let from_vector = c.reference.is_none() && options.field.is_none();
        (from_vector && self.reference.is_some())
            .then(|| self.temperature.is_some() as usize + self.time.is_some() as usize)
    }

    /// Moves the values into `table`'s columns.
    fn finish(self, cols: &Columns, table: &mut Samples) {
        let column = |c: &Option<NamedColumn>, values: Option<Vec<f64>>| {
            Some(Column {
                name: c.as_ref()?.name.clone(),
                unit: c.as_ref()?.unit.clone(),
                values: values?,
            })
        };
        table.temperature = column(&cols.temperature, self.temperature);
        table.time = column(&cols.time, self.time);
        if let (Some(columns), Some(values)) = (&cols.reference_vector, self.reference) {
            table.reference = Some(VectorReference {
                values,
                columns: columns.clone(),
            });
        }
    }
}

/// A read error or a malformed row, in input order.
pub(super) enum Event<'a> {
    Read(Error),
    Row(&'a RowProblem),
}

/// The read errors and row problems of a batch in input order (a read error
/// at index i came before record i).
pub(super) fn in_order<'a>(
    read: Vec<(usize, Error)>,
    rows: impl Iterator<Item = &'a RowProblem>,
) -> Vec<Event<'a>> {
    let mut rows = rows.peekable();
    let mut events = Vec::new();
    for (index, e) in read {
        while let Some(p) = rows.next_if(|p| p.index < index) {
            events.push(Event::Row(p));
        }
        events.push(Event::Read(e));
    }
    events.extend(rows.map(Event::Row));
    events
}

/// Indices of the three vector columns and of the reference column (`None`
/// when a constant field replaces it) named by `options`, with the checks
/// of a constant field.
pub fn sample_columns(
    input: &CsvInput,
    options: &ReadOptions,
) -> Result<([usize; 3], Option<usize>)> {
    let cols = &options.columns;
    let idx = [
        input.column(&cols.vector[0])?,
        input.column(&cols.vector[1])?,
        input.column(&cols.vector[2])?,
    ];
    let fidx = match (&cols.reference, options.field) {
        (_, Some(field)) => {
            if !(field.is_finite() && field > 0.0) {
                return Err(Error::option(
                    "field",
                    format!("the field magnitude must be a positive number, got {field}"),
                ));
            }
            None
        }
        (Some(name), None) => Some(input.column(name)?),
        (None, None) if cols.reference_vector.is_some() => None,
        (None, None) => {
            return Err(Error::option(
                "columns",
                "no reference: name a reference column or give a constant field",
            ))
        }
    };
    Ok((idx, fidx))
}

/// The magnitude of the reference vector at `values[k..k + 3]`, the scalar
/// reference of its row: a positive finite number, or what is wrong.
fn vector_magnitude(values: &[f64], k: usize) -> std::result::Result<f64, String> {
    let v = [values[k], values[k + 1], values[k + 2]];
    let f = crate::model::norm(v);
    if f > 0.0 && f.is_finite() {
        Ok(f)
    } else {
        Err(format!(
            "the reference vector ({}, {}, {}) has no usable magnitude ({f})",
            v[0], v[1], v[2]
        ))
    }
}

/// Which reader [`read_samples_impl`] and [`apply_impl`] use.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Route {
    /// The block-parallel fast path ([`fast`]), falling back to the csv
    /// crate where it must.
    Fast(fast::Sizes),
    /// The csv crate only: the reference the fast path is tested against.
    Exact,
}

/// The reading of [`read_samples`] from an open reader; `file_len` (when
/// known) sizes the table once.
pub(super) fn read_samples_with_progress_from(
    reader: Box<dyn Read>,
    path: &Path,
    options: &ReadOptions,
    file_len: Option<u64>,
    progress: &mut dyn FnMut(u64),
) -> Result<Samples> {
    let route = if options.exact {
        Route::Exact
    } else {
        Route::Fast(match options.block_sizes {
            Some((block, piece)) => fast::Sizes {
                block: block.max(1),
                piece,
            },
            None => fast::Sizes::DEFAULT,
        })
    };
    read_samples_impl(reader, path, options, file_len, progress, route)
}

/// What [`read_samples_impl`] fills: the table, and whether its vectors have
/// been reserved.
pub(super) struct Filling<'a> {
    pub(super) table: Samples,
    pub(super) beside: Beside,
    pub(super) reserved: bool,
    pub(super) file_len: Option<u64>,
    pub(super) path: &'a Path,
    pub(super) skip_bad: bool,
}

impl Filling<'_> {
    /// Reserves the table once, from the file's size and the bytes per row
    /// seen so far, instead of doubling: at 10^7 rows doubling would copy
    /// and, for a moment, hold up to twice the table.
    fn reserve(&mut self, rows: usize, bytes: u64) {
        if self.reserved {
            return;
        }
        self.reserved = true;
        if let (Some(len), true) = (self.file_len, rows > 0 && bytes > 0) {
            let estimate = (len as f64 / (bytes as f64 / rows as f64) * 1.02) as usize + 1024;
            self.table.m.reserve_exact(estimate);
            self.table.f.reserve_exact(estimate);
            self.table.lines.reserve_exact(estimate);
            self.beside.reserve_exact(estimate);
        }
    }

    /// A malformed row: skipped (recorded) with `skip_bad`, else the error.
    fn problem(&mut self, line: u64, column: Option<&str>, message: &str) -> Result<()> {
        if self.skip_bad {
            self.table.skip(SkippedRow {
                line,
                reason: match column {
                    Some(c) => format!("column '{c}': {message}"),
                    None => message.to_string(),
                },
            });
            Ok(())
        } else {
            Err(data_err(self.path, line, column, message))
        }
    }
}

/// The samples parsed from one piece of a block by the fast path, with
/// lines counted from the piece's start (line breaks before the row).
#[derive(Default)]
pub(super) struct FastPart {
    pub(super) m: Vec<[f64; 3]>,
    pub(super) f: Vec<f64>,
    pub(super) lines: Vec<u64>,
    /// The [`Beside`] columns' values, row after row.
    pub(super) beside: Vec<f64>,
    /// Line, index into the column names, message.
    pub(super) problems: Vec<(u64, usize, String)>,
}

impl FastPart {
    /// Empties it for reuse, keeping the buffers.
    fn clear(&mut self) {
        self.m.clear();
        self.f.clear();
        self.lines.clear();
        self.beside.clear();
        self.problems.clear();
    }
}

/// [`read_samples_with_progress_from`] on either path: the header and
/// columns first, then the fast path ([`fast::drive`]) until the end or
/// until a block it does not handle, and from there (or from the start on
/// the exact path) the csv-crate path ([`read_exact`]).
pub(super) fn read_samples_impl(
    reader: Box<dyn Read>,
    path: &Path,
    options: &ReadOptions,
    file_len: Option<u64>,
    progress: &mut dyn FnMut(u64),
    which: Route,
) -> Result<Samples> {
    let input = CsvInput::from_reader_skipping(reader, path, options.skip_lines)?;
    let base = input.base;
    let cols = &options.columns;
    let (idx, fidx) = sample_columns(&input, options)?;
    let mut names: Vec<&str> = cols
        .vector
        .iter()
        .map(String::as_str)
        .chain(cols.reference.as_deref())
        .collect();
    // The beside columns' names follow in `names`, from index `first`.
    let first = names.len();
    let beside = Beside::new(&input, cols, &mut names)?;
    let bidx = beside.idx.clone();
    let magnitude_at = beside.magnitude_at(options);
    let mut fill = Filling {
        table: Samples::default(),
        beside,
        reserved: false,
        file_len,
        path,
        skip_bad: options.skip_bad,
    };
    let field = options.field.unwrap_or(1.0);
    let blocks = match which {
        Route::Fast(sizes) => fast::Blocks::new(input, sizes),
        Route::Exact => Err(Box::new(input)),
    };
    match blocks {
        Err(mut input) => read_exact(
            &mut input,
            &idx,
            fidx,
            field,
            (&bidx, first, magnitude_at),
            &names,
            &mut fill,
            &|b| b + base,
            progress,
        )?,
        Ok(blocks) => {
            let mut wanted = vec![false; blocks.width()];
            for k in idx.iter().chain(&fidx).chain(&bidx) {
                wanted[*k] = true;
            }
            // A field's value: the scan's, or (when it is not a plain
            // decimal) `parse_field`'s with its message.
            let value = |bytes: &[u8], ends: &[usize], values: &[f64], k: usize| {
                let v = values[k];
                if v.is_nan() {
                    parse_field(fast::field(bytes, ends, k))
                } else {
                    Ok(v)
                }
            };
            let pool = fast::Pool::<FastPart>::default();
            let part = |piece: &[u8]| {
                let mut out = pool.take();
                // A row has at least 8 bytes ("1,2,3,4\n"), and plain logger
                // rows about 40: sized for the piece, so this rarely grows.
                let rows = piece.len() / 24 + 16;
                out.m.reserve(rows);
                out.f.reserve(rows);
                out.lines.reserve(rows);
                let breaks = fast::scan(piece, &wanted, |line, bytes, ends, values| {
                    let mut m = [0.0; 3];
                    for i in 0..3 {
                        match value(bytes, ends, values, idx[i]) {
                            Ok(v) => m[i] = v,
                            Err(e) => return out.problems.push((line, i, e)),
                        }
                    }
                    let f = match fidx {
                        Some(j) => match value(bytes, ends, values, j) {
                            Ok(f) if f <= 0.0 => {
                                let e = format!("the reference magnitude {f} is not positive");
                                return out.problems.push((line, 3, e));
                            }
                            Ok(f) => f,
                            Err(e) => return out.problems.push((line, 3, e)),
                        },
                        None => field,
                    };
                    let mut extra = [0.0; MAX_BESIDE];
                    for (i, &j) in bidx.iter().enumerate() {
                        match value(bytes, ends, values, j) {
                            Ok(v) => extra[i] = v,
                            Err(e) => return out.problems.push((line, first + i, e)),
                        }
                    }
                    let f = match magnitude_at.map(|k| vector_magnitude(&extra, k)) {
                        Some(Ok(f)) => f,
                        Some(Err(e)) => {
                            return out
                                .problems
                                .push((line, first + magnitude_at.unwrap_or(0), e))
                        }
                        None => f,
                    };
                    out.m.push(m);
                    out.f.push(f);
                    out.lines.push(line);
                    out.beside.extend_from_slice(&extra[..bidx.len()]);
                })?;
                Ok((out, breaks))
            };
            let piece = blocks.piece();
            let process = |block: &[u8]| fast::parse_block(block, piece, part);
            let consume = |parts: Vec<(u64, FastPart)>, first_line: u64, end: u64| {
                let rows = parts
                    .iter()
                    .map(|(_, p)| p.m.len() + p.problems.len())
                    .sum();
                fill.reserve(rows, end);
                for (before, p) in &parts {
                    for (line, col, message) in &p.problems {
                        fill.problem(first_line + before + line, Some(names[*col]), message)?;
                    }
                }
                let t = &mut fill.table;
                for (before, mut p) in parts {
                    t.m.extend_from_slice(&p.m);
                    t.f.extend_from_slice(&p.f);
                    let base = first_line + before;
                    t.lines.extend(p.lines.iter().map(|l| base + l));
                    fill.beside.extend(&p.beside);
                    p.clear();
                    pool.give(p);
                }
                Ok(())
            };
            if let fast::Outcome::Fallback(mut fb) =
                fast::drive(blocks, process, consume, progress)?
            {
                let at = fb.offsets();
                read_exact(
                    &mut fb.input,
                    &idx,
                    fidx,
                    field,
                    (&bidx, first, magnitude_at),
                    &names,
                    &mut fill,
                    &at,
                    progress,
                )?;
            }
        }
    }
    let mut table = fill.table;
    fill.beside.finish(cols, &mut table);
    if table.m.is_empty() {
        let what = if table.skipped_rows == 0 {
            "the file has a header but no data rows".to_string()
        } else {
            format!("all {} data rows are malformed", table.skipped_rows)
        };
        return Err(data_err(path, 0, None, what));
    }
    Ok(table)
}

/// The csv-crate path of [`read_samples_impl`]: rows are read in batches on
/// this thread while the previous batch is parsed in parallel
/// ([`pipelined`]); `at` maps the reader's byte offsets to the file's.
#[allow(clippy::too_many_arguments)]
pub(super) fn read_exact(
    input: &mut CsvInput,
    idx: &[usize; 3],
    fidx: Option<usize>,
    field: f64,
    (bidx, first, magnitude_at): (&[usize], usize, Option<usize>),
    names: &[&str],
    fill: &mut Filling,
    at: &dyn Fn(u64) -> u64,
    progress: &mut dyn FnMut(u64),
) -> Result<()> {
    // One row: the three readings, the reference and the beside columns'
    // values, or the column (index into `names`) and what is wrong.
    type Row = ([f64; 3], f64, [f64; MAX_BESIDE]);
    let parse_row = |rec: &csv::ByteRecord| -> Result<Row, (usize, String)> {
        let mut m = [0.0; 3];
        for i in 0..3 {
            m[i] = parse_field(&rec[idx[i]]).map_err(|e| (i, e))?;
        }
        let f = match fidx {
            Some(j) => {
                let f = parse_field(&rec[j]).map_err(|e| (3, e))?;
                if f <= 0.0 {
                    return Err((3, format!("the reference magnitude {f} is not positive")));
                }
                f
            }
            None => field,
        };
        let mut extra = [0.0; MAX_BESIDE];
        for (i, &j) in bidx.iter().enumerate() {
            extra[i] = parse_field(&rec[j]).map_err(|e| (first + i, e))?;
        }
        let f = match magnitude_at {
            Some(k) => vector_magnitude(&extra, k).map_err(|e| (first + k, e))?,
            None => f,
        };
        Ok((m, f, extra))
    };
    let process = |records: &[csv::ByteRecord]| -> Vec<ParsedPart> {
        records
            .par_chunks(PART)
            .enumerate()
            .map(|(c, part)| {
                let mut out = ParsedPart::with_capacity(part.len());
                for (j, rec) in part.iter().enumerate() {
                    let line = record_line(rec);
                    match parse_row(rec) {
                        Ok((m, f, extra)) => {
                            out.m.push(m);
                            out.f.push(f);
                            out.lines.push(line);
                            out.beside.extend_from_slice(&extra[..bidx.len()]);
                        }
                        Err((col, message)) => out.problems.push(RowProblem {
                            index: c * PART + j,
                            line,
                            column: Some(names[col].to_string()),
                            message,
                        }),
                    }
                }
                out
            })
            .collect()
    };
    pipelined(input, process, |parts, read_errors, bytes| {
        let bytes = at(bytes);
        let rows: usize = parts.iter().map(|p| p.m.len() + p.problems.len()).sum();
        fill.reserve(rows, bytes);
        let problems = parts.iter().flat_map(|p| p.problems.iter());
        for event in in_order(read_errors, problems) {
            match event {
                Event::Read(Error::Data { line, message, .. }) if fill.skip_bad => {
                    fill.problem(line, None, &message)?
                }
                Event::Row(p) => fill.problem(p.line, p.column.as_deref(), &p.message)?,
                Event::Read(e) => return Err(e),
            }
        }
        let t = &mut fill.table;
        for p in parts {
            t.m.extend_from_slice(&p.m);
            t.f.extend_from_slice(&p.f);
            t.lines.extend_from_slice(&p.lines);
            fill.beside.extend(&p.beside);
        }
        progress(bytes);
        Ok(())
    })
}

/// Where [`read_samples`] reads: a file (`-` for standard input), or an
/// open reader (a file, standard input, bytes in memory) with the name it
/// goes by in errors.
pub enum Source {
    /// A file's path; `-` is standard input.
    Path(PathBuf),
    /// An open reader and the name errors give it.
    Reader {
        /// The CSV text.
        reader: Box<dyn Read>,
        /// Its name in errors (e.g. the file's path).
        name: PathBuf,
    },
}

impl Source {
    /// An open reader named `name` in errors.
    pub fn reader(reader: impl Read + 'static, name: impl Into<PathBuf>) -> Self {
        Source::Reader {
            reader: Box::new(reader),
            name: name.into(),
        }
    }
}

impl From<&Path> for Source {
    fn from(p: &Path) -> Self {
        Source::Path(p.to_path_buf())
    }
}

impl From<&PathBuf> for Source {
    fn from(p: &PathBuf) -> Self {
        Source::Path(p.clone())
    }
}

impl From<PathBuf> for Source {
    fn from(p: PathBuf) -> Self {
        Source::Path(p)
    }
}

impl From<&str> for Source {
    fn from(p: &str) -> Self {
        Source::Path(PathBuf::from(p))
    }
}

/// Reads the samples of CSV text: the columns of [`ReadOptions::columns`]
/// (or a constant field), each sample with its file line. Large files go
/// through the block-parallel fast path for plain numeric CSV, switching
/// to the csv crate at the first block it does not handle (same samples,
/// same errors; [`ReadOptions::exact`] reads with the csv crate only).
/// [`ReadOptions::progress`] is told the input bytes read after each batch
/// of rows (see [`input_len`] for the total).
///
/// ```
/// use fluxcal::csv::{read_samples, ReadOptions, Source};
///
/// let path = std::env::temp_dir().join(format!("fluxcal-doc-{}.csv", std::process::id()));
/// std::fs::write(&path, "t,x,y,z,f\n0,1.5,2,3,49000\n1,4,5,6,49001\n")?;
/// let samples = read_samples(&path, &ReadOptions::default())?;
/// assert_eq!(samples.m, vec![[1.5, 2.0, 3.0], [4.0, 5.0, 6.0]]);
/// assert_eq!(samples.f, vec![49000.0, 49001.0]);
/// assert_eq!(samples.lines, vec![2, 3]); // file line numbers, header = 1
/// std::fs::remove_file(&path)?;
///
/// // The same text from memory, read with the csv crate only.
/// let text = b"x,y,z,f\n1,2,3,4\n".to_vec();
/// let exact = ReadOptions { exact: true, ..ReadOptions::default() };
/// let samples = read_samples(Source::reader(std::io::Cursor::new(text), "memory"), &exact)?;
/// assert_eq!(samples.f, vec![4.0]);
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn read_samples(source: impl Into<Source>, options: &ReadOptions) -> Result<Samples> {
    let mut progress = |b: u64| crate::samples::notify(&options.progress, &b);
    match source.into() {
        Source::Path(path) => {
            let len = options.size_hint.or_else(|| input_len(&path));
            read_samples_with_progress_from(open_input(&path)?, &path, options, len, &mut progress)
        }
        Source::Reader { reader, name } => read_samples_with_progress_from(
            reader,
            &name,
            options,
            options.size_hint,
            &mut progress,
        ),
    }
}
