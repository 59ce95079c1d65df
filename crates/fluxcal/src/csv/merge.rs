//! Time alignment of a vector log and a scalar log.
//!
//! A fluxgate and a proton (or Overhauser) magnetometer are usually logged by
//! separate instruments, each with its own clock and rate. [`merge_csv`]
//! gives every vector row the scalar magnitude at its timestamp, by linear
//! interpolation between the two scalar samples around it:
//!
//! ```text
//! t_q  = t_vector + lag
//! F    = F_i + (F_{i+1} - F_i) (t_q - t_i) / (t_{i+1} - t_i),   t_i <= t_q <= t_{i+1}
//! ```
//!
//! `lag` is the known delay of the scalar log: the scalar value measured at
//! vector time `t` carries the timestamp `t + lag` (e.g. a proton
//! magnetometer that stamps the end of its polarise–count cycle). A vector
//! row is dropped, not extrapolated, when `t_q` lies outside the scalar log,
//! or inside a gap of the scalar log longer than `max_gap` (an interval with
//! no scalar reading cannot be bridged by a straight line).
//!
//! The scalar log is held in memory (two `f64` per row); the vector log is
//! streamed row by row to the output, which is written atomically.

use super::{AtomicFile, CsvInput};
use crate::error::{Error, Result};
use std::path::{Path, PathBuf};

/// Options of [`merge_csv`].
#[derive(Debug, Clone, PartialEq)]
pub struct MergeOptions {
    /// Time column of the vector log, seconds.
    pub vector_time: String,
    /// Time column of the scalar log, seconds (same clock as the vector log).
    pub scalar_time: String,
    /// Magnitude column of the scalar log; the output gets a column of the
    /// same name.
    pub scalar_column: String,
    /// Delay of the scalar log, seconds (see the module documentation).
    pub lag_s: f64,
    /// Longest interval between scalar samples that is interpolated across,
    /// seconds; `None`: three times the scalar log's median interval.
    pub max_gap_s: Option<f64>,
}

/// Counts of a [`merge_csv`] run.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct MergeSummary {
    /// Rows of the scalar log.
    pub scalar_rows: usize,
    /// Vector rows read.
    pub vector_rows: u64,
    /// Vector rows written with an interpolated reference.
    pub used: u64,
    /// Dropped: before the first scalar sample.
    pub dropped_before: u64,
    /// Dropped: after the last scalar sample.
    pub dropped_after: u64,
    /// Dropped: inside a gap of the scalar log longer than `max_gap_s`.
    pub dropped_gap: u64,
    /// The gap limit used, seconds.
    pub max_gap_s: f64,
    /// Median interval of the scalar log, seconds.
    pub scalar_median_interval_s: f64,
    /// Number of scalar intervals longer than `max_gap_s`.
    pub gaps: usize,
}

impl MergeSummary {
    /// All dropped rows.
    pub fn dropped(&self) -> u64 {
        self.dropped_before + self.dropped_after + self.dropped_gap
    }
}

fn shown(path: &Path) -> PathBuf {
    if path.as_os_str() == super::STDIO {
        PathBuf::from("<stdin>")
    } else {
        path.to_path_buf()
    }
}

fn data_err(path: &Path, line: u64, column: Option<&str>, message: String) -> Error {
    Error::Data {
        path: shown(path),
        line,
        column: column.map(String::from),
        message,
        option: None,
    }
}

/// [`data_err`] whose message names the option `option` in backticks.
fn data_err_option(
    path: &Path,
    line: u64,
    column: Option<&str>,
    option: &str,
    message: String,
) -> Error {
    Error::Data {
        path: shown(path),
        line,
        column: column.map(String::from),
        message,
        option: Some(option.into()),
    }
}

/// A scalar log: strictly increasing times and their magnitudes.
#[derive(Debug, Clone, PartialEq)]
pub struct ScalarLog {
    /// Times, seconds, strictly increasing.
    pub t: Vec<f64>,
    /// Magnitudes at those times.
    pub f: Vec<f64>,
}

/// Where a query time falls in a [`ScalarLog`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Lookup {
    /// The interpolated magnitude.
    Value(f64),
    /// Before the first sample.
    Before,
    /// After the last sample.
    After,
    /// Inside an interval longer than the gap limit.
    Gap,
}

impl ScalarLog {
    /// Reads the time and magnitude columns of a CSV file; the times must
    /// increase strictly (the error names the first line where they do not).
    pub fn read(path: &Path, time: &str, column: &str) -> Result<ScalarLog> {
        let mut input = CsvInput::open(path)?;
        let ti = input.column(time)?;
        let fi = input.column(column)?;
        let mut log = ScalarLog {
            t: Vec::new(),
            f: Vec::new(),
        };
        let mut rec = ::csv::ByteRecord::new();
        while input.next_record(&mut rec)? {
            let line = rec.position().map(|p| p.line()).unwrap_or(0);
            let t =
                super::parse_field(&rec[ti]).map_err(|e| data_err(path, line, Some(time), e))?;
            let f =
                super::parse_field(&rec[fi]).map_err(|e| data_err(path, line, Some(column), e))?;
            if f <= 0.0 {
                return Err(data_err(
                    path,
                    line,
                    Some(column),
                    format!("the magnitude {f} is not positive"),
                ));
            }
            if let Some(&prev) = log.t.last() {
                if t <= prev {
                    return Err(data_err(
                        path,
                        line,
                        Some(time),
                        format!("time {t} does not increase (previous row: {prev}); sort the scalar log by time"),
                    ));
                }
            }
            log.t.push(t);
            log.f.push(f);
        }
        if log.t.len() < 2 {
            return Err(data_err(
                path,
                0,
                None,
                format!(
                    "the scalar log has {} rows; interpolation needs at least 2",
                    log.t.len()
                ),
            ));
        }
        Ok(log)
    }

    /// Median interval between consecutive samples, seconds.
    pub fn median_interval(&self) -> f64 {
        let mut d: Vec<f64> = self.t.windows(2).map(|w| w[1] - w[0]).collect();
        let mid = d.len() / 2;
        let (_, m, _) = d.select_nth_unstable_by(mid, |a, b| a.total_cmp(b));
        *m
    }

    /// The magnitude at time `tq` by linear interpolation (module docs).
    pub fn at(&self, tq: f64, max_gap: f64) -> Lookup {
        let t = &self.t;
        if tq < t[0] {
            return Lookup::Before;
        }
        if tq > t[t.len() - 1] {
            return Lookup::After;
        }
        // First index with t > tq; tq lies in [t[j-1], t[j]].
        let j = t.partition_point(|&x| x <= tq);
        if j == t.len() || t[j - 1] == tq {
            return Lookup::Value(self.f[j - 1]);
        }
        let (t0, t1) = (t[j - 1], t[j]);
        if t1 - t0 > max_gap {
            return Lookup::Gap;
        }
        let w = (tq - t0) / (t1 - t0);
        Lookup::Value(self.f[j - 1] + (self.f[j] - self.f[j - 1]) * w)
    }
}

/// Writes the rows of `vector` that fall within the scalar log to `output`,
/// with a column `options.scalar_column` holding the interpolated magnitude
/// appended; every other column passes through unchanged.
///
/// ```
/// use fluxcal::csv::merge::{merge_csv, MergeOptions};
///
/// let dir = std::env::temp_dir().join(format!("fluxcal-merge-doc-{}", std::process::id()));
/// std::fs::create_dir_all(&dir)?;
/// let (vector, scalar, out) = (dir.join("v.csv"), dir.join("s.csv"), dir.join("m.csv"));
/// std::fs::write(&vector, "t,x,y,z\n0.5,1,2,3\n5,1,2,3\n")?;
/// std::fs::write(&scalar, "t,f\n0,49000\n1,49002\n")?;
/// let options = MergeOptions {
///     vector_time: "t".into(),
///     scalar_time: "t".into(),
///     scalar_column: "f".into(),
///     lag_s: 0.0,
///     max_gap_s: None,
/// };
/// let summary = merge_csv(&vector, &scalar, &out, &options)?;
/// // The row at t = 5 s lies after the scalar log and is dropped.
/// assert_eq!((summary.used, summary.dropped_after), (1, 1));
/// assert_eq!(std::fs::read_to_string(&out)?, "t,x,y,z,f\n0.5,1,2,3,49001.0\n");
/// std::fs::remove_dir_all(&dir)?;
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn merge_csv(
    vector: &Path,
    scalar: &Path,
    output: &Path,
    options: &MergeOptions,
) -> Result<MergeSummary> {
    // Also refuses both logs on standard input (Error::StdioTwice).
    super::ensure_distinct(output, &[vector, scalar])?;
    if !options.lag_s.is_finite() {
        return Err(Error::option(
            "lag_s",
            format!(
                "the lag must be a finite number of seconds, got {}",
                options.lag_s
            ),
        ));
    }
    if let Some(g) = options.max_gap_s {
        if !(g.is_finite() && g > 0.0) {
            return Err(Error::option(
                "max_gap_s",
                format!("the gap limit must be a positive number of seconds, got {g}"),
            ));
        }
    }
    let log = ScalarLog::read(scalar, &options.scalar_time, &options.scalar_column)?;
    let median = log.median_interval();
    let max_gap = options.max_gap_s.unwrap_or(3.0 * median);
    let mut summary = MergeSummary {
        scalar_rows: log.t.len(),
        max_gap_s: max_gap,
        scalar_median_interval_s: median,
        gaps: log.t.windows(2).filter(|w| w[1] - w[0] > max_gap).count(),
        ..MergeSummary::default()
    };
    let mut input = CsvInput::open(vector)?;
    let ti = input.column(&options.vector_time)?;
    if input.header_names().contains(&options.scalar_column) {
        return Err(data_err(
            vector,
            1,
            Some(&options.scalar_column),
            format!(
                "the vector log already has a column '{}'; the merged reference would shadow it (rename it, or name the scalar column differently)",
                options.scalar_column
            ),
        ));
    }
    let werr = |e: ::csv::Error| Error::Io {
        path: output.into(),
        error: std::io::Error::other(e.to_string()),
    };
    let mut writer = ::csv::WriterBuilder::new().from_writer(AtomicFile::create(output)?);
    let mut header = input.headers().clone();
    header.push_field(options.scalar_column.as_bytes());
    writer.write_byte_record(&header).map_err(werr)?;
    let mut rec = ::csv::ByteRecord::new();
    let mut buf = ryu::Buffer::new();
    while input.next_record(&mut rec)? {
        summary.vector_rows += 1;
        let line = rec.position().map(|p| p.line()).unwrap_or(0);
        let t = super::parse_field(&rec[ti])
            .map_err(|e| data_err(vector, line, Some(&options.vector_time), e))?;
        match log.at(t + options.lag_s, max_gap) {
            Lookup::Value(f) => {
                rec.push_field(buf.format(f).as_bytes());
                writer.write_byte_record(&rec).map_err(werr)?;
                summary.used += 1;
            }
            Lookup::Before => summary.dropped_before += 1,
            Lookup::After => summary.dropped_after += 1,
            Lookup::Gap => summary.dropped_gap += 1,
        }
    }
    if summary.used == 0 {
        return Err(data_err_option(
            vector,
            0,
            None,
            "lag_s",
            format!(
                "no vector row falls within the scalar log ({} before, {} after, {} in gaps): check the time columns, their clocks and `lag_s`",
                summary.dropped_before, summary.dropped_after, summary.dropped_gap
            ),
        ));
    }
    let out = writer.into_inner().map_err(|e| Error::Io {
        path: output.into(),
        error: e.into_error(),
    })?;
    out.commit()?;
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interpolation_gaps_and_ends() {
        let log = ScalarLog {
            t: vec![0.0, 1.0, 2.0, 10.0, 11.0],
            f: vec![100.0, 110.0, 90.0, 50.0, 60.0],
        };
        assert_eq!(log.median_interval(), 1.0);
        assert_eq!(log.at(0.25, 3.0), Lookup::Value(102.5));
        assert_eq!(log.at(1.0, 3.0), Lookup::Value(110.0));
        assert_eq!(log.at(1.5, 3.0), Lookup::Value(100.0));
        assert_eq!(log.at(11.0, 3.0), Lookup::Value(60.0));
        assert_eq!(log.at(-0.1, 3.0), Lookup::Before);
        assert_eq!(log.at(11.1, 3.0), Lookup::After);
        assert_eq!(log.at(5.0, 3.0), Lookup::Gap);
        // A sample exactly on a scalar timestamp needs no bridging.
        assert_eq!(log.at(10.0, 3.0), Lookup::Value(50.0));
        assert_eq!(log.at(5.0, 9.0), Lookup::Value(75.0));
    }
}
