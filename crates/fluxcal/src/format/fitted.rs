//! The calibration file a fit writes: its angles reduced to the range the
//! file holds, and checked as the loader checks it, so that what a fit
//! writes, the loader reads.

use super::file::CalibrationFile;
use super::layout::InputLayout;
use crate::calibrate::select::Calibration;
use crate::error::{Error, Result};
use crate::model::rounded;
use std::path::Path;

/// Reduces the angles of a fit's file to their exact equivalents
/// ([`crate::model::Params`]' `reduce_angles`): a mirrored gamma drifts the
/// other way, so its drift coefficients and its correlations with every
/// other parameter change sign (the standard errors do not change).
pub(super) fn reduce_angles(file: &mut CalibrationFile) {
    if !file.params.reduce_angles() {
        return;
    }
    for c in file.covariates.iter_mut().flatten() {
        if let Some(a) = c.coefficients.angles_deg.as_mut() {
            a[2].iter_mut().for_each(|v| *v = -*v);
        }
    }
    if let Some(u) = file.uncertainty.as_mut() {
        let flip: Vec<bool> = u
            .names
            .iter()
            .map(|n| n == "gamma" || n.starts_with("dgamma/"))
            .collect();
        for (i, row) in u.correlation.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                if flip.get(i) != flip.get(j) {
                    *v = -*v;
                }
            }
        }
    }
}

impl CalibrationFile {
    /// The calibration file a fit writes: [`CalibrationFile::from_calibration`]
    /// with the reference unit and the input layout recorded, refused
    /// unless it passes the loader's own checks
    /// ([`CalibrationFile::validate`]), run on the very text it would write
    /// (so that it reads back equal). A front end writes this file (and
    /// prints its parameters), so that no file a fit writes is refused
    /// when it is read back.
    ///
    /// Errors: a fit whose parameters have no equivalent a file can hold
    /// (an angle beyond 90 degrees after the reduction modulo 360, a
    /// singular calibration matrix, a drift
    /// that breaks the calibration inside the fitted range) is degenerate,
    /// [`Error::PoorCoverage`] naming the parameter; any other refusal
    /// (e.g. a covariate range that is not finite) is
    /// [`Error::InvalidData`] with the loader's message.
    ///
    /// ```
    /// use fluxcal::sim::simulate::{mag3300_params, rng, synthesize_random};
    /// use fluxcal::{calibrate, CalibrateOptions, CalibrationFile, ModelChoice, ModelSpec};
    ///
    /// let data = synthesize_random(&mag3300_params(), 500, 49_000.0, 1.0, &mut rng(2));
    /// let cal = calibrate(&data, &CalibrateOptions::new(ModelChoice::Fixed(ModelSpec::LINEAR)))?;
    /// let file = CalibrationFile::from_fit(&cal, "nT", Some("run.csv"), "nT", None)?;
    /// let back = CalibrationFile::from_json(&file.to_json(), "cal.json".as_ref())?;
    /// assert_eq!(back, file);
    /// # Ok::<(), fluxcal::Error>(())
    /// ```
    pub fn from_fit(
        cal: &Calibration,
        units: &str,
        input: Option<&str>,
        reference_units: &str,
        layout: Option<InputLayout>,
    ) -> Result<CalibrationFile> {
        let mut file = CalibrationFile::from_calibration(cal, units, input);
        file.set_reference_units(reference_units);
        file.layout = layout;
        // The loader itself on the text the file would hold: a value that
        // JSON cannot hold (a NaN is written as null) fails here too.
        let reads_back = |file: &CalibrationFile| match CalibrationFile::from_json(
            &file.to_json(),
            Path::new("fit"),
        ) {
            Ok(back) if back == *file => Ok(()),
            Ok(_) => Err("it does not read back as written".to_string()),
            Err(Error::CalibrationFile { message, .. }) => Err(message),
            Err(e) => Err(e.to_string()),
        };
        let mut message = match reads_back(&file) {
            Ok(()) => return Ok(file),
            Err(m) => m,
        };
        // Standard errors that overflow (readings of 1e40 nT) say nothing:
        // the calibration is kept without them rather than not written.
        // The same for the predicted errors of its extrapolation.
        let mut without = file.clone();
        without.uncertainty = None;
        if let Some(fit) = without.fit.as_mut() {
            fit.extrapolation = None;
        }
        if without != file {
            match reads_back(&without) {
                Ok(()) => return Ok(without),
                Err(m) => message = m,
            }
        }
        let fitted = &cal.report.params;
        let p = &file.params;
        let angles = [
            ("alpha", fitted.alpha_deg, p.alpha_deg),
            ("beta", fitted.beta_deg, p.beta_deg),
            ("gamma", fitted.gamma_deg, p.gamma_deg),
        ];
        let finding = if let Some((name, was, is)) = angles
            .iter()
            .find(|(_, _, is)| is.is_nan() || is.abs() >= 90.0)
        {
            let reduced = if was == is {
                String::new()
            } else {
                format!(" ({} modulo 360)", rounded(*is, 6))
            };
            format!(
                "the fit is degenerate: {name} came out as {} degrees{reduced}, and no equivalent angle lies between -90 and 90 degrees with positive scale factors (the data do not determine the angles: the readings' directions lie nearly on a plane or a line); record more orientations or fit a model with fewer parameters",
                rounded(*was, 9)
            )
        } else if message.starts_with("params.")
            || message.starts_with("the calibration matrix")
            || message.contains(".coefficients.")
        {
            format!("the fit is degenerate: {message}; record more orientations or fit a model with fewer parameters")
        } else {
            return Err(Error::InvalidData(format!(
                "the fitted calibration does not make a valid calibration file, so none is written: {message}"
            )));
        };
        Err(Error::PoorCoverage {
            model: Some(file.model.clone()),
            findings: vec![finding],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calibrate::select::{calibrate, CalibrateOptions, CvPolicy, ModelChoice};
    use crate::model::covariate::{CovariateKind, CovariateSpec, DriftTerms};
    use crate::model::Params;
    use crate::samples::{Column, Samples};
    use crate::sim::simulate::{mag3300_params, random_direction, rng, synthesize};
    use proptest::prelude::*;

    /// `n` readings of a 49 000 nT field whose directions scatter by
    /// `spread` about one axis (0.01: nearly one line; 10: the sphere),
    /// with a temperature ramp over 17 to 48 K.
    fn data(seed: u64, n: usize, spread: f64) -> Samples {
        let mut r = rng(seed);
        let axis = random_direction(&mut r);
        let b: Vec<[f64; 3]> = (0..n)
            .map(|_| {
                let d = random_direction(&mut r);
                let v = [0, 1, 2].map(|i| axis[i] + spread * d[i]);
                let s = 49_000.0 / crate::model::norm(v);
                v.map(|x| x * s)
            })
            .collect();
        let t = (0..n)
            .map(|k| 17.0 + 31.0 * k as f64 / (n - 1) as f64)
            .collect();
        Samples {
            temperature: Some(Column {
                name: "T".into(),
                unit: "K".into(),
                values: t,
            }),
            ..synthesize(&mag3300_params(), &b, 5.0, &mut r)
        }
    }

    /// What a forced fit writes, the loader reads: for random small data
    /// (directions from nearly one line to the whole sphere), a random
    /// model and drift, the file [`CalibrationFile::from_fit`] makes loads
    /// back equal, or the fit or the file is refused with a reason.
    #[test]
    fn every_file_a_forced_fit_writes_loads() {
        let models = ["offset", "diag", "linear", "poly2", "poly3"];
        let terms = ["offset", "scale", "offset,scale", "offset,scale,angles"];
        let written = std::cell::Cell::new(0);
        proptest!(ProptestConfig::with_cases(48), |(
            seed in 0u64..1_000_000,
            n in 20usize..120,
            spread in prop::sample::select(vec![0.005, 0.05, 0.3, 10.0]),
            model in prop::sample::select(models.to_vec()),
            drift in prop::option::of((1usize..=2, prop::sample::select(terms.to_vec()))),
        )| {
            let spec: crate::model::ModelSpec = model.parse().unwrap();
            let covariates = match drift {
                Some((_, t)) if t.contains("angles") && !matches!(model, "linear" | "poly2" | "poly3") => vec![],
                Some((order, t)) => vec![CovariateSpec {
                    kind: CovariateKind::Temperature,
                    order,
                    terms: t.parse::<DriftTerms>().unwrap(),
                }],
                None => vec![],
            };
            let options = CalibrateOptions {
                cv: CvPolicy::Off,
                force: true,
                covariates,
                ..CalibrateOptions::new(ModelChoice::Fixed(spec))
            };
            let Ok(cal) = calibrate(&data(seed, n, spread), &options) else {
                return Ok(());
            };
            match CalibrationFile::from_fit(&cal, "nT", Some("run.csv"), "nT", None) {
                Ok(file) => {
                    let back = CalibrationFile::from_json(&file.to_json(), Path::new("cal.json"));
                    prop_assert!(back.is_ok(), "{model} {drift:?}: {}", back.unwrap_err());
                    prop_assert_eq!(back.unwrap(), file);
                    written.set(written.get() + 1);
                }
                Err(e) => {
                    let text = e.to_string();
                    prop_assert!(
                        matches!(e, Error::PoorCoverage { .. } | Error::InvalidData(_)),
                        "{text}"
                    );
                    prop_assert!(text.contains("degenerate") || text.contains("valid calibration file"), "{text}");
                }
            }
        });
        assert!(written.get() > 0, "no fit wrote a file");
    }

    /// The reduction modulo 360 and the mirror of gamma leave the angle
    /// matrix as it is and bring the angles into the file's range.
    #[test]
    fn reduced_angles_are_the_same_calibration() {
        for (a, b, g) in [
            (0.5, -65_790_726.647976, 0.3),
            (370.25, 10.0, 135.0),
            (-0.7, 170.0, -100.0),
            (1.0, -2.0, 3.0),
        ] {
            let p = Params {
                alpha_deg: a,
                beta_deg: b,
                gamma_deg: g,
                ..mag3300_params()
            };
            let mut q = p.clone();
            let mirrored = q.reduce_angles();
            assert_eq!(mirrored, g.abs() > 90.0);
            assert!(
                q.gamma_deg.abs() <= 90.0 && q.alpha_deg.abs() <= 180.0,
                "{q:?}"
            );
            assert!(q.beta_deg.abs() <= 180.0, "{q:?}");
            let m = [30_000.0, -20_000.0, 35_000.0];
            let (x, y) = (p.apply(m), q.apply(m));
            for i in 0..3 {
                assert!(
                    (x[i] - y[i]).abs() < 1e-9 * 49_000.0,
                    "{a} {b} {g}: {x:?} {y:?}"
                );
            }
            if (a, b, g) == (1.0, -2.0, 3.0) {
                assert_eq!(q, p, "angles in range stay bit for bit");
            }
        }
    }

    /// A forced drift fit on a temperature column with a NaN makes no
    /// file: the fit or the file is refused, naming the covariate.
    #[test]
    fn a_nan_temperature_makes_no_file() {
        let mut s = data(3, 300, 10.0);
        s.temperature.as_mut().unwrap().values[7] = f64::NAN;
        let options = CalibrateOptions {
            cv: CvPolicy::Off,
            force: true,
            covariates: vec![CovariateSpec {
                kind: CovariateKind::Temperature,
                order: 1,
                terms: DriftTerms::default(),
            }],
            ..CalibrateOptions::new(ModelChoice::Fixed(crate::model::ModelSpec::LINEAR))
        };
        let Ok(cal) = calibrate(&s, &options) else {
            return;
        };
        let e = CalibrationFile::from_fit(&cal, "nT", None, "nT", None)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("covariates[0]") || e.contains("valid calibration file"),
            "{e}"
        );
    }
}
