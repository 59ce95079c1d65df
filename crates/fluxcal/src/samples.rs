//! The samples a calibration is fitted on: one container, whoever made
//! them (a CSV reader, the simulator, the averaging of positions).
//!
//! A sample `k` is a raw reading `m_k` (three components, input units) and
//! the reference magnitude `F_k` of the field it was taken in (reference
//! units), paper eq. 7. Beside them a [`Samples`] may carry the 1-based
//! file line of each sample (to name a flagged sample), the rows a reader
//! skipped, the covariate columns a drift fit uses (temperature, time) and
//! a vector reference (one field vector per sample). Options of the
//! actions that use them ([`crate::calibrate::select::CalibrateOptions`],
//! [`crate::calibrate::fit::FitOptions`]) say what to do with them; they
//! hold no data.

use std::fmt;
use std::sync::Arc;

/// Samples of one sensor: raw readings, reference magnitudes and what was
/// read beside them.
///
/// ```
/// use fluxcal::Samples;
///
/// let s = Samples::new(vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]], vec![49_000.0, 49_001.0]);
/// assert_eq!(s.len(), 2);
/// assert_eq!(s.lines(), None); // not read from a file
/// ```
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Samples {
    /// Raw readings `m_k`, input units.
    pub m: Vec<[f64; 3]>,
    /// Reference magnitudes `F_k`, reference units.
    pub f: Vec<f64>,
    /// 1-based line number of each sample in the file it was read from;
    /// empty when the samples did not come from a file.
    pub lines: Vec<u64>,
    /// The first [`SKIPPED_KEPT`] rows a reader
    /// skipped as malformed (when asked to skip them): memory stays
    /// constant however many rows are malformed;
    /// [`Samples::skipped_rows`] counts them all.
    pub skipped: Vec<SkippedRow>,
    /// How many rows a reader skipped as malformed, in all.
    pub skipped_rows: u64,
    /// The sensor's temperature at each sample, when a drift fit needs it.
    pub temperature: Option<Column>,
    /// The time of each sample, when a drift fit needs it.
    pub time: Option<Column>,
    /// A vector reference: the field vector of each sample in the
    /// reference's frame; the calibration then also fits the rotation to
    /// that frame ([`crate::calibrate::vector`]).
    pub reference: Option<VectorReference>,
}

impl Samples {
    /// Readings and reference magnitudes, nothing else.
    pub fn new(m: Vec<[f64; 3]>, f: Vec<f64>) -> Self {
        Samples {
            m,
            f,
            ..Samples::default()
        }
    }

    /// Number of samples (readings).
    pub fn len(&self) -> usize {
        self.m.len()
    }

    /// Whether there are no samples.
    pub fn is_empty(&self) -> bool {
        self.m.is_empty()
    }

    /// The file lines of the samples, `None` when unknown.
    pub fn lines(&self) -> Option<&[u64]> {
        (!self.lines.is_empty()).then_some(&self.lines[..])
    }

    /// The line of sample `k`, `None` when unknown.
    pub fn line(&self, k: usize) -> Option<u64> {
        self.lines.get(k).copied()
    }

    /// Counts a row skipped as malformed, keeping it if it is among the
    /// first [`SKIPPED_KEPT`].
    pub fn skip(&mut self, row: SkippedRow) {
        self.skipped_rows += 1;
        if self.skipped.len() < SKIPPED_KEPT {
            self.skipped.push(row);
        }
    }
}

/// How many skipped rows a [`Samples`] or an apply summary keeps (the
/// rest are counted).
pub const SKIPPED_KEPT: usize = 10;

/// Samples borrowed: the readings and reference of a [`Samples`] or of
/// slices held elsewhere (e.g. arrays of another language, read in place),
/// with what was read beside them. What [`crate::calibrate()`] and
/// [`crate::fit()`] read; `&Samples` converts to it.
///
/// ```
/// use fluxcal::samples::SampleView;
///
/// let m = [[1.0, 2.0, 3.0]];
/// let f = [49_000.0];
/// let view = SampleView::new(&m, &f);
/// assert_eq!(view.len(), 1);
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SampleView<'a> {
    /// Raw readings `m_k`, input units.
    pub m: &'a [[f64; 3]],
    /// Reference magnitudes `F_k`, reference units.
    pub f: &'a [f64],
    /// 1-based file line of each sample; empty when unknown.
    pub lines: &'a [u64],
    /// The temperature column ([`Samples::temperature`]).
    pub temperature: Option<&'a Column>,
    /// The time column ([`Samples::time`]).
    pub time: Option<&'a Column>,
    /// The vector reference ([`Samples::reference`]).
    pub reference: Option<&'a VectorReference>,
}

impl<'a> SampleView<'a> {
    /// Readings and reference magnitudes, nothing else.
    pub fn new(m: &'a [[f64; 3]], f: &'a [f64]) -> Self {
        SampleView {
            m,
            f,
            ..SampleView::default()
        }
    }

    /// Number of samples (readings).
    pub fn len(&self) -> usize {
        self.m.len()
    }

    /// Whether there are no samples.
    pub fn is_empty(&self) -> bool {
        self.m.is_empty()
    }

    /// The file lines of the samples, `None` when unknown.
    pub fn lines(&self) -> Option<&'a [u64]> {
        (!self.lines.is_empty()).then_some(self.lines)
    }
}

impl<'a> From<&'a Samples> for SampleView<'a> {
    fn from(s: &'a Samples) -> Self {
        SampleView {
            m: &s.m,
            f: &s.f,
            lines: &s.lines,
            temperature: s.temperature.as_ref(),
            time: s.time.as_ref(),
            reference: s.reference.as_ref(),
        }
    }
}

impl<'a> From<&&'a Samples> for SampleView<'a> {
    fn from(s: &&'a Samples) -> Self {
        SampleView::from(*s)
    }
}

/// One named column of numbers read beside the samples (a covariate).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Column {
    /// The column's name (stored in the calibration file).
    pub name: String,
    /// Its unit as stated (stored in the calibration file).
    pub unit: String,
    /// One value per sample.
    pub values: Vec<f64>,
}

/// The vector reference of a fit: one field vector per sample, in the
/// reference's frame (same unit as the scalar reference), and the names of
/// its three columns (stored in the calibration file as the frame).
#[derive(Debug, Clone, PartialEq)]
pub struct VectorReference {
    /// `B_ref,k`, reference units.
    pub values: Vec<[f64; 3]>,
    /// The columns it was read from, e.g. `["bx", "by", "bz"]`.
    pub columns: [String; 3],
}

/// A malformed row that was skipped.
#[derive(Debug, Clone, PartialEq)]
pub struct SkippedRow {
    /// 1-based line number.
    pub line: u64,
    /// What was wrong.
    pub reason: String,
}

/// A progress observer: called with where a long action is (bytes read,
/// a fit's iteration). It only observes; the result is the same without
/// it. Cloning shares the callback; two observers are equal when they
/// share it.
///
/// ```
/// use fluxcal::Observer;
/// use std::sync::atomic::{AtomicU64, Ordering};
/// use std::sync::Arc;
///
/// let seen = Arc::new(AtomicU64::new(0));
/// let s = seen.clone();
/// let bytes = Observer::new(move |b: &u64| s.store(*b, Ordering::Relaxed));
/// bytes.notify(&42);
/// assert_eq!(seen.load(Ordering::Relaxed), 42);
/// ```
pub struct Observer<T: ?Sized>(Arc<dyn Fn(&T) + Send + Sync>);

impl<T: ?Sized> Observer<T> {
    /// An observer calling `f`.
    pub fn new(f: impl Fn(&T) + Send + Sync + 'static) -> Self {
        Observer(Arc::new(f))
    }

    /// Tells the observer.
    pub fn notify(&self, value: &T) {
        (self.0)(value)
    }
}

impl<T: ?Sized> Clone for Observer<T> {
    fn clone(&self) -> Self {
        Observer(self.0.clone())
    }
}

impl<T: ?Sized> fmt::Debug for Observer<T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("Observer(..)")
    }
}

impl<T: ?Sized> PartialEq for Observer<T> {
    fn eq(&self, other: &Self) -> bool {
        Arc::ptr_eq(&self.0, &other.0)
    }
}

/// Calls `observer` if there is one.
pub(crate) fn notify<T: ?Sized>(observer: &Option<Observer<T>>, value: &T) {
    if let Some(o) = observer {
        o.notify(value);
    }
}
