//! What a calibration file must be beyond its syntax: parameters the
//! model's structure holds, an invertible calibration matrix, uncertainty
//! in the parameters' layout, and drift and alignment that stay a
//! calibration over the fitted range.

use super::file::{CalibrationFile, Uncertainty, VERSION, VERSION_COVARIATES};
use crate::model::{ModelSpec, Params, Structure};

impl CalibrationFile {
    /// Checks everything the loader checks after the syntax: the model
    /// name, finite parameters the model's structure holds, an invertible
    /// calibration matrix, the version the
    /// covariates need, drift and alignment that stay a calibration over
    /// the fitted range ([`crate::model::covariate`]), the layout, the
    /// unit and the uncertainty's layout. Messages name the file's field.
    /// [`CalibrationFile::from_json`] runs it on every file it reads and
    /// [`CalibrationFile::from_fit`] on every file a fit makes, so what a
    /// fit writes, the loader reads.
    pub fn validate(&self) -> std::result::Result<(), String> {
        let spec = self.spec().map_err(|e| e.to_string())?;
        self.params.validate()?;
        match (&self.covariates, self.version) {
            (Some(_), VERSION) => {
                return Err(format!(
                    "it has a \"covariates\" block, which needs version {VERSION_COVARIATES}"
                ))
            }
            (None, VERSION_COVARIATES) => {
                return Err(format!(
                    "version {VERSION_COVARIATES} needs a \"covariates\" block"
                ))
            }
            _ => {}
        }
        for (i, c) in self.covariates.iter().flatten().enumerate() {
            c.coefficients
                .validate()
                .map_err(|e| format!("covariates[{i}] ('{}'): {e}", c.column))?;
            // The drift groups the model's structure can hold (as the fit
            // refuses them): no angle drift without angles, one common
            // scale drift for the offset structure.
            if spec.structure != Structure::Full && c.coefficients.angles_deg.is_some() {
                return Err(format!(
                    "covariates[{i}] ('{}'): model '{}' has no angles, but the file drifts them",
                    c.column, self.model
                ));
            }
            if let (Structure::Offset, Some(s)) = (spec.structure, &c.coefficients.scale) {
                if s[0] != s[1] || s[1] != s[2] {
                    return Err(format!(
                        "covariates[{i}] ('{}'): the offset model has one common scale factor, but its scale drifts differ between axes",
                        c.column
                    ));
                }
            }
            if !c.reference.is_finite() {
                return Err(format!(
                    "covariates[{i}].reference is {}: a reference is a finite number",
                    c.reference
                ));
            }
            if let Some(se) = &c.std_errors {
                se.validate()
                    .map_err(|e| format!("covariates[{i}].std_errors: {e}"))?;
                let all = [&se.offset, &se.scale, &se.angles_deg];
                if all
                    .iter()
                    .copied()
                    .flatten()
                    .flatten()
                    .flatten()
                    .any(|v| *v < 0.0)
                {
                    return Err(format!(
                        "covariates[{i}].std_errors has a negative entry: a standard error is not negative"
                    ));
                }
            }
        }
        let orders = self.params.orders();
        if spec.structure != Structure::Offset && orders != spec.orders {
            return Err(format!(
                "model '{}' has scale-factor orders {:?} but params.k has orders {:?}",
                self.model, spec.orders, orders
            ));
        }
        if let Some(a) = &self.alignment {
            a.validate()?;
        }
        if let Some(l) = &self.layout {
            let covariates: Vec<&str> = self
                .covariates
                .iter()
                .flatten()
                .map(|c| c.column.as_str())
                .collect();
            l.validate(&covariates)?;
        }
        check_units(&self.units)?;
        check_structure(&self.params, spec, &self.model)?;
        if let Some(covariates) = &self.covariates {
            crate::model::covariate::check_drift(&self.params, covariates)?;
        }
        if let Some(u) = &self.uncertainty {
            let drift: usize = self
                .covariates
                .iter()
                .flatten()
                .map(|c| drift_terms(&c.coefficients, spec.structure))
                .sum();
            check_uncertainty(u, &self.params, spec.n_params() + drift)?;
        }
        Ok(())
    }
}

/// The unit names a calibration file may carry: the spellings `--units`
/// (`reference::Unit`) accepts; fluxcal writes nT, uT, mG, G or counts.
/// Only these, since the value is printed into generated code and the
/// HTML report, and a calibration in an unknown unit cannot be checked.
pub const KNOWN_UNITS: &[&str] = &[
    "nT",
    "nt",
    "nanotesla",
    "uT",
    "ut",
    "µT",
    "μT",
    "microtesla",
    "mG",
    "mg",
    "milligauss",
    "G",
    "g",
    "Gs",
    "gauss",
    "counts",
    "count",
    "LSB",
    "lsb",
    "raw",
];

/// Checks a calibration file's `units`: one of [`KNOWN_UNITS`]. Quotes,
/// comment markers, markup, line breaks and unknown names are refused.
pub(crate) fn check_units(units: &str) -> std::result::Result<(), String> {
    if KNOWN_UNITS.contains(&units) {
        return Ok(());
    }
    Err(format!(
        "units '{}' is not a known unit: use one of nT, uT, mG, G, counts",
        units
            .chars()
            .take(32)
            .flat_map(char::escape_default)
            .collect::<String>()
    ))
}

/// The largest condition number of the calibration matrix `T diag(k0)`
/// accepted: beyond it the calibration maps distinct fields to nearly the
/// same output (a scale factor of 0, an angle near 90°), which no fit
/// produces.
const MAX_CONDITION: f64 = 1e8;

/// Checks parameters against the model's structure (no angles for `diag`
/// and `offset`, one common scale factor for `offset`), the angles against
/// their range (non-orthogonality angles are small; beyond ±90° they
/// alias), and the calibration matrix against invertibility.
fn check_structure(p: &Params, spec: ModelSpec, model: &str) -> std::result::Result<(), String> {
    let angles = [
        ("alpha_deg", p.alpha_deg),
        ("beta_deg", p.beta_deg),
        ("gamma_deg", p.gamma_deg),
    ];
    if spec.structure != Structure::Full {
        if let Some((n, v)) = angles.iter().find(|(_, v)| *v != 0.0) {
            return Err(format!(
                "model '{model}' has orthogonal axes, but params.{n} is {v}, not 0"
            ));
        }
    }
    if spec.structure == Structure::Offset && (p.k[0] != p.k[1] || p.k[0] != p.k[2]) {
        return Err(format!(
            "model '{model}' has one common scale factor, but params.k differs between the axes"
        ));
    }
    if let Some((n, v)) = angles.iter().find(|(_, v)| v.abs() >= 90.0) {
        return Err(format!(
            "params.{n} is {} degrees: a non-orthogonality angle lies between -90 and 90 degrees",
            crate::model::rounded(*v, 6)
        ));
    }
    let t = crate::model::angle_matrix(
        p.alpha_deg.to_radians(),
        p.beta_deg.to_radians(),
        p.gamma_deg.to_radians(),
    );
    let m = nalgebra::Matrix3::from_fn(|i, j| t[i][j] * p.k[j][0]);
    let sv = m.singular_values();
    let (max, min) = (sv.max(), sv.min());
    let cond = max / min;
    if !(cond.is_finite() && cond <= MAX_CONDITION) {
        return Err(format!(
            "the calibration matrix T diag(k0) is singular or nearly so (condition number {cond:.3e}, limit {MAX_CONDITION:.0e}): a scale factor params.k[i][0] is 0 or an angle is near 90 degrees"
        ));
    }
    Ok(())
}

/// Number of fitted drift terms of one covariate: its order times three
/// offsets, the scale factors (one common factor for the offset structure)
/// and three angles, for the groups it drifts.
fn drift_terms(g: &crate::model::covariate::DriftGroups, structure: Structure) -> usize {
    let scales = if structure == Structure::Offset { 1 } else { 3 };
    g.order()
        * (3 * usize::from(g.offset.is_some())
            + scales * usize::from(g.scale.is_some())
            + 3 * usize::from(g.angles_deg.is_some()))
}

/// Checks that an `uncertainty` section has the parameters' layout: one
/// name per parameter of the model, a square correlation matrix of that
/// size with finite entries, and standard errors shaped like `params`.
fn check_uncertainty(u: &Uncertainty, p: &Params, n: usize) -> std::result::Result<(), String> {
    if u.names.len() != n {
        return Err(format!(
            "uncertainty.names has {} names, but the model has {n} parameters",
            u.names.len()
        ));
    }
    if u.correlation.len() != n {
        return Err(format!(
            "uncertainty.correlation has {} rows, but uncertainty.names has {n} names",
            u.correlation.len()
        ));
    }
    if let Some((i, r)) = u.correlation.iter().enumerate().find(|(_, r)| r.len() != n) {
        return Err(format!(
            "uncertainty.correlation row {} has {} entries, expected {n}",
            i + 1,
            r.len()
        ));
    }
    for i in 0..3 {
        if u.k[i].len() != p.k[i].len() {
            return Err(format!(
                "uncertainty.k[{i}] has {} entries, but params.k[{i}] has {}",
                u.k[i].len(),
                p.k[i].len()
            ));
        }
    }
    if let Some(d) = &u.dependence {
        use crate::calibrate::uncertainty::SeMethod;
        if matches!(d.method, SeMethod::Auto | SeMethod::Iid) {
            return Err(format!(
                "uncertainty.dependence.method is '{}', expected hac or jackknife (iid figures have no dependence block)",
                d.method
            ));
        }
        if d.iid_std_errors.len() != n {
            return Err(format!(
                "uncertainty.dependence.iid_std_errors has {} entries, but uncertainty.names has {n} names",
                d.iid_std_errors.len()
            ));
        }
        let figures = [d.residual_correlation, d.effective_samples];
        if d.iid_std_errors
            .iter()
            .chain(&figures)
            .any(|v| !v.is_finite())
        {
            return Err("an uncertainty.dependence entry is not a finite number".into());
        }
    }
    let angles = [u.alpha_deg, u.beta_deg, u.gamma_deg];
    let all = u
        .correlation
        .iter()
        .flatten()
        .chain(u.k.iter().flatten())
        .chain(&u.offset)
        .chain(angles.iter().flatten());
    if all.into_iter().any(|v| !v.is_finite()) {
        return Err("an uncertainty entry is not a finite number".into());
    }
    let se =
        u.k.iter()
            .flatten()
            .chain(&u.offset)
            .chain(angles.iter().flatten());
    if se.into_iter().any(|v| *v < 0.0) {
        return Err(
            "uncertainty has a negative standard error (in k, alpha_deg, beta_deg, gamma_deg or offset): a standard error is not negative".into(),
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use crate::format::CalibrationFile;
    use serde_json::{json, Value};
    use std::path::Path;

    /// A valid linear calibration with a first-order temperature drift of
    /// the offsets, scale factors and angles, fitted over 17 to 48 K about
    /// 30 K, and a vector-reference alignment.
    fn valid() -> Value {
        json!({
            "format": "fluxcal-calibration",
            "version": 2,
            "model": "linear",
            "units": "nT",
            "params": {
                "k": [[1.02], [0.98], [1.01]],
                "alpha_deg": 0.5, "beta_deg": -0.3, "gamma_deg": 0.2,
                "offset": [100.0, -50.0, 20.0]
            },
            "covariates": [{
                "kind": "temperature",
                "column": "T",
                "unit": "K",
                "reference": 30.0,
                "range": [17.0, 48.0],
                "coefficients": {
                    "offset": [[2.0], [-1.0], [0.5]],
                    "scale": [[1e-4], [-5e-5], [2e-5]],
                    "angles_deg": [[1e-3], [-1e-3], [2e-3]]
                },
                "std_errors": {
                    "offset": [[0.1], [0.1], [0.1]]
                }
            }],
            "alignment": {
                "angles_deg": [1.0, -2.0, 3.0],
                "std_errors_deg": [0.01, 0.02, 0.03],
                "iid_std_errors_deg": [0.01, 0.01, 0.01],
                "frame": ["bx", "by", "bz"]
            }
        })
    }

    fn load(v: &Value) -> Result<CalibrationFile, String> {
        CalibrationFile::from_json(&v.to_string(), Path::new("cal.json")).map_err(|e| e.to_string())
    }

    /// Each row mutates one field of a valid file into one that does not
    /// calibrate (today's main read every one of them): the loader refuses
    /// it with a message that names the field and quotes rounded values.
    #[test]
    fn drift_and_alignment_are_checked_for_what_they_do() {
        assert_eq!(load(&valid()).map(|_| ()), Ok(()));
        let rows: &[(&str, Value, &str)] = &[
            // 1 + s u is 0 at reference + 1 K and -17 at the range's top.
            (
                "/covariates/0/coefficients/scale/0",
                json!([-1.0]),
                "covariates[0].coefficients.scale[0] makes the x scale factor",
            ),
            // A cubic that is 0 at both ends of the range and at the
            // reference but reaches 1 + s = -0.85 near 40.65 K: only the
            // interior extremum shows it.
            (
                "/covariates/0/coefficients",
                json!({"scale": [[0.0, 0.0, 0.0], [-0.234, -0.005, 0.001], [0.0, 0.0, 0.0]]}),
                "covariates[0].coefficients.scale[1] makes the y scale factor",
            ),
            (
                "/covariates/0/reference",
                json!(1000.0),
                "covariates[0].reference is 1000 K, outside the fitted range 17 to 48 K",
            ),
            (
                "/covariates/0/coefficients/angles_deg/1",
                json!([6.0]),
                "covariates[0].coefficients.angles_deg[1] takes beta to 107.7 degrees at temperature 48 K",
            ),
            (
                "/covariates/0/std_errors",
                json!({"offset": [[0.1], [-1.0], [0.1]]}),
                "covariates[0].std_errors has a negative entry",
            ),
            (
                "/alignment/angles_deg",
                json!([1e308, 0.0, 0.0]),
                "alignment.angles_deg[0] (roll) is 1e308 degrees",
            ),
            (
                "/alignment/angles_deg",
                json!([0.0, 95.0, 0.0]),
                "alignment.angles_deg[1] (pitch) is 95 degrees",
            ),
            (
                "/alignment/std_errors_deg",
                json!([-1.0, 0.1, 0.1]),
                "alignment.std_errors_deg[0] (roll) is -1",
            ),
            (
                "/alignment/iid_std_errors_deg",
                json!([0.1, 0.1, -0.5]),
                "alignment.iid_std_errors_deg[2] (yaw) is -0.5",
            ),
            (
                "/alignment/frame",
                json!(["bx", "by", "bx"]),
                "alignment.frame names column 'bx' twice",
            ),
        ];
        for (pointer, value, want) in rows {
            let mut v = valid();
            *v.pointer_mut(pointer).unwrap() = value.clone();
            let e = load(&v).expect_err(pointer);
            assert!(e.contains(want), "{pointer}: {e}");
            // Rounded: no value quoted to the last bit of its f64.
            let digits = e
                .split(|c: char| !c.is_ascii_digit())
                .map(str::len)
                .max()
                .unwrap_or(0);
            assert!(digits <= 7, "{pointer}: {e}");
        }
    }

    /// A negative standard error in the uncertainty block is refused.
    #[test]
    fn standard_errors_are_not_negative() {
        let mut v = valid();
        v["version"] = json!(1);
        v.as_object_mut().unwrap().remove("covariates");
        let names = [
            "kx0", "ky0", "kz0", "alpha", "beta", "gamma", "Er1", "Er2", "Er3",
        ];
        let identity: Vec<Vec<f64>> = (0..9)
            .map(|i| (0..9).map(|j| f64::from(u8::from(i == j))).collect())
            .collect();
        v["uncertainty"] = json!({
            "k": [[1e-4], [1e-4], [1e-4]],
            "alpha_deg": 0.01, "beta_deg": 0.01, "gamma_deg": 0.01,
            "offset": [1.0, 1.0, 1.0],
            "names": names,
            "correlation": identity,
        });
        assert_eq!(load(&v).map(|_| ()), Ok(()));
        v["uncertainty"]["beta_deg"] = json!(-0.01);
        let e = load(&v).unwrap_err();
        assert!(e.contains("negative standard error"), "{e}");
    }
}
