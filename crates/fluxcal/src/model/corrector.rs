//! The calibration at one sample: its static parameters moved by its drifts
//! to the sample's covariate values, then rotated to the reference's frame
//! when the calibration has an alignment.
//!
//! Every place that applies or evaluates a calibration sample by sample
//! (streamed `apply`, `evaluate`, the report, the Python package) asks this
//! one type, so that clamping, extrapolation and the order of drift and
//! rotation are decided once.

use super::alignment::rotate;
use super::covariate::{params_at, Covariate, Outside};
use super::{norm, Applier, Params};

/// A calibration ready to be applied sample by sample.
///
/// ```
/// use fluxcal::model::corrector::Corrector;
/// use fluxcal::model::covariate::Outside;
/// use fluxcal::Params;
///
/// let params = Params::identity();
/// let c = Corrector::new(&params, &[], Outside::Clamp, None);
/// assert_eq!(c.apply(&[], [1.0, 2.0, 3.0]), [1.0, 2.0, 3.0]);
/// ```
#[derive(Debug, Clone)]
pub struct Corrector<'a> {
    params: &'a Params,
    covariates: &'a [Covariate],
    outside: Outside,
    rotation: Option<[[f64; 3]; 3]>,
    /// The static calibration, precomputed (used when there are no drifts).
    fixed: Applier<'a>,
}

impl<'a> Corrector<'a> {
    /// The calibration `params` with the drifts `covariates` (empty for a
    /// static calibration), covariate values outside their fitted range
    /// handled as `outside` says, followed by `rotation` (row-major,
    /// `B_ref = R B`; `None`: the sensor's orthogonalised frame).
    pub fn new(
        params: &'a Params,
        covariates: &'a [Covariate],
        outside: Outside,
        rotation: Option<[[f64; 3]; 3]>,
    ) -> Self {
        Corrector {
            params,
            covariates,
            outside,
            rotation,
            fixed: params.applier().rotated(rotation),
        }
    }

    /// The covariates the calibration drifts with (in the order its
    /// `values` arguments take them).
    pub fn covariates(&self) -> &'a [Covariate] {
        self.covariates
    }

    /// Whether the calibration has drifts.
    pub fn drifts(&self) -> bool {
        !self.covariates.is_empty()
    }

    /// The parameters at covariate values `values` (one per covariate, in
    /// their units; ignored without covariates), and for each covariate
    /// whether its value lay outside the fitted range.
    pub fn params_at(&self, values: &[f64]) -> (Params, Vec<bool>) {
        let mut outside = Vec::with_capacity(self.covariates.len());
        let u: Vec<f64> = self
            .covariates
            .iter()
            .zip(values)
            .map(|(c, &v)| {
                let (u, off) = c.offset_of(v, self.outside);
                outside.push(off);
                u
            })
            .collect();
        (params_at(self.params, self.covariates, &u), outside)
    }

    /// The calibrated vector of reading `m` at covariate values `values`
    /// (paper eq. 7 with the drifted parameters, then the rotation).
    #[inline]
    pub fn apply(&self, values: &[f64], m: [f64; 3]) -> [f64; 3] {
        if self.covariates.is_empty() {
            return self.fixed.apply(m);
        }
        let b = self.params_at(values).0.applier().apply(m);
        match &self.rotation {
            Some(r) => rotate(r, b),
            None => b,
        }
    }

    /// `|B|` of reading `m` at covariate values `values` (a rotation does
    /// not change it).
    #[inline]
    pub fn magnitude(&self, values: &[f64], m: [f64; 3]) -> f64 {
        norm(self.apply(values, m))
    }

    /// The calibrated vector of sample `k` whose covariate values are
    /// `columns[c][k]` (one column per covariate).
    #[inline]
    pub fn apply_at(&self, columns: &[&[f64]], k: usize, m: [f64; 3]) -> [f64; 3] {
        if self.covariates.is_empty() {
            return self.fixed.apply(m);
        }
        // A calibration drifts with a temperature and a time at the most.
        let mut values = [0.0; 4];
        if columns.len() > values.len() {
            let values: Vec<f64> = columns.iter().map(|c| c[k]).collect();
            return self.apply(&values, m);
        }
        for (v, c) in values.iter_mut().zip(columns) {
            *v = c[k];
        }
        self.apply(&values[..columns.len()], m)
    }

    /// `|B|` of sample `k` ([`Corrector::apply_at`]).
    #[inline]
    pub fn magnitude_at(&self, columns: &[&[f64]], k: usize, m: [f64; 3]) -> f64 {
        norm(self.apply_at(columns, k, m))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::covariate::{CovariateKind, DriftGroups};

    fn warm() -> (Params, Vec<Covariate>) {
        let mut p = Params::identity();
        p.offset = [10.0, -5.0, 2.0];
        let cov = Covariate {
            kind: CovariateKind::Temperature,
            column: "T".into(),
            unit: "degC".into(),
            reference: 25.0,
            range: [20.0, 40.0],
            coefficients: DriftGroups {
                offset: Some([vec![2.0], vec![0.0], vec![0.0]]),
                scale: Some([vec![1e-3], vec![0.0], vec![0.0]]),
                angles_deg: None,
            },
            std_errors: None,
        };
        (p, vec![cov])
    }

    #[test]
    fn drifts_move_the_parameters_and_clamp_outside_the_range() {
        let (p, covs) = warm();
        let c = Corrector::new(&p, &covs, Outside::Clamp, None);
        // At 30 degC: offset x 10 + 2*5 = 20, scale x 1 + 5e-3.
        let b = c.apply(&[30.0], [120.0, 0.0, 0.0]);
        assert!((b[0] - 100.0 * 1.005).abs() < 1e-9, "{b:?}");
        // 50 degC is clamped to 40.
        let (at50, out) = c.params_at(&[50.0]);
        let (at40, _) = c.params_at(&[40.0]);
        assert_eq!(at50, at40);
        assert_eq!(out, vec![true]);
        let e = Corrector::new(&p, &covs, Outside::Extrapolate, None);
        assert_ne!(e.params_at(&[50.0]).0, at40);
    }

    #[test]
    fn the_rotation_follows_the_drift_and_keeps_the_magnitude() {
        let (p, covs) = warm();
        let r = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]];
        let plain = Corrector::new(&p, &covs, Outside::Clamp, None);
        let turned = Corrector::new(&p, &covs, Outside::Clamp, Some(r));
        let m = [120.0, 30.0, -4.0];
        let (a, b) = (plain.apply(&[33.0], m), turned.apply(&[33.0], m));
        assert!((b[0] + a[1]).abs() < 1e-12 && (b[1] - a[0]).abs() < 1e-12);
        assert!((plain.magnitude(&[33.0], m) - turned.magnitude(&[33.0], m)).abs() < 1e-9);
        let col = [33.0];
        assert_eq!(turned.apply_at(&[&col[..]], 0, m), b);
    }
}
