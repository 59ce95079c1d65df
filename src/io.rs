//! Files: CSV samples in, calibrated CSV out, and the calibration file.
//!
//! CSV input has a header row; the vector columns (default `x,y,z`) and the
//! reference column (default `f`) are found by name. Plain numeric CSV is
//! read by a block-parallel fast path (`io/fast.rs`); anything else, from
//! the first block the fast path does not handle, goes through
//! `csv::ByteRecord`, with the same results and messages either way and no
//! allocation per field on both. A preamble before the header can be
//! skipped (`skip_lines`). Every error names the file, the line (1-based,
//! the file's own numbering: the header is line 1, or the line after a
//! skipped preamble) and, where it applies, the column. Outputs are written
//! to a temporary file in the destination's folder and renamed into place
//! on success, so a failed run never leaves a half-written file or destroys
//! an existing one.

use crate::error::{Error, Result};
use crate::fit::{FitReport, Stage};
use crate::model::{ModelSpec, Params, Structure};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::cell::RefCell;
use std::fs::File;
use std::io::{self, BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::rc::Rc;

mod fast;

/// The path that means standard input or standard output.
pub const STDIO: &str = "-";

/// Names of the columns to read.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Columns {
    /// The three vector components, raw readings.
    pub vector: [String; 3],
    /// The reference magnitude; `None` when the reference is not in the file
    /// (a constant `--field` instead).
    pub reference: Option<String>,
}

impl Default for Columns {
    fn default() -> Self {
        Columns {
            vector: ["x", "y", "z"].map(String::from),
            reference: Some("f".into()),
        }
    }
}

/// How to read samples.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ReadOptions {
    /// Which columns to read.
    pub columns: Columns,
    /// Constant reference magnitude used when `columns.reference` is `None`.
    pub field: Option<f64>,
    /// Skip malformed rows (counting them) instead of failing.
    pub skip_bad: bool,
    /// Lines before the header to ignore (a logger's preamble); line
    /// numbers stay the file's. See [`CsvInput::from_reader_skipping`].
    pub skip_lines: u64,
}

/// A malformed row that was skipped.
#[derive(Debug, Clone, PartialEq)]
pub struct SkippedRow {
    /// 1-based line number.
    pub line: u64,
    /// What was wrong.
    pub reason: String,
}

/// Samples read from a CSV file.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Table {
    /// Raw readings, input units.
    pub m: Vec<[f64; 3]>,
    /// Reference magnitudes.
    pub f: Vec<f64>,
    /// 1-based line number of each sample in the file.
    pub lines: Vec<u64>,
    /// Rows skipped with `skip_bad`.
    pub skipped: Vec<SkippedRow>,
}

fn display(path: &Path) -> PathBuf {
    if path.as_os_str() == STDIO {
        PathBuf::from("<stdin>")
    } else {
        path.to_path_buf()
    }
}

/// Opens a file for reading, or standard input for `-`.
pub fn open_input(path: &Path) -> Result<Box<dyn Read>> {
    if path.as_os_str() == STDIO {
        return Ok(Box::new(io::stdin().lock()));
    }
    let file = File::open(path).map_err(|source| Error::Io {
        path: path.to_path_buf(),
        error: source,
    })?;
    if file.metadata().map(|m| m.is_dir()).unwrap_or(false) {
        return Err(Error::Io {
            path: path.to_path_buf(),
            error: io::Error::new(io::ErrorKind::InvalidInput, "is a directory, not a file"),
        });
    }
    Ok(Box::new(BufReader::with_capacity(1 << 16, file)))
}

fn data_err(path: &Path, line: u64, column: Option<&str>, message: impl Into<String>) -> Error {
    Error::Data {
        path: display(path),
        line,
        column: column.map(String::from),
        message: message.into(),
    }
}

/// Converts a csv crate error into one naming the file and line.
fn csv_err(path: &Path, e: csv::Error) -> Error {
    let line = e.position().map(|p| p.line()).unwrap_or(0);
    let message = match e.kind() {
        csv::ErrorKind::UnequalLengths {
            expected_len, len, ..
        } => {
            format!("this row has {len} fields but the header has {expected_len}")
        }
        csv::ErrorKind::Utf8 { .. } => "not valid UTF-8 text".to_string(),
        _ => e.to_string(),
    };
    // A read error is not a malformed row: it must stop even `skip_bad`
    // (which skips `Error::Data`), or a failing device would loop forever.
    if let csv::ErrorKind::Io(err) = e.kind() {
        return Error::Io {
            path: display(path),
            error: io::Error::new(err.kind(), format!("read error at line {line}: {err}")),
        };
    }
    data_err(path, line, None, message)
}

/// A CSV reader over bytes with the header validated, and the indices of the
/// wanted columns.
pub struct CsvInput {
    path: PathBuf,
    reader: csv::Reader<LineTracked>,
    headers: csv::ByteRecord,
    window: Rc<RefCell<ReadWindow>>,
    /// The header's line in the file.
    header_line: u64,
    /// Bytes of the file before the reader's first byte (a skipped
    /// preamble), so that offsets given for progress are the file's.
    base: u64,
}

impl CsvInput {
    /// Opens `path` (or stdin for `-`) and reads its header.
    pub fn open(path: &Path) -> Result<CsvInput> {
        CsvInput::from_reader(open_input(path)?, path)
    }

    /// Opens `path` (or stdin for `-`), skips its first `lines` lines and
    /// reads the header that follows (see [`CsvInput::from_reader_skipping`]).
    pub fn open_skipping(path: &Path, lines: u64) -> Result<CsvInput> {
        CsvInput::from_reader_skipping(open_input(path)?, path, lines)
    }

    /// Reads the header of an open reader; `path` names it in errors.
    pub fn from_reader(inner: Box<dyn Read>, path: &Path) -> Result<CsvInput> {
        CsvInput::from_reader_at(inner, path, 0, 0)
    }

    /// Ignores the first `lines` lines of an open reader as text, not CSV
    /// (a quote there opens nothing), and reads the header on the next
    /// line; `path` names it in errors. Lines end as the csv crate ends
    /// records: `\n`, `\r\n` or a lone `\r`. Lines keep the file's numbers
    /// (the header is line `lines + 1`). A file of `lines` lines or fewer
    /// is an error that says how many it has.
    pub fn from_reader_skipping(inner: Box<dyn Read>, path: &Path, lines: u64) -> Result<CsvInput> {
        let (rest, base) = skip_preamble(inner, path, lines)?;
        CsvInput::from_reader_at(rest, path, lines, base)
    }

    /// [`CsvInput::from_reader`] for a stream whose first byte is preceded
    /// by `breaks` line breaks and `base` bytes in the file it stands for (a
    /// skipped preamble, or a header replayed before the rest of a file), so
    /// that lines are numbered as in the file.
    fn from_reader_at(
        inner: Box<dyn Read>,
        path: &Path,
        breaks: u64,
        base: u64,
    ) -> Result<CsvInput> {
        let window = Rc::new(RefCell::new(ReadWindow {
            breaks,
            ..ReadWindow::default()
        }));
        let inner = LineTracked {
            inner,
            window: Rc::clone(&window),
        };
        let mut reader = csv::ReaderBuilder::new()
            .has_headers(true)
            .buffer_capacity(1 << 16)
            .from_reader(inner);
        let headers = reader.byte_headers().map_err(|e| csv_err(path, e))?.clone();
        let header_line = window.borrow().header_line();
        if headers.is_empty() || (headers.len() == 1 && headers[0].is_empty()) {
            let message = if breaks == 0 {
                "the file is empty: expected a header row such as 'x,y,z,f'".to_string()
            } else {
                format!(
                    "only empty lines follow the {breaks} skipped line{}: expected a header row such as 'x,y,z,f'",
                    if breaks == 1 { "" } else { "s" }
                )
            };
            return Err(data_err(path, breaks + 1, None, message));
        }
        if let Err(e) = std::str::from_utf8(headers.as_slice()) {
            return Err(data_err(
                path,
                header_line,
                None,
                format!("the header is not valid UTF-8 text ({e})"),
            ));
        }
        Ok(CsvInput {
            path: path.to_path_buf(),
            reader,
            headers,
            window,
            header_line,
            base,
        })
    }

    /// The header's line in the file (1 unless lines were skipped before
    /// it, or empty lines precede it).
    pub fn header_line(&self) -> u64 {
        self.header_line
    }

    /// The header row.
    pub fn headers(&self) -> &csv::ByteRecord {
        &self.headers
    }

    /// The header names as text.
    pub fn header_names(&self) -> Vec<String> {
        self.headers
            .iter()
            .map(|h| String::from_utf8_lossy(h).trim().to_string())
            .collect()
    }

    /// Index of the column called `name`, or an error listing the columns.
    pub fn column(&self, name: &str) -> Result<usize> {
        let names = self.header_names();
        let mut found = names.iter().enumerate().filter(|(_, h)| *h == name);
        let first = found.next().map(|(i, _)| i).ok_or_else(|| {
            data_err(
                &self.path,
                self.header_line,
                Some(name),
                format!("no such column; the columns are: {}", names.join(", ")),
            )
        })?;
        // Reading the first of two equal names would silently pick one.
        if let Some((second, _)) = found.next() {
            return Err(data_err(
                &self.path,
                self.header_line,
                Some(name),
                format!(
                    "the header names this column twice (fields {} and {}); rename one",
                    first + 1,
                    second + 1
                ),
            ));
        }
        Ok(first)
    }

    /// The file's path as given.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Reads the next record into `rec`; `Ok(false)` at the end.
    pub fn next_record(&mut self, rec: &mut csv::ByteRecord) -> Result<bool> {
        let result = self.reader.read_byte_record(rec);
        // Borrowed only after the read: the reader itself extends the window.
        let mut window = self.window.borrow_mut();
        match result {
            Ok(more) => {
                if let Some(p) = rec.position() {
                    let mut p = p.clone();
                    p.set_line(window.record_line(p.byte()));
                    rec.set_position(Some(p));
                }
                Ok(more)
            }
            Err(e) => {
                let fixed = e.position().map(|p| window.record_line(p.byte()));
                let mut err = csv_err(&self.path, e);
                if let (Error::Data { line, .. }, Some(fixed)) = (&mut err, fixed) {
                    *line = fixed;
                }
                Err(err)
            }
        }
    }
}

/// Parses one numeric field; the error says what the field holds.
#[inline]
pub fn parse_field(bytes: &[u8]) -> Result<f64, String> {
    // Fast path: ASCII-trimmed bytes that parse. Trimming ASCII whitespace
    // keeps UTF-8 validity, and a string that parses has no other
    // whitespace at its ends, so this gives what the full path below gives.
    if let Ok(Ok(v)) = std::str::from_utf8(bytes.trim_ascii()).map(str::parse::<f64>) {
        if v.is_finite() {
            return Ok(v);
        }
    }
    parse_field_slow(bytes)
}

/// [`parse_field`] with Unicode trimming and the error messages.
#[cold]
fn parse_field_slow(bytes: &[u8]) -> Result<f64, String> {
    let text = std::str::from_utf8(bytes).map_err(|_| "not valid UTF-8 text".to_string())?;
    let t = text.trim();
    let v: f64 = t.parse().map_err(|_| {
        if t.is_empty() {
            "the field is empty, expected a number".to_string()
        } else {
            format!(
                "'{}' is not a number",
                t.chars().take(40).collect::<String>()
            )
        }
    })?;
    if !v.is_finite() {
        return Err(format!("'{t}' is not a finite number"));
    }
    Ok(v)
}

/// Size of a regular input file in bytes (`None` for standard input or when
/// unknown), for progress bars and to size buffers.
pub fn input_len(path: &Path) -> Option<u64> {
    if path.as_os_str() == STDIO {
        return None;
    }
    std::fs::metadata(path)
        .ok()
        .filter(|m| m.is_file())
        .map(|m| m.len())
}

/// Records read per batch of [`pipelined`].
const BATCH: usize = 16 * 1024;
/// Records per parallel part of a batch.
const PART: usize = 2048;

/// 1-based line of a record.
#[inline]
fn record_line(rec: &csv::ByteRecord) -> u64 {
    rec.position().map(|p| p.line()).unwrap_or(0)
}

/// A batch of records read by [`pipelined`]: the first `len` of `records`
/// (kept between batches so that their buffers are reused), and the read
/// errors met, each with the index of the record it came before.
#[derive(Default)]
struct Batch {
    records: Vec<csv::ByteRecord>,
    len: usize,
    errors: Vec<(usize, Error)>,
    /// Input bytes read up to the end of the batch.
    bytes: u64,
}

/// Reads `input` in batches on this thread while a second thread runs
/// `process` (which may use rayon) on the previous batch, then gives each
/// result, in input order, to `consume` with the batch's read errors and the
/// bytes read so far. Reading stops at the first read error that is not
/// [`Error::Data`] (it reaches `consume`, which decides); memory stays at
/// two batches whatever the input's length. `consume` returning an error
/// stops everything.
fn pipelined<T, P, C>(input: &mut CsvInput, process: P, mut consume: C) -> Result<()>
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
fn fill(input: &mut CsvInput, batch: &mut Batch) -> bool {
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
struct RowProblem {
    index: usize,
    line: u64,
    /// The column, when the problem is in one field.
    column: Option<String>,
    message: String,
}

impl RowProblem {
    /// What a skipped row's entry says.
    fn reason(&self) -> String {
        match &self.column {
            Some(c) => format!("column '{c}': {}", self.message),
            None => self.message.clone(),
        }
    }
}

/// The samples parsed from one part of a batch.
struct ParsedPart {
    m: Vec<[f64; 3]>,
    f: Vec<f64>,
    lines: Vec<u64>,
    problems: Vec<RowProblem>,
}

impl ParsedPart {
    fn with_capacity(n: usize) -> Self {
        ParsedPart {
            m: Vec::with_capacity(n),
            f: Vec::with_capacity(n),
            lines: Vec::with_capacity(n),
            problems: Vec::new(),
        }
    }
}

/// A read error or a malformed row, in input order.
enum Event<'a> {
    Read(Error),
    Row(&'a RowProblem),
}

/// The read errors and row problems of a batch in input order (a read error
/// at index i came before record i).
fn in_order<'a>(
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
                return Err(Error::InvalidOption(format!(
                    "the field magnitude must be a positive number, got {field}"
                )));
            }
            None
        }
        (Some(name), None) => Some(input.column(name)?),
        (None, None) => {
            return Err(Error::InvalidOption(
                "no reference: name a reference column or give a constant field".into(),
            ))
        }
    };
    Ok((idx, fidx))
}

/// Reads the samples of CSV text from an open reader (a file, standard input,
/// bytes in memory); `path` names it in errors.
pub fn read_samples_from_reader(
    reader: Box<dyn Read>,
    path: &Path,
    options: &ReadOptions,
) -> Result<Table> {
    read_samples_with_progress_from(reader, path, options, None, &mut |_| {})
}

/// [`read_samples`], calling `progress(bytes)` with the number of input
/// bytes read so far after each batch of rows (for a progress bar; see
/// [`input_len`] for the total).
pub fn read_samples_with_progress(
    path: &Path,
    options: &ReadOptions,
    progress: &mut dyn FnMut(u64),
) -> Result<Table> {
    read_samples_with_progress_from(open_input(path)?, path, options, input_len(path), progress)
}

/// Which reader [`read_samples_impl`] and [`apply_impl`] use.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Route {
    /// The block-parallel fast path ([`fast`]), falling back to the csv
    /// crate where it must.
    Fast(fast::Sizes),
    /// The csv crate only: the reference the fast path is tested against.
    Exact,
}

/// Reads the samples of CSV text from an open reader with the csv-crate
/// path only (no block-parallel fast path). The results and errors are
/// those of [`read_samples_from_reader`]; this is the reference that the
/// tests and the `csv_reader` fuzz target compare the fast path against.
#[doc(hidden)]
pub fn read_samples_exact_from_reader(
    reader: Box<dyn Read>,
    path: &Path,
    options: &ReadOptions,
) -> Result<Table> {
    read_samples_impl(reader, path, options, None, &mut |_| {}, Route::Exact)
}

/// [`read_samples_from_reader`] with the fast path's blocks of `block`
/// bytes split into pieces of about `piece` bytes (1 MiB and 64 KiB
/// otherwise): for the `csv_reader` fuzz target, so that short inputs cross
/// block and piece boundaries. Same results as any other sizes.
#[doc(hidden)]
pub fn read_samples_sized_from_reader(
    reader: Box<dyn Read>,
    path: &Path,
    options: &ReadOptions,
    block: usize,
    piece: usize,
) -> Result<Table> {
    let sizes = fast::Sizes {
        block: block.max(1),
        piece,
    };
    read_samples_impl(reader, path, options, None, &mut |_| {}, Route::Fast(sizes))
}

/// The reading of [`read_samples_from_reader`]; `file_len` (when known)
/// sizes the table once.
fn read_samples_with_progress_from(
    reader: Box<dyn Read>,
    path: &Path,
    options: &ReadOptions,
    file_len: Option<u64>,
    progress: &mut dyn FnMut(u64),
) -> Result<Table> {
    read_samples_impl(
        reader,
        path,
        options,
        file_len,
        progress,
        Route::Fast(fast::Sizes::DEFAULT),
    )
}

/// What [`read_samples_impl`] fills: the table, and whether its vectors have
/// been reserved.
struct Filling<'a> {
    table: Table,
    reserved: bool,
    file_len: Option<u64>,
    path: &'a Path,
    skip_bad: bool,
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
        }
    }

    /// A malformed row: skipped (recorded) with `skip_bad`, else the error.
    fn problem(&mut self, line: u64, column: Option<&str>, message: &str) -> Result<()> {
        if self.skip_bad {
            self.table.skipped.push(SkippedRow {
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
struct FastPart {
    m: Vec<[f64; 3]>,
    f: Vec<f64>,
    lines: Vec<u64>,
    /// Line, index into the column names, message.
    problems: Vec<(u64, usize, String)>,
}

impl FastPart {
    /// Empties it for reuse, keeping the buffers.
    fn clear(&mut self) {
        self.m.clear();
        self.f.clear();
        self.lines.clear();
        self.problems.clear();
    }
}

/// [`read_samples_with_progress_from`] on either path: the header and
/// columns first, then the fast path ([`fast::drive`]) until the end or
/// until a block it does not handle, and from there (or from the start on
/// the exact path) the csv-crate path ([`read_exact`]).
fn read_samples_impl(
    reader: Box<dyn Read>,
    path: &Path,
    options: &ReadOptions,
    file_len: Option<u64>,
    progress: &mut dyn FnMut(u64),
    which: Route,
) -> Result<Table> {
    let input = CsvInput::from_reader_skipping(reader, path, options.skip_lines)?;
    let base = input.base;
    let cols = &options.columns;
    let (idx, fidx) = sample_columns(&input, options)?;
    let names: Vec<&str> = cols
        .vector
        .iter()
        .map(String::as_str)
        .chain(cols.reference.as_deref())
        .collect();
    let mut fill = Filling {
        table: Table::default(),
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
            &names,
            &mut fill,
            &|b| b + base,
            progress,
        )?,
        Ok(blocks) => {
            let mut wanted = vec![false; blocks.width()];
            for k in idx.iter().chain(&fidx) {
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
                    out.m.push(m);
                    out.f.push(f);
                    out.lines.push(line);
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
                    &names,
                    &mut fill,
                    &at,
                    progress,
                )?;
            }
        }
    }
    let table = fill.table;
    if table.m.is_empty() {
        let what = if table.skipped.is_empty() {
            "the file has a header but no data rows".to_string()
        } else {
            format!("all {} data rows are malformed", table.skipped.len())
        };
        return Err(data_err(path, 0, None, what));
    }
    Ok(table)
}

/// The csv-crate path of [`read_samples_impl`]: rows are read in batches on
/// this thread while the previous batch is parsed in parallel
/// ([`pipelined`]); `at` maps the reader's byte offsets to the file's.
#[allow(clippy::too_many_arguments)]
fn read_exact(
    input: &mut CsvInput,
    idx: &[usize; 3],
    fidx: Option<usize>,
    field: f64,
    names: &[&str],
    fill: &mut Filling,
    at: &dyn Fn(u64) -> u64,
    progress: &mut dyn FnMut(u64),
) -> Result<()> {
    // One row: the three readings and the reference, or the column (index
    // into `names`) and what is wrong.
    let parse_row = |rec: &csv::ByteRecord| -> Result<([f64; 3], f64), (usize, String)> {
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
        Ok((m, f))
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
                        Ok((m, f)) => {
                            out.m.push(m);
                            out.f.push(f);
                            out.lines.push(line);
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
        }
        progress(bytes);
        Ok(())
    })
}

/// Refuses an output path that is one of the inputs (same file, or same path
/// if it does not exist yet).
pub fn ensure_distinct(output: &Path, inputs: &[&Path]) -> Result<()> {
    if output.as_os_str() == STDIO {
        return Ok(());
    }
    let out = std::fs::canonicalize(output).ok();
    for input in inputs {
        if input.as_os_str() == STDIO {
            continue;
        }
        let same = match (&out, std::fs::canonicalize(input).ok()) {
            (Some(a), Some(b)) => *a == b,
            _ => output == *input,
        };
        if same {
            return Err(Error::InvalidOption(format!(
                "the output {} is also an input: refusing to overwrite the data; choose another output path",
                output.display()
            )));
        }
    }
    Ok(())
}

/// A file written atomically: to a temporary file in the destination's folder,
/// renamed into place by [`AtomicFile::commit`]. Dropped without commit, the
/// temporary file is removed and the destination is untouched. For `-` it
/// writes to standard output.
pub struct AtomicFile {
    target: PathBuf,
    temp: Option<PathBuf>,
    writer: Option<BufWriter<Box<dyn Write + Send>>>,
}

impl AtomicFile {
    /// Starts writing `path` (or standard output for `-`).
    pub fn create(path: &Path) -> Result<AtomicFile> {
        if path.as_os_str() == STDIO {
            // Unlocked (so the file can be written from rayon's threads):
            // the buffer takes the lock once per 64 KiB.
            let out: Box<dyn Write + Send> = Box::new(io::stdout());
            return Ok(AtomicFile {
                target: path.into(),
                temp: None,
                writer: Some(BufWriter::with_capacity(1 << 16, out)),
            });
        }
        let name = path.file_name().ok_or_else(|| Error::Io {
            path: path.into(),
            error: io::Error::new(io::ErrorKind::InvalidInput, "not a file name"),
        })?;
        let dir = path
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        let temp = dir.join(format!(
            ".{}.{}.tmp",
            name.to_string_lossy(),
            std::process::id()
        ));
        let file = File::create(&temp).map_err(|source| Error::Io {
            path: path.into(),
            error: source,
        })?;
        let out: Box<dyn Write + Send> = Box::new(file);
        Ok(AtomicFile {
            target: path.into(),
            temp: Some(temp),
            writer: Some(BufWriter::with_capacity(1 << 16, out)),
        })
    }

    /// The destination path.
    pub fn path(&self) -> &Path {
        &self.target
    }

    /// Flushes and renames the temporary file into place.
    pub fn commit(mut self) -> Result<()> {
        let io_err = |source| Error::Io {
            path: self.target.clone(),
            error: source,
        };
        let writer = self.writer.take().expect("writer present until commit");
        let inner = writer.into_inner().map_err(|e| io_err(e.into_error()))?;
        drop(inner);
        if let Some(temp) = self.temp.take() {
            std::fs::rename(&temp, &self.target).map_err(|e| {
                let _ = std::fs::remove_file(&temp);
                io_err(e)
            })?;
        }
        Ok(())
    }
}

impl Write for AtomicFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.writer
            .as_mut()
            .expect("writer present until commit")
            .write(buf)
    }
    fn flush(&mut self) -> io::Result<()> {
        self.writer
            .as_mut()
            .expect("writer present until commit")
            .flush()
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        if let Some(temp) = self.temp.take() {
            self.writer.take();
            let _ = std::fs::remove_file(temp);
        }
    }
}

/// Writes `contents` to `path` atomically.
pub fn write_atomic(path: &Path, contents: &[u8]) -> Result<()> {
    let mut f = AtomicFile::create(path)?;
    f.write_all(contents).map_err(|source| Error::Io {
        path: path.into(),
        error: source,
    })?;
    f.commit()
}

/// Counts of an [`apply_csv`] run.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ApplySummary {
    /// Rows written.
    pub rows: u64,
    /// Rows skipped with `skip_bad`.
    pub skipped: Vec<SkippedRow>,
}

/// What [`apply_csv`] reads besides the calibration, and what it adds.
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
        }
    }
}

/// Streams `input` to `output` in constant memory: the vector columns are
/// replaced by the calibrated components and a column `mag_column` with the
/// calibrated magnitude is appended; every other column passes through
/// unchanged.
pub fn apply_csv(
    params: &Params,
    input: &Path,
    output: &Path,
    options: &ApplyOptions,
) -> Result<ApplySummary> {
    apply_csv_with_progress(params, input, output, options, &mut |_| {})
}

/// [`apply_csv`], calling `progress(bytes)` with the number of input bytes
/// read so far after each batch of rows (for a progress bar; see
/// [`input_len`] for the total).
///
/// Rows are read in batches on the calling thread while the previous batch
/// is calibrated and formatted in parallel; the output is written in input
/// order, and at most two batches are held at a time.
pub fn apply_csv_with_progress(
    params: &Params,
    input: &Path,
    output: &Path,
    options: &ApplyOptions,
    progress: &mut dyn FnMut(u64),
) -> Result<ApplySummary> {
    let route = Route::Fast(fast::Sizes::DEFAULT);
    apply_impl(params, input, output, options, progress, route)
}

/// [`apply_csv`] with the csv-crate path only (no block-parallel fast
/// path): the same output bytes, counts and errors; the reference that the
/// tests compare the fast path against.
#[doc(hidden)]
pub fn apply_csv_exact(
    params: &Params,
    input: &Path,
    output: &Path,
    options: &ApplyOptions,
) -> Result<ApplySummary> {
    apply_impl(params, input, output, options, &mut |_| {}, Route::Exact)
}

/// A malformed row of `apply`'s fast path: line breaks before it in its
/// piece, the index of the vector column (`None`: the calibrated value
/// overflows) and what is wrong.
type ApplyProblem = (u64, Option<usize>, String);

/// What `apply`'s fast path makes of one piece: the output text, the
/// malformed rows and the number of rows written.
type ApplyPart = (Vec<u8>, Vec<ApplyProblem>, u64);

/// What [`apply_csv`] says when the calibrated magnitude is not finite.
const OVERFLOW: &str = "the calibrated value overflows: the reading is far outside the range this calibration was fitted on";

/// [`apply_csv_with_progress`] on either path: the fast path
/// ([`fast::drive`]) until the end or a block it does not handle, and from
/// there (or from the start on the exact path) the csv-crate path
/// ([`apply_exact`]).
fn apply_impl(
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
        skip_lines,
    } = options;
    let (mag_column, skip_bad) = (mag_column.as_str(), *skip_bad);
    ensure_distinct(output, &[input])?;
    let reader = CsvInput::open_skipping(input, *skip_lines)?;
    let base = reader.base;
    let idx = [
        reader.column(&vector[0])?,
        reader.column(&vector[1])?,
        reader.column(&vector[2])?,
    ];
    if reader.header_names().iter().any(|h| h == mag_column) {
        return Err(data_err(
            input,
            reader.header_line(),
            Some(mag_column),
            "the input already has a column of this name; choose another name for the calibrated magnitude",
        ));
    }
    let mut out = AtomicFile::create(output)?;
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
    let ap = params.applier();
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
                    // The csv crate writes these fields unquoted: none holds
                    // a comma, quote or line break.
                    for (k, s) in slot.iter().enumerate() {
                        if k > 0 {
                            text.push(b',');
                        }
                        match s {
                            Some(i) => text.extend_from_slice(buf.format(b[*i]).as_bytes()),
                            None => text.extend_from_slice(fast::field(bytes, ends, k)),
                        }
                    }
                    text.push(b',');
                    text.extend_from_slice(buf.format(mag).as_bytes());
                    text.push(b'\n');
                    rows += 1;
                })?;
                Ok(((text, problems, rows), breaks))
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
                for (before, (_, problems, _)) in &parts {
                    for (line, col, message) in problems {
                        let line = first_line + before + line;
                        let column = col.map(|i| vector[i].as_str());
                        if !skip_bad {
                            return Err(data_err(input, line, column, message.as_str()));
                        }
                        summary_ref.skipped.push(SkippedRow {
                            line,
                            reason: match column {
                                Some(c) => format!("column '{c}': {message}"),
                                None => message.clone(),
                            },
                        });
                    }
                }
                for (_, (text, _, rows)) in parts {
                    summary_ref.rows += rows;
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
    out.commit()?;
    Ok(summary)
}

/// The csv-crate path of [`apply_impl`].
struct ApplyExact<'a> {
    ap: &'a crate::model::Applier<'a>,
    idx: [usize; 3],
    vector: &'a [String; 3],
    input: &'a Path,
    output: &'a Path,
    skip_bad: bool,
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
        let (ap, idx, vector, input, output, skip_bad) = (
            self.ap,
            self.idx,
            self.vector,
            self.input,
            self.output,
            self.skip_bad,
        );
        let werr = |e: csv::Error| Error::Io {
            path: output.into(),
            error: io::Error::other(e.to_string()),
        };
        let ioerr = |e: io::Error| Error::Io {
            path: output.into(),
            error: e,
        };
        // One part of a batch: its CSV text and its malformed rows.
        type Part = (Vec<u8>, Vec<RowProblem>);
        let process_part = |first: usize, part: &[csv::ByteRecord]| -> Result<Part> {
            let mut w = csv::WriterBuilder::new().from_writer(Vec::with_capacity(part.len() * 96));
            let mut problems = Vec::new();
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
                row.clear();
                for (k, field) in rec.iter().enumerate() {
                    match idx.iter().position(|&c| c == k) {
                        Some(i) => row.push_field(buf[i].format(b[i]).as_bytes()),
                        None => row.push_field(field),
                    }
                }
                row.push_field(buf[3].format(mag).as_bytes());
                w.write_byte_record(&row).map_err(werr)?;
            }
            let bytes = w.into_inner().map_err(|e| ioerr(e.into_error()))?;
            Ok((bytes, problems))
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
            let problems = parts.iter().flat_map(|(_, p)| p.iter());
            for event in in_order(read_errors, problems) {
                match event {
                    Event::Read(Error::Data { line, message, .. }) if skip_bad => {
                        summary.skipped.push(SkippedRow {
                            line,
                            reason: message,
                        })
                    }
                    Event::Row(p) if skip_bad => summary.skipped.push(SkippedRow {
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
            let malformed: usize = parts.iter().map(|(_, p)| p.len()).sum();
            summary.rows += (records - malformed) as u64;
            for (text, _) in &parts {
                out.write_all(text).map_err(ioerr)?;
            }
            progress(at(bytes));
            Ok(())
        })?;
        Ok(())
    }
}

/// The `format` value of a calibration file.
pub const FORMAT: &str = "fluxcal-calibration";
/// The calibration-file version this build reads and writes.
pub const VERSION: u32 = 1;

/// Standard errors in paper units, in the layout of [`Params`], with the
/// correlation matrix.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Uncertainty {
    /// Standard errors of `k[i][n]`, (input unit)^-n.
    pub k: [Vec<f64>; 3],
    /// Standard error of alpha, degrees (absent when the model fixes it).
    pub alpha_deg: Option<f64>,
    /// Standard error of beta, degrees.
    pub beta_deg: Option<f64>,
    /// Standard error of gamma, degrees.
    pub gamma_deg: Option<f64>,
    /// Standard errors of the offsets, input units.
    pub offset: [f64; 3],
    /// Parameter names, in the order of `correlation`.
    pub names: Vec<String>,
    /// Correlation matrix, rows in the order of `names`.
    pub correlation: Vec<Vec<f64>>,
}

impl Uncertainty {
    /// The uncertainty of a fit, when its covariance exists.
    pub fn from_report(report: &FitReport) -> Option<Uncertainty> {
        let se = report.std_errors.as_ref()?;
        let corr = report.correlation()?;
        let n = se.len();
        let split = report.model.split(se);
        let angle = |i: usize| split.angles.map(|a| a[i]);
        Some(Uncertainty {
            k: split.k,
            alpha_deg: angle(0),
            beta_deg: angle(1),
            gamma_deg: angle(2),
            offset: split.offset,
            names: report.param_names.clone(),
            correlation: (0..n).map(|i| corr[i * n..(i + 1) * n].to_vec()).collect(),
        })
    }
}

/// How a calibration was fitted (the `fit` section of the file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FitSummary {
    /// Number of samples.
    pub n: usize,
    /// Eq. 8 RMS before calibration, reference units.
    pub rms_before: f64,
    /// Eq. 8 RMS after calibration (in-sample), reference units.
    pub rms_after: f64,
    /// LM iterations over all stages.
    pub iterations: usize,
    /// Why the last LM stage stopped.
    pub termination: crate::fit::Termination,
    /// Whether it converged.
    pub converged: bool,
    /// The linear start and each LM stage.
    pub stages: Vec<Stage>,
    /// The input the calibration was fitted to, as given.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub input: Option<String>,
    /// Cross-validated (out-of-sample) RMS, when computed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cv: Option<crate::crossval::CvSummary>,
    /// Orientation coverage of the samples for the model, when assessed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub coverage: Option<crate::coverage::Coverage>,
    /// Robust fitting: method, scale, down-weighted and rejected samples.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub robust: Option<crate::robust::RobustSummary>,
    /// The `--model auto` comparison, when the model was chosen.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub selection: Option<crate::select::Selection>,
}

/// A calibration file: `{"format": "fluxcal-calibration", "version": 1,
/// "model": .., "units": .., "params": {..}, "uncertainty": {..}, "fit": {..}}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationFile {
    /// Always [`FORMAT`].
    pub format: String,
    /// Always [`VERSION`].
    pub version: u32,
    /// Model name (`linear`, `poly3`, ...).
    pub model: String,
    /// Unit of the raw readings (`nT`, `uT`, `counts`, ...).
    pub units: String,
    /// The parameters, paper Table I units.
    pub params: Params,
    /// Standard errors and correlations, when known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub uncertainty: Option<Uncertainty>,
    /// How it was fitted, when it was.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fit: Option<FitSummary>,
}

impl CalibrationFile {
    /// A calibration file for a fit.
    pub fn from_report(report: &FitReport, units: &str, input: Option<&str>) -> CalibrationFile {
        CalibrationFile {
            format: FORMAT.into(),
            version: VERSION,
            model: report.model.to_string(),
            units: units.into(),
            params: report.params.clone(),
            uncertainty: Uncertainty::from_report(report),
            fit: Some(FitSummary {
                n: report.n,
                rms_before: report.rms_before,
                rms_after: report.rms_after,
                iterations: report.iterations,
                termination: report.termination,
                converged: report.termination.converged(),
                stages: report.stages.clone(),
                input: input.map(String::from),
                cv: None,
                coverage: None,
                robust: None,
                selection: None,
            }),
        }
    }

    /// The model named in the file.
    pub fn spec(&self) -> Result<ModelSpec> {
        self.model.parse()
    }

    /// Parses and validates a calibration file's text; `path` names it in errors.
    pub fn from_json(text: &str, path: &Path) -> Result<CalibrationFile> {
        let bad = |message: String| Error::CalibrationFile {
            path: display(path),
            message,
        };
        if text.trim().is_empty() {
            return Err(bad("the file is empty".into()));
        }
        let value: serde_json::Value =
            serde_json::from_str(text).map_err(|e| bad(json_message(&e)))?;
        let format = value.get("format").and_then(|v| v.as_str());
        if format != Some(FORMAT) {
            return Err(bad(match format {
                Some(other) => format!("its format is '{other}', expected '{FORMAT}'"),
                None => format!("it has no \"format\": \"{FORMAT}\" field"),
            }));
        }
        match value.get("version").and_then(|v| v.as_u64()) {
            Some(v) if v == VERSION as u64 => {}
            Some(v) => {
                return Err(bad(format!(
                    "version {v} is not supported; this fluxcal reads version {VERSION}"
                )))
            }
            None => return Err(bad("it has no integer \"version\" field".into())),
        }
        let file: CalibrationFile =
            serde_json::from_str(text).map_err(|e| bad(json_message(&e)))?;
        let spec = file.spec().map_err(|e| bad(e.to_string()))?;
        file.params.validate().map_err(bad)?;
        let orders = file.params.orders();
        if spec.structure != Structure::Offset && orders != spec.orders {
            return Err(bad(format!(
                "model '{}' has scale-factor orders {:?} but params.k has orders {:?}",
                file.model, spec.orders, orders
            )));
        }
        Ok(file)
    }

    /// Reads and validates a calibration file.
    pub fn read(path: &Path) -> Result<CalibrationFile> {
        let mut text = String::new();
        open_input(path)?
            .read_to_string(&mut text)
            .map_err(|source| {
                if source.kind() == io::ErrorKind::InvalidData {
                    Error::CalibrationFile {
                        path: display(path),
                        message: "it is not UTF-8 text".into(),
                    }
                } else {
                    Error::Io {
                        path: path.into(),
                        error: source,
                    }
                }
            })?;
        CalibrationFile::from_json(&text, path)
    }

    /// The file's JSON text (every f64 round-trips exactly).
    pub fn to_json(&self) -> String {
        let mut s =
            serde_json::to_string_pretty(self).expect("a calibration file always serialises");
        s.push('\n');
        s
    }

    /// Writes the file atomically.
    pub fn write(&self, path: &Path) -> Result<()> {
        write_atomic(path, self.to_json().as_bytes())
    }
}

/// Reads the samples of a CSV file (`-` for standard input).
pub fn read_samples(path: &Path, options: &ReadOptions) -> Result<Table> {
    read_samples_with_progress(path, options, &mut |_| {})
}

/// The bytes the CSV parser has read since the start of the last record, so
/// that a record's first line can be told exactly. The csv crate's position
/// is where its parse began, before it skips the `\n` of a CRLF and any blank
/// lines (on a CRLF file every line it reports is one too low: rust-csv issue
/// #395), and it counts only `\n`, while a lone `\r` also ends a record.
/// Here a line break is `\n`, `\r\n` or a lone `\r`.
#[derive(Debug, Default)]
struct ReadWindow {
    /// Stream offset of `bytes[0]`.
    start: u64,
    /// Line breaks before `start`.
    breaks: u64,
    /// Whether the byte before `start` is a `\r`.
    last_cr: bool,
    bytes: std::collections::VecDeque<u8>,
}

impl ReadWindow {
    /// The 1-based line of the first byte of the record whose parse began at
    /// stream offset `byte` (after the line breaks the parser skips there).
    /// Forgets the bytes before it: offsets only grow.
    fn record_line(&mut self, byte: u64) -> u64 {
        let len = self.bytes.len();
        let mut end = usize::try_from(byte.saturating_sub(self.start))
            .unwrap_or(usize::MAX)
            .min(len);
        while end < len && matches!(self.bytes[end], b'\r' | b'\n') {
            end += 1;
        }
        let (a, b) = self.bytes.as_slices();
        let split = end.min(a.len());
        let (breaks, last_cr) = count_breaks(
            &b[..end - split],
            count_breaks(&a[..split], (self.breaks, self.last_cr)),
        );
        self.breaks = breaks;
        self.last_cr = last_cr;
        self.bytes.drain(..end);
        self.start += end as u64;
        self.breaks + 1
    }

    /// The 1-based line of the header, read from the start of the stream:
    /// the csv crate skips a UTF-8 byte order mark and empty lines before
    /// it. Forgets nothing (the fast path takes the bytes over as read).
    fn header_line(&self) -> u64 {
        let bom = self.bytes.iter().take(3).eq(b"\xef\xbb\xbf".iter());
        let leading: Vec<u8> = self
            .bytes
            .iter()
            .skip(if bom { 3 } else { 0 })
            .take_while(|&&c| matches!(c, b'\r' | b'\n'))
            .copied()
            .collect();
        count_breaks(&leading, (self.breaks, self.last_cr)).0 + 1
    }
}

/// Reads the first `lines` lines of `inner` (line breaks as in
/// [`count_breaks`], the `\n` of a `\r\n` included) and returns the rest of
/// the stream with the number of bytes read past. Fewer lines than
/// `lines + 1` (no header after them) is an error naming the count.
fn skip_preamble(
    mut inner: Box<dyn Read>,
    path: &Path,
    lines: u64,
) -> Result<(Box<dyn Read>, u64)> {
    if lines == 0 {
        return Ok((inner, 0));
    }
    let mut buf = vec![0u8; 1 << 16];
    let (mut breaks, mut last_cr, mut open_line, mut skipped) = (0u64, false, false, 0u64);
    let read_err = |e: io::Error, line: u64| Error::Io {
        path: display(path),
        error: io::Error::new(e.kind(), format!("read error at line {line}: {e}")),
    };
    loop {
        let k = match inner.read(&mut buf) {
            Ok(k) => k,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(read_err(e, breaks + 1)),
        };
        if k == 0 {
            break;
        }
        for (i, &c) in buf[..k].iter().enumerate() {
            if breaks == lines {
                if last_cr && c == b'\n' {
                    // The '\n' of the '\r\n' that ended the last skipped line.
                    last_cr = false;
                    continue;
                }
                let mut rest = buf[i..k].to_vec();
                // The csv crate strips a byte order mark only when its first
                // read holds all three bytes, and takes a first read of just
                // those three for the end of the input.
                while rest.len() < 4 {
                    let had = rest.len();
                    match (&mut inner).take(4).read_to_end(&mut rest) {
                        Ok(_) if rest.len() == had => break,
                        Ok(_) => {}
                        Err(e) => return Err(read_err(e, lines + 1)),
                    }
                }
                let rest = io::Cursor::new(rest).chain(inner);
                return Ok((Box::new(rest), skipped + i as u64));
            }
            if c == b'\r' || (c == b'\n' && !last_cr) {
                breaks += 1;
            }
            last_cr = c == b'\r';
            open_line = !matches!(c, b'\r' | b'\n');
        }
        skipped += k as u64;
    }
    // The input ended within or right after the skipped lines. A last line
    // without a line break counts, as in a text editor.
    let have = breaks + u64::from(open_line);
    Err(data_err(
        path,
        0,
        None,
        format!(
            "the file has only {have} line{}; --skip-lines {lines} leaves no header",
            if have == 1 { "" } else { "s" }
        ),
    ))
}

/// Adds the line breaks of `bytes` to `(breaks, last_cr)`, where `last_cr`
/// says whether the byte before `bytes` is a `\r` (whose `\n` is the same
/// break). Files without `\r` take the fast path: a plain count of `\n`.
fn count_breaks(bytes: &[u8], (mut breaks, mut last_cr): (u64, bool)) -> (u64, bool) {
    let Some(&first) = bytes.first() else {
        return (breaks, last_cr);
    };
    if !bytes.contains(&b'\r') {
        let lf = bytes.iter().filter(|&&c| c == b'\n').count() as u64;
        let same_break = u64::from(last_cr && first == b'\n');
        return (breaks + lf - same_break, false);
    }
    for &c in bytes {
        if c == b'\r' || (c == b'\n' && !last_cr) {
            breaks += 1;
        }
        last_cr = c == b'\r';
    }
    (breaks, last_cr)
}

/// A reader that keeps what it reads in a [`ReadWindow`].
struct LineTracked {
    inner: Box<dyn Read>,
    window: Rc<RefCell<ReadWindow>>,
}

impl Read for LineTracked {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.window.borrow_mut().bytes.extend(&buf[..n]);
        Ok(n)
    }
}

/// A JSON error in words: an early end of the text says the file is truncated.
fn json_message(e: &serde_json::Error) -> String {
    if e.is_eof() {
        format!(
            "the text ends unexpectedly at line {} column {}: the file is truncated or incomplete",
            e.line(),
            e.column()
        )
    } else {
        e.to_string()
    }
}

/// Reads sensor parameters for the simulator: either a calibration file
/// (its `params`) or a bare object in the calibration file's `params`
/// schema (`{"k": [[..],[..],[..]], "alpha_deg": .., ..}`).
pub fn read_params(path: &Path) -> Result<Params> {
    let mut text = String::new();
    open_input(path)?
        .read_to_string(&mut text)
        .map_err(|error| Error::Io {
            path: path.into(),
            error,
        })?;
    let bad = |message: String| Error::CalibrationFile {
        path: display(path),
        message,
    };
    let value: serde_json::Value = serde_json::from_str(&text).map_err(|e| bad(format!("{e}")))?;
    if value.get("format").is_some() {
        return Ok(CalibrationFile::from_json(&text, path)?.params);
    }
    let params: Params = serde_json::from_value(value).map_err(|e| {
        bad(format!(
            "neither a calibration file nor a params object ({{\"k\": [[..], [..], [..]], \"alpha_deg\": .., \"beta_deg\": .., \"gamma_deg\": .., \"offset\": [..]}}): {e}"
        ))
    })?;
    params.validate().map_err(bad)?;
    Ok(params)
}

#[cfg(test)]
mod tests {
    use super::*;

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
        let s = apply_csv(&params, &good, &out, &opts(false)).unwrap();
        assert_eq!(s.rows, n as u64);
        let text = std::fs::read_to_string(&out).unwrap();
        let mut lines = text.lines();
        assert_eq!(lines.next(), Some("x,y,z,f,id,b"));
        for (k, row) in lines.enumerate() {
            assert!(row.starts_with(&format!("{}.5,", k)), "{row}");
            assert!(row.contains(&format!(",r{k},")), "{row}");
        }
        let err = apply_csv(&params, &path, &out, &opts(false))
            .unwrap_err()
            .to_string();
        assert!(err.contains(&format!(":{late}:")), "{err}");
        let s = apply_csv(&params, &path, &out, &opts(true)).unwrap();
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
        assert!(err("{\"format\": \"fluxcal-calibration\", \"version\": 2}").contains("version 2"));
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
    use super::*;
    use proptest::prelude::*;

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
                ..
            }) => Err(Error::Data {
                path: as_path.to_path_buf(),
                line: if line > 0 { line + k } else { 0 },
                column,
                message,
            }
            .to_string()),
            Err(e) => Err(e.to_string()),
        }
    }

    /// The line numbers of a table.
    fn table_lines(t: &mut Table) -> Vec<&mut u64> {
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

    fn options(selector: u8) -> ReadOptions {
        ReadOptions {
            columns: Columns {
                vector: ["x", "y", "z"].map(String::from),
                reference: (selector & 1 == 0).then(|| "f".to_string()),
            },
            field: (selector & 1 == 1).then_some(49_000.0),
            skip_bad: selector & 2 != 0,
            skip_lines: 0,
        }
    }

    /// A result as comparable text: the table, or the error's message.
    fn outcome(r: Result<Table>) -> std::result::Result<Table, String> {
        r.map_err(|e| e.to_string())
    }

    /// The table's values to the bit (`PartialEq` on f64 says -0 == 0).
    fn bits(t: &Table) -> Vec<u64> {
        t.m.iter()
            .flatten()
            .chain(&t.f)
            .map(|v| v.to_bits())
            .collect()
    }

    fn read_raw(
        text: &[u8],
        opts: &ReadOptions,
        route: Route,
        chunk: usize,
        fail: Option<usize>,
    ) -> Result<Table> {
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
    ) -> std::result::Result<Table, String> {
        outcome(read_raw(text, opts, route, chunk, fail))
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
            (&b""[..], 1, "gen.csv: the file has only 0 lines; --skip-lines 1 leaves no header"),
            (b"a\nb", 5, "gen.csv: the file has only 2 lines; --skip-lines 5 leaves no header"),
            (b"a\nb\n", 2, "gen.csv: the file has only 2 lines; --skip-lines 2 leaves no header"),
            (b"a\r\n", 1, "gen.csv: the file has only 1 line; --skip-lines 1 leaves no header"),
            (b"a\r", 1, "gen.csv: the file has only 1 line; --skip-lines 1 leaves no header"),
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
        let dir = std::env::temp_dir();
        let stem = format!("fluxcal-applyskip-{}", std::process::id());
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
            selector in 0u8..4,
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
            let dir = std::env::temp_dir();
            let stem = format!("fluxcal-fasteq-{}-{case}", std::process::id());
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
