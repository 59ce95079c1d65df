//! A fit as a front end asks for it, option by option, and the one place
//! that checks the options together and turns them into
//! [`CalibrateOptions`].
//!
//! The CLI maps its flags and the Python package its keyword arguments
//! onto a [`FitRequest`]; neither decides a default or a refusal of its
//! own. Messages name the options in backticks (`` `folds` ``, or with a
//! value, `` `folds=0` ``), which each front end writes in its words.

use crate::calibrate::crossval::{CvOptions, Split};
use crate::calibrate::robust::RobustOptions;
use crate::calibrate::select::{CalibrateOptions, CvPolicy, ModelChoice};
use crate::calibrate::uncertainty::SeMethod;
use crate::error::{Error, Result};
use crate::model::covariate::CovariateSpec;
use crate::model::{ModelSpec, Structure};
use crate::solve::lm::LmOptions;

/// Where the reference of a fit comes from, as the user gave it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ReferenceRequest {
    /// A constant magnitude (`field`).
    pub field: bool,
    /// A vector reference (`ref_vector`).
    pub vector: bool,
}

impl ReferenceRequest {
    /// Refuses two references at once.
    pub fn check(&self) -> Result<()> {
        if self.field && self.vector {
            return Err(conflict(
                "give the reference once: `ref_vector` is the true field vector of every sample, and its magnitude the scalar reference, so `field` has no place beside it",
            ));
        }
        Ok(())
    }
}

/// Every option of a fit, unset where the user gave none.
///
/// ```
/// use fluxcal::request::FitRequest;
///
/// let request = FitRequest { model: "poly3".parse()?, folds: Some(0), ..FitRequest::default() };
/// let options = request.options()?;
/// assert_eq!(options.model, "poly3".parse()?);
/// let bad = FitRequest { folds: Some(0), seed: Some(3), ..FitRequest::default() };
/// assert!(bad.options().unwrap_err().to_string().contains("`seed` has no effect"));
/// # Ok::<(), fluxcal::Error>(())
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct FitRequest {
    /// The model (parsed from `offset`, `diag`, `linear`, `poly1`..`poly3`,
    /// `polyA,B,C` or `auto`); default `linear`.
    pub model: ModelChoice,
    /// Per-axis scale-factor orders for a `linear` or `diag` model.
    pub orders: Option<[usize; 3]>,
    /// The robust method (`huber`), or none for least squares.
    pub robust: Option<String>,
    /// Remove samples beyond this many robust standard deviations and refit.
    pub reject_sigma: Option<f64>,
    /// Cross-validation folds (0: none); default chosen from the data.
    pub folds: Option<usize>,
    /// Folds of contiguous rows whatever the data.
    pub cv_blocks: bool,
    /// Folds of a seeded shuffle whatever the data.
    pub cv_shuffle: bool,
    /// Seed of the shuffled split; default 0.
    pub seed: Option<u64>,
    /// Fit even where the data cannot determine the model.
    pub force: bool,
    /// Above 40 000 samples, continue the model on a subsample first.
    pub warm_start: bool,
    /// The standard errors' method; default [`SeMethod::Auto`].
    pub se: SeMethod,
    /// The covariates whose drifts are fitted.
    pub covariates: Vec<CovariateSpec>,
    /// Whether the samples are averages (by position, or of still
    /// segments) rather than the recorded rows.
    pub averaged: bool,
    /// Where the reference comes from.
    pub reference: ReferenceRequest,
}

impl Default for FitRequest {
    fn default() -> Self {
        FitRequest {
            model: ModelChoice::Fixed(ModelSpec {
                structure: Structure::Full,
                orders: [0; 3],
            }),
            orders: None,
            robust: None,
            reject_sigma: None,
            folds: None,
            cv_blocks: false,
            cv_shuffle: false,
            seed: None,
            force: false,
            warm_start: true,
            se: SeMethod::Auto,
            covariates: Vec::new(),
            averaged: false,
            reference: ReferenceRequest::default(),
        }
    }
}

/// A refusal of options that contradict each other or have no effect.
fn conflict(message: impl Into<String>) -> Error {
    Error::Options(message.into())
}

impl FitRequest {
    /// The model the request names, with its orders.
    pub fn model(&self) -> Result<ModelChoice> {
        let model = self.model;
        let Some(orders) = self.orders else {
            return Ok(model);
        };
        match model {
            ModelChoice::Auto => Err(conflict("`orders` cannot be combined with `model=auto`")),
            ModelChoice::Fixed(spec) if spec.structure == Structure::Offset => Err(conflict(
                "the 'offset' model has one constant scale factor; use `model=diag` or linear with `orders`",
            )),
            ModelChoice::Fixed(spec) if spec.orders != [0; 3] => Err(conflict(format!(
                "`model={spec}` already sets the scale factors' orders; give `orders` with `model=linear` or diag (e.g. `model=linear` `orders={},{},{}`)",
                orders[0], orders[1], orders[2]
            ))),
            ModelChoice::Fixed(spec) => {
                let spec = ModelSpec {
                    structure: spec.structure,
                    orders,
                };
                spec.validate()?;
                Ok(ModelChoice::Fixed(spec))
            }
        }
    }

    /// Checks the options together: splits that exclude each other, a
    /// seed or split with no cross-validation, a non-positive rejection
    /// threshold, covariates of averaged samples, two references.
    pub fn check(&self) -> Result<()> {
        if self.cv_blocks && self.cv_shuffle {
            return Err(conflict(
                "give `cv_blocks` or `cv_shuffle`, not both: they are two ways to split the samples",
            ));
        }
        let split = if self.cv_blocks {
            Some("cv_blocks")
        } else if self.cv_shuffle {
            Some("cv_shuffle")
        } else {
            None
        };
        if self.folds == Some(0) {
            if let Some(flag) = split {
                return Err(conflict(format!(
                    "`{flag}` has no effect with `folds=0` (no cross-validation)"
                )));
            }
            if self.seed.is_some() {
                return Err(conflict(
                    "`seed` has no effect with `folds=0` (it seeds the cross-validation split)",
                ));
            }
        }
        if self.cv_blocks && self.seed.is_some() {
            return Err(conflict(
                "`seed` has no effect with `cv_blocks` (contiguous blocks are not shuffled)",
            ));
        }
        if let Some(s) = self.reject_sigma {
            if !(s > 0.0 && s.is_finite()) {
                return Err(Error::option(
                    "reject_sigma",
                    format!("must be a positive number, got {s}"),
                ));
            }
        }
        if let Some(r) = self.robust.as_deref().filter(|r| *r != "huber") {
            return Err(Error::option(
                "robust",
                format!("unknown method '{r}': the robust method is 'huber' (or none for plain least squares)"),
            ));
        }
        if !self.covariates.is_empty() && self.averaged {
            return Err(conflict(
                "`covariates` cannot be combined with `average_by` or `detect_stationary` yet",
            ));
        }
        self.reference.check()
    }

    /// The checked options of [`crate::calibrate()`].
    pub fn options(&self) -> Result<CalibrateOptions> {
        self.check()?;
        let model = self.model()?;
        let split = if self.cv_blocks {
            Split::Blocks
        } else if self.cv_shuffle {
            Split::Shuffled
        } else {
            Split::Auto
        };
        let seed = self.seed.unwrap_or(0);
        let cv = match self.folds {
            None => CvPolicy::Default { seed, split },
            Some(0) => CvPolicy::Off,
            Some(folds) => CvPolicy::Folds(CvOptions { folds, seed, split }),
        };
        let huber = self.robust.is_some();
        Ok(CalibrateOptions {
            model,
            lm: LmOptions::default(),
            warm_start: self.warm_start,
            cv,
            robust: (huber || self.reject_sigma.is_some()).then(|| RobustOptions {
                huber,
                reject_sigma: self.reject_sigma,
                ..RobustOptions::default()
            }),
            force: self.force,
            covariates: self.covariates.clone(),
            se: self.se,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn refused(r: FitRequest) -> String {
        r.options().unwrap_err().to_string()
    }

    #[test]
    fn contradictions_and_options_without_effect_are_refused() {
        let base = FitRequest::default;
        let cases = [
            (
                FitRequest {
                    cv_blocks: true,
                    cv_shuffle: true,
                    ..base()
                },
                "not both",
            ),
            (
                FitRequest {
                    folds: Some(0),
                    cv_shuffle: true,
                    ..base()
                },
                "`cv_shuffle` has no effect with `folds=0`",
            ),
            (
                FitRequest {
                    folds: Some(0),
                    seed: Some(1),
                    ..base()
                },
                "`seed` has no effect with `folds=0`",
            ),
            (
                FitRequest {
                    cv_blocks: true,
                    seed: Some(1),
                    ..base()
                },
                "`seed` has no effect with `cv_blocks`",
            ),
            (
                FitRequest {
                    reject_sigma: Some(-1.0),
                    ..base()
                },
                "must be a positive number, got -1",
            ),
            (
                FitRequest {
                    reject_sigma: Some(f64::NAN),
                    ..base()
                },
                "got NaN",
            ),
            (
                FitRequest {
                    robust: Some("tukey".into()),
                    ..base()
                },
                "unknown method 'tukey'",
            ),
            (
                FitRequest {
                    model: "auto".parse().unwrap(),
                    orders: Some([1, 1, 1]),
                    ..base()
                },
                "`orders` cannot be combined",
            ),
            (
                FitRequest {
                    model: "poly3".parse().unwrap(),
                    orders: Some([1, 1, 1]),
                    ..base()
                },
                "already sets",
            ),
            (
                FitRequest {
                    model: "offset".parse().unwrap(),
                    orders: Some([1, 1, 1]),
                    ..base()
                },
                "one constant scale factor",
            ),
            (
                FitRequest {
                    reference: ReferenceRequest {
                        field: true,
                        vector: true,
                    },
                    ..base()
                },
                "give the reference once",
            ),
            (
                FitRequest {
                    covariates: vec![CovariateSpec {
                        kind: crate::model::covariate::CovariateKind::Temperature,
                        order: 1,
                        terms: Default::default(),
                    }],
                    averaged: true,
                    ..base()
                },
                "cannot be combined with `average_by`",
            ),
        ];
        for (request, want) in cases {
            let got = refused(request.clone());
            assert!(got.contains(want), "{request:?}: {got}");
        }
    }

    #[test]
    fn a_request_maps_onto_the_options() {
        let r = FitRequest {
            orders: Some([2, 2, 1]),
            robust: Some("huber".into()),
            folds: Some(4),
            cv_shuffle: true,
            seed: Some(9),
            se: SeMethod::Hac,
            warm_start: false,
            ..FitRequest::default()
        };
        let o = r.options().unwrap();
        assert_eq!(o.model, "poly2,2,1".parse().unwrap());
        assert!(o.robust.as_ref().unwrap().huber);
        assert_eq!(
            o.cv,
            CvPolicy::Folds(CvOptions {
                folds: 4,
                seed: 9,
                split: Split::Shuffled
            })
        );
        assert_eq!(o.se, SeMethod::Hac);
        assert!(!o.warm_start);
        let d = FitRequest::default().options().unwrap();
        assert_eq!(
            d.cv,
            CvPolicy::Default {
                seed: 0,
                split: Split::Auto
            }
        );
        assert_eq!(d.se, SeMethod::Auto);
        assert!(d.robust.is_none());
    }
}
