//! Preparing raw logs: one averaged sample per sensor position.
//!
//! The paper's symmetric strategy holds the sensor still at each of 36
//! turntable positions for about a minute and averages the 20 Hz readings of
//! each position; averaging beats the fluxgate's noise down and leaves the
//! calibration to model the systematic errors. Two ways to form the positions:
//!
//! - [`average_by_label`]: the log has a column naming the position; all
//!   samples with the same label are averaged.
//! - [`detect_stationary`]: the log is a raw stream in which rotation stops
//!   between positions; the still segments are found from the readings.
//!
//! Both report every segment with its length and spread, and drop segments
//! that were not still (their spread is too large for a sensor at rest).
//!
//! The *spread* of a set of readings is the RMS distance from their mean,
//! `s = sqrt(Σ_i var_i)` over the three axes, in input units (for white noise
//! of standard deviation σ per axis, `s ≈ √3 σ`).

use super::{CsvInput, ReadOptions, Samples, SkippedRow};
use crate::error::{Error, Result};
use std::collections::HashMap;
use std::path::Path;

/// One averaged position (a label group or a still segment).
#[derive(Debug, Clone, PartialEq)]
pub struct Segment {
    /// The position label (`None` for a detected segment).
    pub label: Option<String>,
    /// Line of the segment's first sample in the file.
    pub first_line: u64,
    /// Line of the segment's last sample.
    pub last_line: u64,
    /// Number of samples.
    pub n: usize,
    /// Mean raw reading, input units.
    pub mean: [f64; 3],
    /// Mean reference magnitude.
    pub mean_f: f64,
    /// RMS distance of the readings from their mean, input units.
    pub spread: f64,
    /// Whether the segment is kept; `reason` says why not.
    pub kept: bool,
    /// Why the segment was dropped.
    pub reason: Option<String>,
}

/// Averaged samples and the report of every segment.
#[derive(Debug, Clone, PartialEq)]
pub struct Prepared {
    /// One sample per kept segment (`lines` holds each one's first line).
    pub samples: Samples,
    /// Every segment, kept or not, in file order.
    pub segments: Vec<Segment>,
    /// The spread above which a segment counts as not still, input units.
    pub threshold: f64,
    /// Whether `threshold` was derived from the data (not given).
    pub threshold_auto: bool,
    /// Samples left out because their label was empty (e.g. while the
    /// turntable moved).
    pub unlabelled: usize,
}

impl Prepared {
    /// Number of kept segments.
    pub fn kept(&self) -> usize {
        self.segments.iter().filter(|s| s.kept).count()
    }

    /// Number of raw samples in the kept segments.
    pub fn kept_samples(&self) -> usize {
        self.segments.iter().filter(|s| s.kept).map(|s| s.n).sum()
    }
}

/// Mean and spread of the samples `idx` of a table.
fn summarize(table: &Samples, idx: impl Iterator<Item = usize> + Clone) -> ([f64; 3], f64, f64) {
    let mut n = 0usize;
    let mut sum = [0.0; 3];
    let mut sf = 0.0;
    for i in idx.clone() {
        n += 1;
        for a in 0..3 {
            sum[a] += table.m[i][a];
        }
        sf += table.f[i];
    }
    let nf = n.max(1) as f64;
    let mean = sum.map(|s| s / nf);
    // Two passes: the mean first, so that a large offset (counts far from
    // zero) does not cancel the variance away.
    let mut ss = 0.0;
    for i in idx {
        for a in 0..3 {
            let d = table.m[i][a] - mean[a];
            ss += d * d;
        }
    }
    let spread = if n > 1 { (ss / (nf - 1.0)).sqrt() } else { 0.0 };
    (mean, sf / nf, spread)
}

fn quantile(values: &[f64], q: f64) -> f64 {
    let mut v = values.to_vec();
    if v.is_empty() {
        return 0.0;
    }
    let k = ((v.len() - 1) as f64 * q).round() as usize;
    let (_, x, _) = v.select_nth_unstable_by(k, |a, b| a.total_cmp(b));
    *x
}

fn check_threshold(threshold: Option<f64>) -> Result<()> {
    match threshold {
        Some(t) if !(t.is_finite() && t > 0.0) => Err(Error::option(
            "threshold",
            format!("the stillness threshold must be a positive number, got {t}"),
        )),
        _ => Ok(()),
    }
}

/// Factor between the median spread of the label groups and the automatic
/// threshold of [`average_by_label`]: a position whose spread is five times
/// the typical one was moved or disturbed while it was recorded.
pub const LABEL_THRESHOLD_FACTOR: f64 = 5.0;

/// Averages all samples that share a label (the paper's per-position mean).
///
/// `labels[i]` is the label of sample `i`; samples with an empty label (a
/// log that leaves the position blank while the turntable moves) belong to
/// no position and are left out. Groups appear in the order of their first
/// sample. A group whose spread exceeds `threshold` is dropped;
/// without a threshold, it is [`LABEL_THRESHOLD_FACTOR`] times the median
/// spread of the groups of two or more samples.
///
/// ```
/// use fluxcal::csv::prep::average_by_label;
/// use fluxcal::Samples;
///
/// let samples = Samples {
///     lines: vec![2, 3, 4, 5],
///     ..Samples::new(
///         vec![[1.0, 0.0, 0.0], [1.2, 0.0, 0.0], [0.0, 5.0, 0.0], [0.0, 5.0, 0.0]],
///         vec![1.0; 4],
///     )
/// };
/// let labels = ["a", "a", "", "b"].map(String::from);
/// let p = average_by_label(&samples, &labels, Some(1.0))?;
/// // One averaged sample per position; the unlabelled row belongs to none.
/// assert_eq!(p.samples.m, vec![[1.1, 0.0, 0.0], [0.0, 5.0, 0.0]]);
/// assert_eq!(p.samples.lines, vec![2, 5]);
/// assert_eq!(p.unlabelled, 1);
/// # Ok::<(), fluxcal::Error>(())
/// ```
pub fn average_by_label(
    table: &Samples,
    labels: &[String],
    threshold: Option<f64>,
) -> Result<Prepared> {
    check_threshold(threshold)?;
    if labels.len() != table.m.len() {
        return Err(Error::InvalidData(format!(
            "{} labels for {} samples",
            labels.len(),
            table.m.len()
        )));
    }
    let mut order: Vec<&str> = Vec::new();
    let mut groups: HashMap<&str, Vec<usize>> = HashMap::new();
    let mut unlabelled = 0;
    for (i, l) in labels.iter().enumerate() {
        if l.is_empty() {
            unlabelled += 1;
            continue;
        }
        groups
            .entry(l.as_str())
            .or_insert_with(|| {
                order.push(l.as_str());
                Vec::new()
            })
            .push(i);
    }
    let mut segments: Vec<Segment> = order
        .iter()
        .map(|l| {
            let idx = &groups[l];
            let (mean, mean_f, spread) = summarize(table, idx.iter().copied());
            Segment {
                label: Some(l.to_string()),
                first_line: table.lines[idx[0]],
                last_line: table.lines[*idx.last().expect("a group is never empty")],
                n: idx.len(),
                mean,
                mean_f,
                spread,
                kept: true,
                reason: None,
            }
        })
        .collect();
    let spreads: Vec<f64> = segments
        .iter()
        .filter(|s| s.n > 1)
        .map(|s| s.spread)
        .collect();
    let (threshold, auto) = match threshold {
        Some(t) => (t, false),
        None => (LABEL_THRESHOLD_FACTOR * quantile(&spreads, 0.5), true),
    };
    for s in &mut segments {
        if s.n > 1 && s.spread > threshold {
            s.kept = false;
            s.reason = Some(format!(
                "not still: spread {:.4} > threshold {threshold:.4}",
                s.spread
            ));
        }
    }
    let mut p = finish(segments, threshold, auto, table)?;
    p.unlabelled = unlabelled;
    Ok(p)
}

fn finish(segments: Vec<Segment>, threshold: f64, auto: bool, table: &Samples) -> Result<Prepared> {
    let mut out = Samples {
        skipped: table.skipped.clone(),
        skipped_rows: table.skipped_rows,
        ..Samples::default()
    };
    for s in segments.iter().filter(|s| s.kept) {
        out.m.push(s.mean);
        out.f.push(s.mean_f);
        out.lines.push(s.first_line);
    }
    if segments.is_empty() {
        return Err(Error::InvalidData(
            "no sample has a position label: every label is empty".into(),
        ));
    }
    let too_short = |s: &Segment| {
        s.reason
            .as_deref()
            .is_some_and(|r| r.starts_with("too short"))
    };
    if out.m.is_empty() && segments.iter().all(too_short) {
        return Err(Error::InvalidData(format!(
            "no still segment: all {} segments are shorter than the shortest segment kept (the longest has {} samples); give a smaller `min_samples`",
            segments.len(),
            segments.iter().map(|s| s.n).max().unwrap_or(0)
        )));
    }
    if out.m.is_empty() {
        return Err(Error::InvalidData(format!(
            "no still segment: all {} segments were dropped (threshold {threshold:.4}); give a larger stillness threshold or check the log",
            segments.len()
        )));
    }
    Ok(Prepared {
        samples: out,
        segments,
        threshold,
        threshold_auto: auto,
        unlabelled: 0,
    })
}

/// Options of [`detect_stationary`].
#[derive(Debug, Clone, PartialEq)]
pub struct StationaryOptions {
    /// Length of the moving window, samples (20 = one second at 20 Hz).
    pub window: usize,
    /// A sample is still when the spread of the window centred on it is at
    /// most this, input units; `None` derives it from the data.
    pub threshold: Option<f64>,
    /// Shortest still segment kept, samples.
    pub min_samples: usize,
}

impl Default for StationaryOptions {
    fn default() -> Self {
        StationaryOptions {
            window: 20,
            threshold: None,
            min_samples: 40,
        }
    }
}

/// Factor between the lower quartile of the windowed spreads and the
/// automatic threshold of [`detect_stationary`]. In a log that is still most
/// of the time (the paper's strategy: a minute per position, a few seconds of
/// rotation between) the lower quartile is the noise of a still sensor; three
/// times it leaves room for the window-to-window scatter of that noise.
pub const STILL_THRESHOLD_FACTOR: f64 = 3.0;

/// An automatic stillness threshold above this fraction of the readings'
/// spread about their mean means the log has no still segments (a
/// continuous rotation: 500 simulated samples give 82 %; still positions
/// spread by their noise, well under 1 %).
pub const MOVING_FRACTION: f64 = 0.05;

/// Finds the still segments of a raw stream and averages each.
///
/// For every sample the spread of the `window` samples centred on it is
/// computed; runs of consecutive samples whose spread is at most the
/// threshold are the candidate segments (rotation between them raises the
/// spread far above the noise). Because the window is centred, a segment
/// loses about half a window at each end that borders motion, so that no
/// sample taken while moving is averaged in. A candidate is dropped when it is shorter
/// than `min_samples`, or when its spread over its whole length exceeds twice
/// the threshold (a slow drift or creep that no single window shows).
///
/// Without a threshold it is [`STILL_THRESHOLD_FACTOR`] times the lower
/// quartile of the windowed spreads; this assumes the sensor was still for
/// at least a quarter of the log.
///
/// ```
/// use fluxcal::csv::prep::{detect_stationary, StationaryOptions};
/// use fluxcal::Samples;
///
/// // Three still positions of 100 readings (a small ripple), a rotation
/// // of 30 readings between each.
/// let stops = [[1000.0, 0.0, 0.0], [0.0, 1000.0, 0.0], [0.0, 0.0, 1000.0]];
/// let mut m = Vec::new();
/// for (j, p) in stops.iter().enumerate() {
///     m.extend((0..100).map(|i| p.map(|c| c + (i as f64 * 1.7).sin())));
///     if let Some(q) = stops.get(j + 1) {
///         m.extend((1..30).map(|k| {
///             let t = k as f64 / 30.0;
///             [0, 1, 2].map(|a| p[a] * (1.0 - t) + q[a] * t)
///         }));
///     }
/// }
/// let n = m.len();
/// let log = Samples { m, f: vec![1000.0; n], lines: (2..n as u64 + 2).collect(), ..Samples::default() };
/// let still = detect_stationary(&log, &StationaryOptions::default())?;
/// assert_eq!(still.samples.m.len(), 3);
/// assert!((still.samples.m[1][1] - 1000.0).abs() < 0.1);
/// # Ok::<(), fluxcal::Error>(())
/// ```
pub fn detect_stationary(table: &Samples, options: &StationaryOptions) -> Result<Prepared> {
    check_threshold(options.threshold)?;
    let n = table.m.len();
    let w = options.window;
    if w < 3 {
        return Err(Error::option(
            "window",
            format!("the stillness window must be at least 3 samples, got {w}"),
        ));
    }
    if n < w {
        return Err(Error::InvalidData(format!(
            "{n} samples are fewer than one stillness window of {w}"
        )));
    }
    let half = w / 2;
    // Spread of the window [i - half, i - half + w), clamped to the log.
    let windowed: Vec<f64> = (0..n)
        .map(|i| {
            let start = i.saturating_sub(half).min(n - w);
            summarize(table, start..start + w).2
        })
        .collect();
    let (threshold, auto) = match options.threshold {
        Some(t) => (t, false),
        None => {
            let q = quantile(&windowed, 0.25);
            if q <= 0.0 {
                // Quantised, noiseless readings: any change is motion.
                (f64::MIN_POSITIVE, true)
            } else {
                (STILL_THRESHOLD_FACTOR * q, true)
            }
        }
    };
    // The quietest windows of a log that never stops spread by the rotation,
    // not the noise: every window would pass the automatic threshold and the
    // whole log would become one "still" position.
    if auto {
        let overall = summarize(table, 0..n).2;
        if overall > 0.0 && threshold > MOVING_FRACTION * overall {
            return Err(Error::InvalidData(format!(
                "no still segments: the sensor moves throughout the log (the quietest quarter of {w}-sample windows spreads {:.4}, {:.0} % of the readings' spread {overall:.4}; still readings spread by their noise only): a continuous rotation is calibrated from its samples directly, without stationary detection",
                threshold / STILL_THRESHOLD_FACTOR,
                100.0 * threshold / STILL_THRESHOLD_FACTOR / overall
            )));
        }
    }
    let mut segments = Vec::new();
    let mut i = 0;
    while i < n {
        if windowed[i] > threshold {
            i += 1;
            continue;
        }
        let start = i;
        while i < n && windowed[i] <= threshold {
            i += 1;
        }
        let (mean, mean_f, spread) = summarize(table, start..i);
        let len = i - start;
        let reason = if len < options.min_samples {
            Some(format!(
                "too short: {len} samples < {} (`min_samples`)",
                options.min_samples
            ))
        } else if spread > 2.0 * threshold {
            Some(format!(
                "not still: spread {spread:.4} over the segment > {:.4} (twice the threshold)",
                2.0 * threshold
            ))
        } else {
            None
        };
        segments.push(Segment {
            label: None,
            first_line: table.lines[start],
            last_line: table.lines[i - 1],
            n: len,
            mean,
            mean_f,
            spread,
            kept: reason.is_none(),
            reason,
        });
    }
    if segments.is_empty() {
        return Err(Error::InvalidData(format!(
            "no still segment: every window's spread exceeds the threshold {threshold:.4}"
        )));
    }
    finish(segments, threshold, auto, table)
}

/// Reads samples like [`super::read_samples`] plus a label column, as text.
///
/// `options.skip_bad` skips malformed rows (a row with a bad label cannot
/// occur: any text is a label).
///
/// ```
/// use fluxcal::csv::{prep::read_labelled, ReadOptions};
///
/// let path = std::env::temp_dir().join(format!("fluxcal-doc-labelled-{}.csv", std::process::id()));
/// std::fs::write(&path, "position,x,y,z,f\nA,1,2,3,4\n,1,2,3,4\nB,5,6,7,8\n")?;
/// let (samples, labels) = read_labelled(&path, &ReadOptions::default(), "position")?;
/// assert_eq!(labels, ["A", "", "B"]);
/// assert_eq!((samples.m[2], samples.lines[2]), ([5.0, 6.0, 7.0], 4));
/// std::fs::remove_file(&path)?;
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn read_labelled(
    path: &Path,
    options: &ReadOptions,
    label_column: &str,
) -> Result<(Samples, Vec<String>)> {
    let cols = &options.columns;
    // Averaging has no rule for covariates or a reference vector yet.
    if cols.temperature.is_some() || cols.time.is_some() || cols.reference_vector.is_some() {
        return Err(Error::option(
            "columns",
            "averaged positions cannot carry temperature, time or reference-vector columns yet",
        ));
    }
    let mut input = CsvInput::open_skipping(path, options.skip_lines)?;
    let (idx, fidx) = super::sample_columns(&input, options)?;
    let lidx = input.column(label_column)?;
    let names: Vec<&str> = cols
        .vector
        .iter()
        .map(String::as_str)
        .chain(cols.reference.as_deref())
        .collect();
    let mut table = Samples::default();
    let mut labels = Vec::new();
    let mut rec = ::csv::ByteRecord::new();
    let data_err = |line: u64, column: Option<&str>, message: String| Error::Data {
        path: if path.as_os_str() == super::STDIO {
            "<stdin>".into()
        } else {
            path.to_path_buf()
        },
        line,
        column: column.map(String::from),
        message,
        option: None,
    };
    loop {
        match input.next_record(&mut rec) {
            Ok(true) => {}
            Ok(false) => break,
            Err(Error::Data { line, message, .. }) if options.skip_bad => {
                table.skip(SkippedRow {
                    line,
                    reason: message,
                });
                continue;
            }
            Err(e) => return Err(e),
        }
        let line = rec.position().map(|p| p.line()).unwrap_or(0);
        let parsed = (|| -> Result<([f64; 3], f64), (usize, String)> {
            let mut m = [0.0; 3];
            for i in 0..3 {
                m[i] = super::parse_field(&rec[idx[i]]).map_err(|e| (i, e))?;
            }
            let f = match fidx {
                Some(j) => {
                    let f = super::parse_field(&rec[j]).map_err(|e| (3, e))?;
                    if f <= 0.0 {
                        return Err((3, format!("the reference magnitude {f} is not positive")));
                    }
                    f
                }
                None => options.field.unwrap_or(1.0),
            };
            Ok((m, f))
        })();
        match parsed {
            Ok((m, f)) => {
                table.m.push(m);
                table.f.push(f);
                table.lines.push(line);
                labels.push(String::from_utf8_lossy(&rec[lidx]).trim().to_string());
            }
            Err((col, message)) if options.skip_bad => table.skip(SkippedRow {
                line,
                reason: format!("column '{}': {message}", names[col]),
            }),
            Err((col, message)) => return Err(data_err(line, Some(names[col]), message)),
        }
    }
    if table.m.is_empty() {
        return Err(data_err(
            0,
            None,
            if table.skipped_rows == 0 {
                "the file has a header but no data rows".into()
            } else {
                format!("all {} data rows are malformed", table.skipped_rows)
            },
        ));
    }
    Ok((table, labels))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::ChaCha8Rng;
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};

    fn table(m: Vec<[f64; 3]>) -> Samples {
        let n = m.len();
        Samples {
            m,
            f: vec![1.0; n],
            lines: (2..n as u64 + 2).collect(),
            ..Samples::default()
        }
    }

    #[test]
    fn labels_average_and_drop_the_disturbed_group() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let noise = Normal::new(0.0, 1.0).unwrap();
        let mut m = Vec::new();
        let mut labels = Vec::new();
        for g in 0..6 {
            for k in 0..30 {
                let base = [100.0 * g as f64, -50.0, 7.0];
                // Group 4 is moved halfway through.
                let jump = if g == 4 && k >= 15 { 40.0 } else { 0.0 };
                m.push([
                    base[0] + noise.sample(&mut rng) + jump,
                    base[1] + noise.sample(&mut rng),
                    base[2] + noise.sample(&mut rng),
                ]);
                labels.push(format!("p{g}"));
            }
            // Moving to the next position: no label.
            for k in 0..5 {
                m.push([10.0 * k as f64, 0.0, 0.0]);
                labels.push(String::new());
            }
        }
        let p = average_by_label(&table(m), &labels, None).unwrap();
        assert_eq!(p.unlabelled, 30);
        assert_eq!(p.segments.len(), 6);
        assert_eq!(p.kept(), 5);
        let dropped = &p.segments[4];
        assert!(!dropped.kept && dropped.reason.as_ref().unwrap().contains("not still"));
        for s in p.segments.iter().filter(|s| s.kept) {
            // √3 σ for σ = 1, within sampling scatter of 30 samples.
            assert!((1.2..2.4).contains(&s.spread), "{}", s.spread);
            assert_eq!(s.n, 30);
        }
        let g2 = &p.samples.m[2];
        assert!((g2[0] - 200.0).abs() < 1.0 && (g2[1] + 50.0).abs() < 1.0);
        assert_eq!(p.samples.lines[1], 37);
    }

    #[test]
    fn stationary_segments_are_found_between_rotations() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let noise = Normal::new(0.0, 2.0).unwrap();
        let mut m = Vec::new();
        let positions = [[1000.0, 0.0, 0.0], [0.0, 1000.0, 0.0], [0.0, 0.0, 1000.0]];
        for (j, p) in positions.iter().enumerate() {
            for _ in 0..100 {
                m.push(p.map(|c| c + noise.sample(&mut rng)));
            }
            if j + 1 < positions.len() {
                let q = positions[j + 1];
                for k in 1..30 {
                    let t = k as f64 / 30.0;
                    m.push([0, 1, 2].map(|a| p[a] * (1.0 - t) + q[a] * t));
                }
            }
        }
        let p = detect_stationary(&table(m), &StationaryOptions::default()).unwrap();
        assert_eq!(p.kept(), 3, "{:?}", p.segments);
        for (s, pos) in p.segments.iter().zip(positions) {
            // About half a window is lost at each end that borders motion.
            assert!((75..=100).contains(&s.n), "{}", s.n);
            for a in 0..3 {
                assert!((s.mean[a] - pos[a]).abs() < 2.0);
            }
        }
        // Fewer samples than one window cannot be judged.
        let e = detect_stationary(&table(vec![[1.0, 2.0, 3.0]; 5]), &Default::default());
        assert!(e.unwrap_err().to_string().contains("fewer than one"));
    }

    /// A log that never stops has no still segment, rather than one
    /// "still" segment as long as the log.
    #[test]
    fn a_continuous_rotation_has_no_still_segments() {
        let m: Vec<[f64; 3]> = (0..600)
            .map(|k| {
                let (s, c) = (k as f64 * 0.05).sin_cos();
                let (s2, c2) = (k as f64 * 0.013).sin_cos();
                [1000.0 * c * c2, 1000.0 * s * c2, 1000.0 * s2]
            })
            .collect();
        let e = detect_stationary(&table(m.clone()), &StationaryOptions::default()).unwrap_err();
        assert!(e.to_string().contains("moves throughout the log"), "{e}");
        // An explicit threshold is the user's call.
        let opts = StationaryOptions {
            threshold: Some(1e6),
            ..Default::default()
        };
        assert_eq!(
            detect_stationary(&table(m), &opts).unwrap().segments.len(),
            1
        );
    }
}
