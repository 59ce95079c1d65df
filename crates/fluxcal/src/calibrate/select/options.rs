//! What [`crate::calibrate()`] is asked and what it returns: the model
//! choice, the cross-validation policy, the options and the calibration.

use crate::calibrate::coverage::Coverage;
use crate::calibrate::crossval::{CrossValidation, CvOptions, Split, DEFAULT_FOLDS};
use crate::calibrate::extrapolation::Extrapolation;
use crate::calibrate::fit::options::{covariate_inputs, CovariateInput, FitReport};
use crate::calibrate::robust::options::{RobustOptions, RobustSummary};
use crate::calibrate::uncertainty::method::SeMethod;
use crate::calibrate::vector::problem::VectorSummary;
use crate::error::{Error, Result};
use crate::model::covariate::CovariateSpec;
use crate::model::ModelSpec;
use crate::samples::SampleView;
use crate::samples::VectorReference;
use crate::solve::lm::LmOptions;
use serde::{Deserialize, Serialize};

/// The candidates of `--model auto`, in order of increasing parameter count.
pub const CANDIDATES: [&str; 6] = ["offset", "diag", "linear", "poly1", "poly2", "poly3"];

/// Which model to fit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ModelChoice {
    /// This model.
    Fixed(ModelSpec),
    /// Choose among [`CANDIDATES`] by cross-validated RMS.
    Auto,
}

impl std::str::FromStr for ModelChoice {
    type Err = Error;
    /// `auto` or any model name [`ModelSpec`](crate::ModelSpec) parses.
    fn from_str(s: &str) -> Result<Self> {
        if s == "auto" {
            Ok(ModelChoice::Auto)
        } else {
            s.parse().map(ModelChoice::Fixed)
        }
    }
}

/// Up to this many samples [`calibrate`](crate::calibrate()) cross-validates by default: each
/// fold is a full fit, so above it CV costs more than the fit it checks.
pub const DEFAULT_CV_LIMIT: usize = 100_000;

/// Whether and how [`calibrate`](crate::calibrate()) cross-validates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CvPolicy {
    /// [`DEFAULT_FOLDS`] folds where every training fold can determine the
    /// model (more samples than parameters) and there are at most
    /// [`DEFAULT_CV_LIMIT`] samples; always for `auto`, which needs CV.
    Default {
        /// Seed of the shuffled split.
        seed: u64,
        /// How the samples are split into folds.
        split: Split,
    },
    /// Exactly these folds.
    Folds(CvOptions),
    /// No cross-validation.
    Off,
}

impl Default for CvPolicy {
    fn default() -> Self {
        let d = CvOptions::default();
        CvPolicy::Default {
            seed: d.seed,
            split: d.split,
        }
    }
}

impl CvPolicy {
    /// The folds this policy gives `model` on `n` samples (`None`: no CV).
    pub fn resolve(&self, model: ModelChoice, n: usize) -> Option<CvOptions> {
        match *self {
            CvPolicy::Off => None,
            CvPolicy::Folds(cv) => (cv.folds > 0).then_some(cv),
            CvPolicy::Default { seed, split } => {
                let folds = DEFAULT_FOLDS;
                let wanted = match model {
                    ModelChoice::Auto => true,
                    ModelChoice::Fixed(spec) => {
                        n * (folds - 1) / folds > spec.n_params() && n <= DEFAULT_CV_LIMIT
                    }
                };
                wanted.then_some(CvOptions { folds, seed, split })
            }
        }
    }
}

/// Options of [`calibrate`](crate::calibrate()): what to fit and how; the data (readings,
/// reference, file lines, covariate columns, a vector reference) are in the
/// [`Samples`](crate::Samples).
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrateOptions {
    /// The model, or `auto`.
    pub model: ModelChoice,
    /// Levenberg–Marquardt options.
    pub lm: LmOptions,
    /// Warm start of large fits on a subsample ([`FitOptions::warm_start`](crate::FitOptions::warm_start)).
    pub warm_start: bool,
    /// Cross-validation (`auto` requires it).
    pub cv: CvPolicy,
    /// Robust fitting (`None`: plain least squares).
    pub robust: Option<RobustOptions>,
    /// Fit even when the coverage check refuses the data.
    pub force: bool,
    /// Covariates whose drifts are fitted after the static model
    /// ([`crate::fit()`]), each with its column in the
    /// samples ([`Samples::temperature`](crate::Samples::temperature), [`Samples::time`](crate::Samples::time)); empty for a
    /// static fit.
    pub covariates: Vec<CovariateSpec>,
    /// Which standard errors the report carries
    /// ([`crate::calibrate::uncertainty`]): by default the block jackknife
    /// for a time series and the iid formula otherwise.
    pub se: SeMethod,
}

/// [`CalibrateOptions`] with the data of the samples beside them (lines,
/// covariate columns, vector reference), borrowed: what the steps of
/// [`calibrate`](crate::calibrate()) read.
#[derive(Debug, Clone)]
pub(crate) struct Job<'a> {
    pub(crate) model: ModelChoice,
    pub(crate) lm: LmOptions,
    pub(crate) warm_start: bool,
    pub(crate) cv: CvPolicy,
    pub(crate) robust: Option<RobustOptions>,
    pub(crate) force: bool,
    pub(crate) lines: Option<&'a [u64]>,
    pub(crate) covariates: Vec<CovariateInput<'a>>,
    pub(crate) se: SeMethod,
    pub(crate) reference: Option<&'a VectorReference>,
}

impl<'a> Job<'a> {
    pub(crate) fn new(samples: &SampleView<'a>, options: &CalibrateOptions) -> Result<Self> {
        Ok(Job {
            model: options.model,
            lm: options.lm,
            warm_start: options.warm_start,
            cv: options.cv,
            robust: options.robust,
            force: options.force,
            lines: samples.lines(),
            covariates: covariate_inputs(samples, &options.covariates)?,
            se: options.se,
            reference: samples.reference,
        })
    }
}

impl CalibrateOptions {
    /// Plain fit of `model` with the default cross-validation
    /// ([`CvPolicy::Default`], seed 0, split chosen from the data), no
    /// robust weighting.
    pub fn new(model: ModelChoice) -> Self {
        CalibrateOptions {
            model,
            lm: LmOptions::default(),
            warm_start: true,
            cv: CvPolicy::default(),
            robust: None,
            force: false,
            covariates: Vec::new(),
            se: SeMethod::Auto,
        }
    }
}

/// One row of the `auto` comparison table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Candidate {
    /// Model name.
    pub model: String,
    /// Number of parameters.
    pub n_params: usize,
    /// In-sample RMS (eq. 8), reference units; `None` when skipped.
    pub rms: Option<f64>,
    /// CV RMS, reference units.
    pub cv_rms: Option<f64>,
    /// Standard error of the CV RMS.
    pub cv_std_error: Option<f64>,
    /// Why the candidate was skipped, if it was.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub skipped: Option<String>,
}

/// The `auto` comparison and its outcome.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Selection {
    /// All candidates, in order of increasing parameter count.
    pub candidates: Vec<Candidate>,
    /// The chosen model.
    pub chosen: String,
    /// The model with the lowest CV RMS.
    pub best_cv: String,
    /// The rule, in words.
    pub rule: String,
}

/// Everything [`calibrate`](crate::calibrate()) found.
#[derive(Debug, Clone)]
pub struct Calibration {
    /// The final fit.
    pub report: FitReport,
    /// Coverage for the fitted model.
    pub coverage: Coverage,
    /// Cross-validation of the fitted model.
    pub cv: Option<CrossValidation>,
    /// Why there is no cross-validation although it was asked for (too few
    /// samples per fold, or a fold whose fit failed).
    pub cv_note: Option<String>,
    /// Which samples the fit kept (not rejected by a robust fit), which
    /// cross-validation scores; `None` for all (a plain fit).
    pub kept: Option<Vec<bool>>,
    /// Robust fitting summary, when robust fitting was used.
    pub robust: Option<RobustSummary>,
    /// Huber weight of every sample in the final robust fit (0 when
    /// rejected), in single precision; `None` without Huber weights: a
    /// plain fit, where every weight is 1, or rejection alone, where a
    /// sample weighs 1 when `kept` and 0 otherwise ([`Calibration::weight`]
    /// gives any sample's).
    pub weights: Option<Vec<f32>>,
    /// The `auto` comparison.
    pub selection: Option<Selection>,
    /// What the parameter covariance predicts away from the data (`None`
    /// without a covariance).
    pub extrapolation: Option<Extrapolation>,
    /// The alignment and vector RMS figures of a vector-reference fit.
    pub vector: Option<VectorSummary>,
}

impl Calibration {
    /// CV RMS over the kept samples (cross-validation scores only those).
    pub fn cv_rms(&self) -> Option<f64> {
        self.cv.as_ref().map(|c| c.rms())
    }

    /// Weight of sample `i` in the final fit: its Huber weight, else 1
    /// when kept and 0 when rejected (1 for every sample of a plain fit).
    ///
    /// ```
    /// use fluxcal::calibrate::robust::RobustOptions;
    /// use fluxcal::calibrate::select::{calibrate, CalibrateOptions, CvPolicy, ModelChoice};
    /// use fluxcal::sim::simulate::{mag3300_params, rng, synthesize_random};
    /// use fluxcal::ModelSpec;
    /// let mut d = synthesize_random(&mag3300_params(), 400, 49_000.0, 2.0, &mut rng(2));
    /// d.f[7] += 800.0;
    /// let options = CalibrateOptions {
    ///     cv: CvPolicy::Off,
    ///     robust: Some(RobustOptions { huber: false, reject_sigma: Some(5.0), ..Default::default() }),
    ///     ..CalibrateOptions::new(ModelChoice::Fixed(ModelSpec::poly(3)?))
    /// };
    /// let cal = calibrate(&d, &options)?;
    /// assert_eq!(cal.weight(7), 0.0);
    /// assert_eq!(cal.weight(8), 1.0);
    /// assert!(cal.weights.is_none());
    /// # Ok::<(), fluxcal::Error>(())
    /// ```
    pub fn weight(&self, i: usize) -> f64 {
        match (&self.weights, &self.kept) {
            (Some(w), _) => f64::from(w[i]),
            (None, Some(k)) => f64::from(u8::from(k[i])),
            (None, None) => 1.0,
        }
    }
}
