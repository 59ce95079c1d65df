//! Input plumbing shared by every reader: the standard-input convention,
//! column names, CSV records with exact line numbers, a skipped preamble
//! and the parse of one numeric field.

use crate::error::{Error, Result};
use std::cell::RefCell;
use std::fs::File;
use std::io::{self, BufReader, Read};
use std::path::{Path, PathBuf};
use std::rc::Rc;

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
    /// A temperature column read on the same rows into
    /// [`Samples::temperature`] (for a drift fit).
    pub temperature: Option<NamedColumn>,
    /// A time column read on the same rows into [`Samples::time`].
    pub time: Option<NamedColumn>,
    /// The three components of a vector reference, read on the same rows
    /// into [`Samples::reference`]; each must be a finite number, as the
    /// readings must. Without a `reference` column or a constant field its
    /// magnitude `|B_ref|` is the scalar reference `f`, and a row where it
    /// is not a positive finite number is malformed.
    pub reference_vector: Option<[String; 3]>,
}

impl Default for Columns {
    fn default() -> Self {
        Columns {
            vector: ["x", "y", "z"].map(String::from),
            reference: Some("f".into()),
            temperature: None,
            time: None,
            reference_vector: None,
        }
    }
}

/// A covariate column to read beside the samples: its header name and the
/// unit its values are in (recorded with the fit, e.g. `"degC"`, `"s"`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NamedColumn {
    /// The column's name in the header.
    pub name: String,
    /// The unit of its values.
    pub unit: String,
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
    /// Read with the csv crate only, without the block-parallel fast path:
    /// the same samples and errors, slower; the reference the fast path is
    /// tested against.
    pub exact: bool,
    /// The input's length in bytes, to size the samples once (for a path
    /// the file's size is used when `None`).
    pub size_hint: Option<u64>,
    /// Told the number of input bytes read after each batch of rows.
    pub progress: Option<crate::samples::Observer<u64>>,
    /// The fast path's block and piece sizes in bytes (1 MiB and 64 KiB
    /// when `None`): for the fuzz targets, so that short inputs cross
    /// block and piece boundaries. Same results with any sizes.
    #[doc(hidden)]
    pub block_sizes: Option<(usize, usize)>,
}

pub use crate::samples::{Samples, SkippedRow};

pub(crate) fn display(path: &Path) -> PathBuf {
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

/// Most header names a message lists ([`listed`]).
const MAX_LISTED: usize = 20;

/// A name as echoed in a message: its first 40 characters (`...` when
/// there are more) with control characters escaped, so that a hostile
/// header or option of a megabyte, or with terminal escapes, stays a
/// short, inert message.
pub(crate) fn shown(s: &str) -> String {
    let mut out = String::new();
    for (i, c) in s.chars().enumerate() {
        if i == 40 {
            out.push_str("...");
            break;
        }
        if c.is_control() {
            out.extend(c.escape_default());
        } else {
            out.push(c);
        }
    }
    out
}

/// The header names for a message: the first [`MAX_LISTED`], each
/// [`shown`], and how many more there are.
fn listed(names: &[String]) -> String {
    let mut out: Vec<String> = names.iter().take(MAX_LISTED).map(|n| shown(n)).collect();
    if names.len() > MAX_LISTED {
        out.push(format!("... ({} more)", names.len() - MAX_LISTED));
    }
    out.join(", ")
}

pub(super) fn data_err(
    path: &Path,
    line: u64,
    column: Option<&str>,
    message: impl Into<String>,
) -> Error {
    Error::Data {
        path: display(path),
        line,
        column: column.map(String::from),
        message: message.into(),
        option: None,
    }
}

/// [`data_err`] whose message names the option `option` in backticks.
pub(super) fn data_err_option(
    path: &Path,
    line: u64,
    column: Option<&str>,
    option: &str,
    message: impl Into<String>,
) -> Error {
    match data_err(path, line, column, message) {
        Error::Data {
            path,
            line,
            column,
            message,
            ..
        } => Error::Data {
            path,
            line,
            column,
            message,
            option: Some(option.into()),
        },
        other => other,
    }
}

/// Converts a csv crate error into one naming the file and line.
pub(super) fn csv_err(path: &Path, e: csv::Error) -> Error {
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
        if let Some(long) = err.get_ref().and_then(|e| e.downcast_ref::<LineTooLong>()) {
            return Error::Io {
                path: display(path),
                error: io::Error::new(err.kind(), long.to_string()),
            };
        }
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
    pub(super) path: PathBuf,
    pub(super) reader: csv::Reader<LineTracked>,
    pub(super) headers: csv::ByteRecord,
    pub(super) window: Rc<RefCell<ReadWindow>>,
    /// The header's line in the file.
    pub(super) header_line: u64,
    /// Bytes of the file before the reader's first byte (a skipped
    /// preamble), so that offsets given for progress are the file's.
    pub(super) base: u64,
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
    pub(super) fn from_reader_at(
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
    pub(crate) fn headers(&self) -> &csv::ByteRecord {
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
            let message = if names.iter().all(|n| n.is_empty()) {
                "no such column; the header names no columns (it is blank)".to_string()
            } else {
                let mut m = format!("no such column; the columns are: {}", listed(&names));
                // One field holding a whole header: another delimiter.
                if let [only] = names.as_slice() {
                    if let Some((_, what)) = [(';', "semicolons"), ('\t', "tabs"), ('|', "bars")]
                        .into_iter()
                        .find(|(d, _)| only.contains(*d))
                    {
                        m.push_str(&format!(
                            "; the header is one field separated by {what}: fluxcal reads comma-separated files (convert it, e.g. with tr)"
                        ));
                    }
                }
                m
            };
            data_err(&self.path, self.header_line, Some(&shown(name)), message)
        })?;
        // Reading the first of two equal names would silently pick one.
        if let Some((second, _)) = found.next() {
            return Err(data_err(
                &self.path,
                self.header_line,
                Some(&shown(name)),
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
    pub(crate) fn next_record(&mut self, rec: &mut csv::ByteRecord) -> Result<bool> {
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
pub(super) fn parse_field_slow(bytes: &[u8]) -> Result<f64, String> {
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
        // Echoed shortened: a field of a million digits is not a message.
        let short: String = t.chars().take(40).collect();
        let more = if short.len() < t.len() { "..." } else { "" };
        return Err(format!("'{short}{more}' is not a finite number"));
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

/// The bytes the CSV parser has read since the start of the last record, so
/// that a record's first line can be told exactly. The csv crate's position
/// is where its parse began, before it skips the `\n` of a CRLF and any blank
/// lines (on a CRLF file every line it reports is one too low: rust-csv issue
/// #395), and it counts only `\n`, while a lone `\r` also ends a record.
/// Here a line break is `\n`, `\r\n` or a lone `\r`.
#[derive(Debug, Default)]
pub(super) struct ReadWindow {
    /// Stream offset of `bytes[0]`.
    pub(super) start: u64,
    /// Line breaks before `start`.
    pub(super) breaks: u64,
    /// Whether the byte before `start` is a `\r`.
    pub(super) last_cr: bool,
    pub(super) bytes: std::collections::VecDeque<u8>,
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
pub(super) fn skip_preamble(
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
    Err(data_err_option(
        path,
        0,
        None,
        "skip_lines",
        format!(
            "the file has only {have} line{}; `skip_lines` {lines} leaves no header",
            if have == 1 { "" } else { "s" }
        ),
    ))
}

/// Adds the line breaks of `bytes` to `(breaks, last_cr)`, where `last_cr`
/// says whether the byte before `bytes` is a `\r` (whose `\n` is the same
/// break). Files without `\r` take the fast path: a plain count of `\n`.
pub(super) fn count_breaks(bytes: &[u8], (mut breaks, mut last_cr): (u64, bool)) -> (u64, bool) {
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
pub(super) struct LineTracked {
    pub(super) inner: Box<dyn Read>,
    pub(super) window: Rc<RefCell<ReadWindow>>,
}

impl Read for LineTracked {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        let n = self.inner.read(buf)?;
        let mut window = self.window.borrow_mut();
        window.bytes.extend(&buf[..n]);
        // The window holds the bytes since the start of the record being
        // parsed (plus at most one buffer of read-ahead), so its length
        // bounds the record's: checked once per read, not per byte.
        let limit = max_line_bytes();
        if window.bytes.len() > limit.saturating_add(READ_AHEAD) {
            let line = long_line(&window, limit);
            return Err(io::Error::new(
                io::ErrorKind::InvalidData,
                LineTooLong { line, limit },
            ));
        }
        Ok(n)
    }
}

/// The 1-based line of the first line in `window` longer than `limit`, or
/// of the window's first line when none is (a quoted field spreading one
/// record over many lines). Run once, on the error.
fn long_line(window: &ReadWindow, limit: usize) -> u64 {
    let (mut breaks, mut last_cr, mut len) = (window.breaks, window.last_cr, 0usize);
    for &c in &window.bytes {
        if c == b'\r' || (c == b'\n' && !last_cr) {
            breaks += 1;
            len = 0;
        } else if c != b'\n' {
            len += 1;
            if len > limit {
                return breaks + 1;
            }
        }
        last_cr = c == b'\r';
    }
    window.breaks + 1
}

/// The csv parser's read-ahead beyond the record it parses (its buffer).
const READ_AHEAD: usize = 1 << 17;

/// The default longest line of a CSV input, in bytes (1 MiB): a line of a
/// few hundred numeric fields is a few kB, and a longer one (a binary file,
/// `/dev/zero`, a line that never ends) would otherwise be held in memory
/// whole.
pub const DEFAULT_MAX_LINE_BYTES: usize = 1 << 20;

static MAX_LINE_BYTES: std::sync::atomic::AtomicUsize =
    std::sync::atomic::AtomicUsize::new(DEFAULT_MAX_LINE_BYTES);

/// The longest line (header or record) any CSV reader of this process
/// accepts, in bytes; see [`set_max_line_bytes`].
pub fn max_line_bytes() -> usize {
    MAX_LINE_BYTES.load(std::sync::atomic::Ordering::Relaxed)
}

/// Sets the longest line (header or record) every CSV reader of this
/// process accepts, in bytes (default [`DEFAULT_MAX_LINE_BYTES`]). A longer
/// line stops the read with an error naming the file, the line and the
/// limit; memory use stays bounded by about this much per reader.
pub fn set_max_line_bytes(bytes: usize) {
    MAX_LINE_BYTES.store(bytes.max(1), std::sync::atomic::Ordering::Relaxed);
}

/// The read error of a line longer than [`max_line_bytes`].
#[derive(Debug)]
pub(super) struct LineTooLong {
    line: u64,
    limit: usize,
}

impl std::fmt::Display for LineTooLong {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "line {} is longer than {} bytes, the limit for one line of a CSV file (is this a CSV file? the limit can be raised)",
            self.line, self.limit
        )
    }
}

impl std::error::Error for LineTooLong {}

/// The largest calibration or parameter file read, in bytes (16 MiB): a
/// calibration is a few kB, and a larger file would be held in memory and
/// parsed whole before it could be refused.
pub const MAX_JSON_BYTES: u64 = 16 << 20;

/// Reads a whole JSON input (a calibration or parameter file, or standard
/// input for `-`) of at most [`MAX_JSON_BYTES`]; a larger one is refused
/// with an error naming the file and the limit, after reading only the
/// limit.
pub fn read_json_text(path: &Path) -> Result<String> {
    let mut bytes = Vec::new();
    open_input(path)?
        .take(MAX_JSON_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(|error| Error::Io {
            path: display(path),
            error,
        })?;
    if bytes.len() as u64 > MAX_JSON_BYTES {
        return Err(Error::CalibrationFile {
            path: display(path),
            message: format!(
                "the file is larger than {} MiB, the limit for a calibration or parameter file (a calibration is a few kB)",
                MAX_JSON_BYTES >> 20
            ),
        });
    }
    // A byte-order mark (some editors save JSON with one) is not JSON text.
    if bytes.starts_with(b"\xef\xbb\xbf") {
        bytes.drain(..3);
    }
    String::from_utf8(bytes).map_err(|_| Error::CalibrationFile {
        path: display(path),
        message: "it is not UTF-8 text".into(),
    })
}

#[cfg(test)]
mod echo_tests {
    use super::*;

    #[test]
    fn header_names_are_listed_short_and_inert() {
        let names: Vec<String> = (1..=25).map(|i| i.to_string()).collect();
        let l = listed(&names);
        assert!(
            l.starts_with("1, 2, 3") && l.ends_with("20, ... (5 more)"),
            "{l}"
        );
        assert_eq!(listed(&["a\u{1b}[2J".to_string()]), "a\\u{1b}[2J");
        assert_eq!(shown(&"b".repeat(100)), format!("{}...", "b".repeat(40)));
    }
}
