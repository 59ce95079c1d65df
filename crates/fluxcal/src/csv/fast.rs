//! The fast path for plain numeric CSV: the input is read in blocks of
//! [`BLOCK`] bytes cut after their last line break, and each block is split
//! into pieces of about [`PIECE`] bytes that are tokenized and parsed in
//! parallel; the next block is read, and the previous one's result used,
//! while the current one is parsed ([`drive`]), so at most three blocks are
//! held at a time.
//!
//! It handles exactly the CSV in which the csv crate (with fluxcal's reader
//! settings: `,` delimiter, `"` quote, no comments, no trimming, header
//! required, equal field counts) sees a record in every non-empty line:
//! lines end with `\n` or `\r\n`, no field holds a `"`, every line has the
//! header's number of fields, and empty lines are skipped. Then a record's
//! fields are the bytes between the commas, which the csv crate would give
//! too, and the same [`super::parse_field`] (or [`parse_prefix`], proven
//! equal) makes the same values and messages. Anything else — a quote, a
//! lone `\r`, a wrong field count, a line longer than a block — sends the
//! input from the start of that block on to the csv-crate path
//! ([`Fallback`]), with the line numbers carried over: every message then
//! comes from the code that makes it on any input.

use super::input::{count_breaks, display, CsvInput};
use crate::error::{Error, Result};
use rayon::prelude::*;
use std::collections::VecDeque;
use std::io::{self, Read};
use std::path::PathBuf;

/// Bytes read per block (a block ends after its last line break).
pub(super) const BLOCK: usize = 1 << 20;
/// Approximate bytes per parallel piece of a block.
const PIECE: usize = 64 << 10;

/// Block and piece sizes: [`BLOCK`] and [`PIECE`], or small ones in tests
/// so that short inputs cross many block and piece boundaries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct Sizes {
    /// Bytes read per block.
    pub(super) block: usize,
    /// Approximate bytes per piece.
    pub(super) piece: usize,
}

impl Sizes {
    /// The sizes used outside tests.
    pub(super) const DEFAULT: Sizes = Sizes {
        block: BLOCK,
        piece: PIECE,
    };
}

/// Bytes that end a field or a line, or that the fast path does not handle.
const SPECIAL: [bool; 256] = {
    let mut t = [false; 256];
    t[b',' as usize] = true;
    t[b'\n' as usize] = true;
    t[b'\r' as usize] = true;
    t[b'"' as usize] = true;
    t
};

/// Powers of ten exactly representable as `f64` (10^22 is the last).
const POW10: [f64; 23] = [
    1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15, 1e16,
    1e17, 1e18, 1e19, 1e20, 1e21, 1e22,
];

/// The value of `b` when it is a plain decimal ([`parse_prefix`] covering
/// all of it): the form the tests compare with `str::parse::<f64>`.
#[cfg(test)]
fn parse_plain(b: &[u8]) -> Option<f64> {
    match parse_prefix(b, 0) {
        (v, end) if end == b.len() => v,
        _ => None,
    }
}

/// The longest prefix of `b[i..]` of the form `[+-]digits[.digits]`, and
/// the index where it stops; its value when it is a plain decimal (at least
/// one digit, at most 19, at most 22 after the point, the digits as an
/// integer at most 2^53), `None` otherwise (then [`super::parse_field`]
/// handles the field).
///
/// The value is `d / 10^k` for the integer `d` of the digits and `k` digits
/// after the point: both operands are exact in `f64` (d ≤ 2^53, 10^k for
/// k ≤ 22), so the one IEEE division rounds the exact decimal value
/// correctly (Clinger's fast path). `str::parse::<f64>` also returns the
/// correctly rounded value, so the two agree to the bit, signed zero
/// included; the property test `plain_parse_matches_std` checks it.
#[inline(always)]
fn parse_prefix(b: &[u8], mut i: usize) -> (Option<f64>, usize) {
    // Without branches: the signs of logged readings are random.
    let first = b.get(i).copied().unwrap_or(0);
    let neg = first == b'-';
    i += usize::from(neg || first == b'+');
    let (mut mant, mut n) = (0u64, 0usize);
    i = digits(b, i, &mut mant, &mut n);
    let mut frac = 0;
    if b.get(i) == Some(&b'.') {
        let before = n;
        i = digits(b, i + 1, &mut mant, &mut n);
        frac = n - before;
    }
    // 19 digits cannot overflow u64; beyond that `mant` wrapped and is
    // not used.
    if n == 0 || n > 19 || frac > 22 || mant > 1 << 53 {
        return (None, i);
    }
    let v = mant as f64 / POW10[frac];
    (Some(if neg { -v } else { v }), i)
}

/// Powers of ten as integers, for appending `k` ≤ 8 digits to a mantissa.
const POW10_INT: [u64; 9] = [
    1,
    10,
    100,
    1_000,
    10_000,
    100_000,
    1_000_000,
    10_000_000,
    100_000_000,
];

/// Appends the run of ASCII digits at `b[i..]` to `mant` (wrapping, with
/// their count added to `n`) and returns the index after the run. Eight
/// bytes at a time where eight are available (the SWAR method of
/// fast_float): subtracting `'0'` from each byte leaves values ≤ 9 exactly
/// at the digits, the first byte that is not one is found from the high
/// bits of `x + 0x76` per byte, and the digits before it are combined by
/// three multiplications. Carries and borrows between bytes only reach
/// bytes after the first non-digit, which are discarded.
#[inline]
fn digits(b: &[u8], mut i: usize, mant: &mut u64, n: &mut usize) -> usize {
    const ZEROS: u64 = 0x3030_3030_3030_3030;
    while let Some(word) = b.get(i..i + 8) {
        let w = u64::from_le_bytes(word.try_into().expect("8 bytes"));
        let x = w.wrapping_sub(ZEROS);
        let high = (x.wrapping_add(0x7676_7676_7676_7676) | x) & 0x8080_8080_8080_8080;
        let k = (high.trailing_zeros() / 8) as usize;
        if k == 0 {
            return i;
        }
        // The k digits as the last of eight (leading zeros before them);
        // the first digit is the lowest byte.
        let v = x << (8 * (8 - k));
        let v = v.wrapping_mul(10).wrapping_add(v >> 8);
        let v = ((v & 0x0000_00FF_0000_00FF).wrapping_mul(0x000F_4240_0000_0064))
            .wrapping_add(((v >> 16) & 0x0000_00FF_0000_00FF).wrapping_mul(0x0000_2710_0000_0001))
            >> 32;
        *mant = mant.wrapping_mul(POW10_INT[k]).wrapping_add(v);
        *n += k;
        i += k;
        if k < 8 {
            return i;
        }
    }
    while let Some(&c) = b.get(i) {
        if !c.is_ascii_digit() {
            break;
        }
        *mant = mant.wrapping_mul(10).wrapping_add(u64::from(c - b'0'));
        *n += 1;
        i += 1;
    }
    i
}

/// Why a piece cannot be handled here.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct Unsupported;

/// Calls `row(line, bytes, ends, values)` for each record of `piece` (whole
/// lines, the last possibly without its line break), where `line` counts
/// the line breaks before the record in `piece`, `bytes` starts at the
/// record's first byte, `ends[k]` is the end of field `k` in `bytes` and,
/// for the fields with `wanted[k]`, `values[k]` is the field's value when
/// it is a plain decimal ([`parse_prefix`]) and NaN otherwise (which
/// [`parse_prefix`] never returns). Returns the number of line breaks in
/// `piece`, or [`Unsupported`] when a line is not plain CSV with
/// `wanted.len()` fields (see the module documentation). Empty lines are
/// skipped, as the csv crate skips them.
#[inline]
pub(super) fn scan<F>(piece: &[u8], wanted: &[bool], mut row: F) -> Result<u64, Unsupported>
where
    F: FnMut(u64, &[u8], &[usize], &[f64]),
{
    let ncols = wanted.len();
    let n = piece.len();
    let mut ends = vec![0usize; ncols];
    let mut values = vec![f64::NAN; ncols];
    let mut pos = 0;
    let mut breaks = 0u64;
    while pos < n {
        let start = pos;
        match piece[pos] {
            b'\n' => {
                pos += 1;
                breaks += 1;
                continue;
            }
            b'\r' if piece.get(pos + 1) == Some(&b'\n') => {
                pos += 2;
                breaks += 1;
                continue;
            }
            _ => {}
        }
        let mut k = 0;
        let newline = loop {
            let mut v = f64::NAN;
            if wanted[k] {
                let (value, end) = parse_prefix(piece, pos);
                pos = end;
                match (value, piece.get(pos)) {
                    (Some(x), None) => v = x,
                    (Some(x), Some(&c)) if SPECIAL[c as usize] => v = x,
                    _ => {}
                }
            }
            while pos < n && !SPECIAL[piece[pos] as usize] {
                pos += 1;
            }
            ends[k] = pos - start;
            values[k] = v;
            k += 1;
            if pos == n {
                break false;
            }
            match piece[pos] {
                b',' if k < ncols => pos += 1,
                b'\n' => {
                    pos += 1;
                    break true;
                }
                b'\r' if piece.get(pos + 1) == Some(&b'\n') => {
                    pos += 2;
                    break true;
                }
                // Too many fields, a quote, or a lone '\r' (a line break of
                // its own to the csv crate).
                _ => return Err(Unsupported),
            }
        };
        if k != ncols {
            return Err(Unsupported);
        }
        row(breaks, &piece[start..], &ends, &values);
        breaks += u64::from(newline);
    }
    Ok(breaks)
}

/// The bytes of field `k` of a record given to [`scan`]'s `row`.
#[inline]
pub(super) fn field<'a>(bytes: &'a [u8], ends: &[usize], k: usize) -> &'a [u8] {
    let start = if k == 0 { 0 } else { ends[k - 1] + 1 };
    &bytes[start..ends[k]]
}

/// Splits a block into pieces of about `size` bytes, each ending after a
/// `\n` (the last one at the block's end).
fn pieces(block: &[u8], size: usize) -> Vec<&[u8]> {
    let size = size.max(1);
    let mut out = Vec::with_capacity(block.len() / size + 1);
    let mut rest = block;
    while rest.len() > size {
        match rest[size..].iter().position(|&c| c == b'\n') {
            Some(i) => {
                let (a, b) = rest.split_at(size + i + 1);
                out.push(a);
                rest = b;
            }
            None => break,
        }
    }
    if !rest.is_empty() {
        out.push(rest);
    }
    out
}

/// Runs `part` on the pieces of `block` in parallel; gives the results in
/// order with, for each, the line breaks before it in the block, and the
/// block's total number of line breaks; [`Unsupported`] if any piece is.
pub(super) fn parse_block<T, P>(
    block: &[u8],
    piece: usize,
    part: P,
) -> Result<(Vec<(u64, T)>, u64), Unsupported>
where
    T: Send,
    P: Fn(&[u8]) -> Result<(T, u64), Unsupported> + Sync,
{
    let parts = pieces(block, piece)
        .into_par_iter()
        .map(&part)
        .collect::<Result<Vec<_>, _>>()?;
    let mut breaks = 0;
    let out = parts
        .into_iter()
        .map(|(t, b)| {
            let before = breaks;
            breaks += b;
            (before, t)
        })
        .collect();
    Ok((out, breaks))
}

/// The input after its header, read in blocks.
pub(super) struct Blocks {
    path: PathBuf,
    /// The header as one CSV line, to restart the csv-crate path mid-file.
    header: Vec<u8>,
    inner: Box<dyn Read>,
    /// Bytes read but not yet given out in a block (after the last line
    /// break read).
    carry: Vec<u8>,
    /// Set when the input has ended (its end, or a read error).
    ended: bool,
    /// The read error that ended the input, given out after the last block.
    error: Option<io::Error>,
    /// File offset of `carry[0]` (the stream's plus any skipped preamble).
    offset: u64,
    /// Line of the first byte given out by the next block.
    line: u64,
    /// Spare buffers for blocks (at most three are in use).
    spare: Vec<Vec<u8>>,
    /// Fields per record (the header's).
    width: usize,
    sizes: Sizes,
    /// Whether the header ended with a `\r` whose `\n`, if it follows, is
    /// the same line break (and not read yet when the header was parsed).
    skip_lf: bool,
}

/// A block: whole lines, or the input's last bytes.
pub(super) struct Block {
    pub(super) data: Vec<u8>,
    /// Whether the input ends after it.
    pub(super) last: bool,
    /// File offset of the byte after it (for progress).
    pub(super) end: u64,
}

impl Blocks {
    /// Takes the input after the header from `input`, or gives `input` back
    /// when its header is not one plain line (then the line numbers of a
    /// restart would need the csv crate's view of that header).
    pub(super) fn new(input: CsvInput, sizes: Sizes) -> std::result::Result<Blocks, Box<CsvInput>> {
        let plain = input
            .headers
            .iter()
            .all(|h| !h.iter().any(|&c| SPECIAL[c as usize]));
        if !plain {
            return Err(Box::new(input));
        }
        let CsvInput {
            path,
            reader,
            headers,
            window,
            base,
            ..
        } = input;
        // Where the csv crate's parse of the header ended.
        let header_end = reader.position().byte();
        let mut header = headers.iter().collect::<Vec<_>>().join(&b","[..]);
        header.push(b'\n');
        let tracked = reader.into_inner();
        drop(tracked.window);
        let window = std::mem::take(&mut *window.borrow_mut());
        // Nothing has been forgotten yet (no record was read): the window
        // holds every byte read from offset 0, including what the csv
        // crate's buffer holds beyond the header.
        debug_assert_eq!(window.start, 0);
        let mut bytes = Vec::from(window.bytes);
        let split = usize::try_from(header_end)
            .unwrap_or(usize::MAX)
            .min(bytes.len());
        // Counted on from the lines skipped before the stream.
        let (breaks, last_cr) = count_breaks(&bytes[..split], (window.breaks, window.last_cr));
        bytes.drain(..split);
        Ok(Blocks {
            path,
            header,
            inner: tracked.inner,
            carry: bytes,
            ended: false,
            error: None,
            offset: base + split as u64,
            skip_lf: last_cr,
            line: breaks + 1,
            spare: Vec::new(),
            width: headers.len(),
            sizes,
        })
    }

    /// Fields per record (the header's).
    pub(super) fn width(&self) -> usize {
        self.width
    }

    /// Approximate bytes per parallel piece.
    pub(super) fn piece(&self) -> usize {
        self.sizes.piece
    }

    /// Reads the next block; `None` when nothing is left.
    pub(super) fn next_block(&mut self) -> Option<Block> {
        let mut data = self.spare.pop().unwrap_or_default();
        data.clear();
        data.append(&mut self.carry);
        let block = self.sizes.block;
        if data.capacity() < block {
            data.reserve(block - data.len());
        }
        loop {
            if !self.ended && data.len() < block {
                // `read_to_end` on a `take` fills the block (retrying
                // interrupted reads) or stops at the input's end; on an
                // error the bytes read before it are kept.
                let want = (block - data.len()) as u64;
                match (&mut self.inner).take(want).read_to_end(&mut data) {
                    Ok(k) if (k as u64) < want => self.ended = true,
                    Ok(_) => {}
                    Err(e) => {
                        self.ended = true;
                        self.error = Some(e);
                    }
                }
            }
            if self.skip_lf && !data.is_empty() {
                self.skip_lf = false;
                if data[0] == b'\n' {
                    data.drain(..1);
                    self.offset += 1;
                    // Read again if that '\n' was all there was.
                    continue;
                }
            }
            break;
        }
        if data.is_empty() {
            self.spare.push(data);
            return None;
        }
        if !self.ended || self.error.is_some() {
            // Keep the unfinished last line for the next block; after a read
            // error it is never given out (the csv crate drops it too).
            let cut = data.iter().rposition(|&c| c == b'\n').map_or(0, |i| i + 1);
            self.carry.extend_from_slice(&data[cut..]);
            data.truncate(cut);
        }
        self.offset += data.len() as u64;
        let last = self.ended && (self.carry.is_empty() || self.error.is_some());
        Some(Block {
            data,
            last,
            end: self.offset,
        })
    }

    /// Gives a block's buffer back for reuse.
    pub(super) fn recycle(&mut self, block: Block) {
        if self.spare.len() < 3 {
            self.spare.push(block.data);
        }
    }

    /// Whether `next_block` would return a block of no whole line although
    /// the input goes on (a line longer than a block).
    pub(super) fn stuck(&self, block: &Block) -> bool {
        block.data.is_empty() && !self.carry.is_empty()
    }

    /// Ends the input's reading after the last block: its read error, named
    /// as the csv-crate path names it.
    pub(super) fn finish(&mut self) -> Result<()> {
        match self.error.take() {
            Some(e) => Err(Error::Io {
                path: display(&self.path),
                // The csv crate's read errors carry no position, so that path
                // says line 0.
                error: io::Error::new(e.kind(), format!("read error at line 0: {e}")),
            }),
            None => Ok(()),
        }
    }

    /// The line of the first byte of the next block, after a block of
    /// `breaks` line breaks has been consumed.
    pub(super) fn advance(&mut self, breaks: u64) {
        self.line += breaks;
    }

    /// The csv-crate reader from the start of `blocks` (not yet consumed, in
    /// order) on, with the same line numbers, and the stream offset that its
    /// byte 0 after the header stands for.
    pub(super) fn fallback(self, blocks: Vec<Block>) -> Result<Fallback> {
        let start = blocks
            .first()
            .map_or(self.offset, |b| b.end - b.data.len() as u64);
        let mut queue: VecDeque<Vec<u8>> = blocks.into_iter().map(|b| b.data).collect();
        queue.push_back(self.carry);
        let header_len = self.header.len() as u64;
        queue.push_front(self.header);
        let replay = Replay {
            queue,
            error: self.error,
            inner: self.inner,
        };
        // The header line is one line break; the first replayed byte is at
        // `self.line`.
        let input =
            CsvInput::from_reader_at(Box::new(replay), &self.path, self.line.saturating_sub(2), 0)?;
        Ok(Fallback {
            input,
            header_len,
            start,
        })
    }
}

/// The csv-crate reader that takes over from the fast path.
pub(super) struct Fallback {
    pub(super) input: CsvInput,
    /// Length of the header line replayed before the data.
    pub(super) header_len: u64,
    /// File offset of the first replayed data byte.
    pub(super) start: u64,
}

impl Fallback {
    /// Maps a byte offset of the replayed stream to the file's.
    pub(super) fn offsets(&self) -> impl Fn(u64) -> u64 {
        let (start, header_len) = (self.start, self.header_len);
        move |byte| (byte + start).saturating_sub(header_len)
    }
}

/// Bytes already read, then the read error that ended the input (if any),
/// then the rest of the input.
struct Replay {
    queue: VecDeque<Vec<u8>>,
    error: Option<io::Error>,
    inner: Box<dyn Read>,
}

impl Read for Replay {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        while let Some(front) = self.queue.front_mut() {
            if front.is_empty() {
                self.queue.pop_front();
                continue;
            }
            let k = front.len().min(buf.len());
            buf[..k].copy_from_slice(&front[..k]);
            front.drain(..k);
            return Ok(k);
        }
        if let Some(e) = self.error.take() {
            return Err(e);
        }
        self.inner.read(buf)
    }
}

/// Buffers given back after use, for the next piece: fresh buffers would be
/// fresh pages, and page faults taken on several threads at once serialise
/// in the kernel (at 3 × 10^5 rows they were a quarter of the read's time).
pub(super) struct Pool<T>(std::sync::Mutex<Vec<T>>);

impl<T> Default for Pool<T> {
    fn default() -> Self {
        Pool(std::sync::Mutex::new(Vec::new()))
    }
}

impl<T: Default> Pool<T> {
    /// A buffer given back earlier, or a new one.
    pub(super) fn take(&self) -> T {
        self.0
            .lock()
            .ok()
            .and_then(|mut p| p.pop())
            .unwrap_or_default()
    }

    /// Gives a buffer back (dropped if the pool is poisoned).
    pub(super) fn give(&self, t: T) {
        if let Ok(mut p) = self.0.lock() {
            p.push(t);
        }
    }
}

/// What the fast path did with an input.
pub(super) enum Outcome {
    /// It read everything.
    Done,
    /// The rest must go through the csv-crate path.
    Fallback(Box<Fallback>),
}

/// Reads `blocks` to the end, running `process` on each block and
/// `consume` on each result in order with the line of the block's first
/// byte and the file offset after it, then `progress` with that offset;
/// switches to the csv-crate path at the first block `process` refuses.
///
/// Three stages overlap: while block i is processed (in parallel, on
/// rayon's threads), the result of block i − 1 is consumed (e.g. copied
/// into the table or written out) as one more task on rayon's threads, and
/// this thread reads block i + 1. So at most three blocks are held at a
/// time, whatever the input's length. Consuming on this thread instead
/// made it the bottleneck: at 3 × 10^5 rows reading took as long on two
/// threads as on one.
pub(super) fn drive<T, P, C>(
    mut blocks: Blocks,
    process: P,
    mut consume: C,
    progress: &mut dyn FnMut(u64),
) -> Result<Outcome>
where
    T: Send,
    P: Fn(&[u8]) -> Result<(T, u64), Unsupported> + Sync,
    C: FnMut(T, u64, u64) -> Result<()> + Send,
{
    let mut current = blocks.next_block();
    // The last processed block, its result and its first line.
    let mut done: Option<(Block, T, u64)> = None;
    loop {
        let Some(block) = current.take() else {
            if let Some((block, t, line)) = done.take() {
                consume(t, line, block.end)?;
                progress(block.end);
            }
            if blocks.error.is_some() && !blocks.carry.is_empty() {
                // A read error after an unfinished line: what the csv crate
                // makes of that line (a record if it ends with a lone '\r')
                // is its to say.
                return Ok(Outcome::Fallback(Box::new(blocks.fallback(Vec::new())?)));
            }
            blocks.finish()?;
            return Ok(Outcome::Done);
        };
        if blocks.stuck(&block) {
            if let Some((block, t, line)) = done.take() {
                consume(t, line, block.end)?;
                progress(block.end);
            }
            return Ok(Outcome::Fallback(Box::new(blocks.fallback(vec![block])?)));
        }
        let mut result = None;
        let mut consumed = Ok(());
        let (old, pending) = match done.take() {
            Some((old, t, line)) => {
                let end = old.end;
                (Some(old), Some((t, line, end)))
            }
            None => (None, None),
        };
        rayon::in_place_scope(|s| {
            let (process, result, data) = (&process, &mut result, &block.data);
            s.spawn(move |_| *result = Some(process(data)));
            if let Some((t, line, end)) = pending {
                let (consume, consumed) = (&mut consume, &mut consumed);
                s.spawn(move |_| *consumed = consume(t, line, end));
            }
            if !block.last {
                current = blocks.next_block();
            }
        });
        consumed?;
        if let Some(old) = old {
            progress(old.end);
            blocks.recycle(old);
        }
        match result.expect("the scope ran the parse") {
            Ok((t, breaks)) => {
                done = Some((block, t, blocks.line));
                blocks.advance(breaks);
            }
            Err(Unsupported) => {
                let pending = std::iter::once(block).chain(current).collect();
                return Ok(Outcome::Fallback(Box::new(blocks.fallback(pending)?)));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn plain_parse_examples() {
        for s in [
            "0",
            "-0",
            "-0.0",
            "+1",
            "1.",
            ".5",
            "-.5",
            "12345.678",
            "49000.00",
        ] {
            let want: f64 = s.parse().unwrap();
            let got = parse_plain(s.as_bytes()).unwrap();
            assert_eq!(got.to_bits(), want.to_bits(), "{s}");
        }
        for s in [
            "", "-", "+", ".", "-.", "1e3", " 1", "1 ", "1.2.3", "--1", "inf", "0x1",
        ] {
            assert_eq!(parse_plain(s.as_bytes()), None, "{s}");
        }
        // More than 19 digits, or above 2^53: left to std.
        assert_eq!(parse_plain(b"12345678901234567890"), None);
        assert_eq!(parse_plain(b"9007199254740993"), None);
        assert!(parse_plain(b"9007199254740992").is_some());
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(20_000))]
        /// Whatever `parse_plain` accepts, std accepts with the same bits;
        /// the same with bytes after the field (where the eight-byte digit
        /// reads of `digits` apply).
        #[test]
        fn plain_parse_matches_std(
            s in "[-+]?[0-9]{0,20}(\\.[0-9]{0,24})?",
            tail in "[,\n0-9a.]{0,9}",
        ) {
            let std = s.parse::<f64>().ok();
            if let Some(v) = parse_plain(s.as_bytes()) {
                let want = std.expect("std accepts what the fast path accepts");
                prop_assert_eq!(v.to_bits(), want.to_bits());
            }
            let padded = format!("{s},{tail}");
            let (v, end) = parse_prefix(padded.as_bytes(), 0);
            prop_assert_eq!(end, s.len());
            prop_assert_eq!(v.map(f64::to_bits), parse_plain(s.as_bytes()).map(f64::to_bits));
        }

        /// Digits of any value below 2^53 with up to 22 after the point: the
        /// fast path must accept them (so it is used) and agree.
        #[test]
        fn plain_parse_accepts_plain_decimals(m in 0u64..(1 << 53), k in 0usize..=15, neg: bool) {
            let digits = m.to_string();
            let s = if k == 0 || k >= digits.len() {
                format!("{}{}", if neg { "-" } else { "" }, digits)
            } else {
                let (a, b) = digits.split_at(digits.len() - k);
                format!("{}{a}.{b}", if neg { "-" } else { "" })
            };
            let v = parse_plain(s.as_bytes());
            prop_assert!(v.is_some(), "{}", s);
            prop_assert_eq!(v.unwrap().to_bits(), s.parse::<f64>().unwrap().to_bits());
        }
    }

    #[test]
    fn scan_fields_lines_and_refusals() {
        let mut rows = Vec::new();
        let text = b"1,2\n\n3,4\r\n\r\n5,\n";
        let breaks = scan(text, &[true, false], |line, bytes, ends, values| {
            assert!(!values[0].is_nan());
            rows.push((
                line,
                field(bytes, ends, 0).to_vec(),
                field(bytes, ends, 1).to_vec(),
            ))
        })
        .unwrap();
        assert_eq!(breaks, 5);
        assert_eq!(
            rows,
            vec![
                (0, b"1".to_vec(), b"2".to_vec()),
                (2, b"3".to_vec(), b"4".to_vec()),
                (4, b"5".to_vec(), b"".to_vec())
            ]
        );
        // No final line break.
        assert_eq!(scan(b"1,2", &[true, true], |_, _, _, _| {}), Ok(0));
        for bad in [
            &b"1,2,3\n"[..],
            b"1\n",
            b"\"1\",2\n",
            b"1,2\r3,4\n",
            b"1,2\r",
        ] {
            assert_eq!(
                scan(bad, &[true, true], |_, _, _, _| {}),
                Err(Unsupported),
                "{bad:?}"
            );
        }
        // A field that is not a plain decimal has no value (NaN).
        let mut seen = Vec::new();
        scan(b"1e3,-2.5\n", &[true, true], |_, _, _, v| {
            seen.extend_from_slice(v)
        })
        .unwrap();
        assert!(seen[0].is_nan());
        assert_eq!(seen[1], -2.5);
    }

    #[test]
    fn pieces_end_at_line_breaks() {
        let line = b"123.456,-789.012,345.678,49000.00\n";
        let block: Vec<u8> = line
            .iter()
            .copied()
            .cycle()
            .take(line.len() * 10_000)
            .collect();
        let parts = pieces(&block, PIECE);
        assert!(parts.len() > 2);
        assert_eq!(parts.iter().map(|p| p.len()).sum::<usize>(), block.len());
        assert!(parts.iter().all(|p| p.ends_with(b"\n")));
    }
}
