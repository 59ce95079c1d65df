//! Export of a calibration as source code for firmware.
//!
//! [`export`] prints a self-contained C or Rust source that applies a
//! calibration (paper eq. 7) with no headers, crates or libraries: the
//! parameters as constants and one function. Each scale factor (eq. 6) is
//! evaluated in Horner form, `((k3 m + k2) m + k1) m + k0`, and the angle
//! matrix `T` of eq. 1 is precomputed from the angles, so the function is
//! only multiplications and additions. The operations are those of
//! [`crate::Params::apply`] in the same order, and every constant is printed
//! with the shortest decimal form that reads back to the same `f64`, so the
//! exported code gives the same numbers as `fluxcal apply` to rounding.

use crate::error::{Error, Result};
use crate::format::CalibrationFile;
use crate::model::angle_matrix;
use crate::model::covariate::Covariate;
use std::fmt::Write;
use std::str::FromStr;
mod code;
mod single;

use code::{alignment_block, comment_text, covariate_args, drift_lines, horner_expr, lit};
pub use single::{f32_error, F32Error};

/// Target language of [`export`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Lang {
    /// C99 (also valid C++).
    C,
    /// Rust (no `std` needed: usable in `no_std` firmware).
    Rust,
}

impl FromStr for Lang {
    type Err = Error;
    fn from_str(s: &str) -> Result<Lang> {
        match s.to_ascii_lowercase().as_str() {
            "c" => Ok(Lang::C),
            "rust" | "rs" => Ok(Lang::Rust),
            other => Err(Error::option(
                "lang",
                format!("unknown language '{other}': use c or rust"),
            )),
        }
    }
}

/// Checks that `name` is an identifier usable as a prefix in C and Rust.
fn check_name(name: &str) -> Result<()> {
    let ok = name
        .chars()
        .next()
        .is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
        && name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_');
    if ok {
        Ok(())
    } else {
        Err(Error::option(
"name", format!(
            "'{name}' is not a valid identifier prefix (letters, digits, '_', not starting with a digit)"
        )))
    }
}

/// The covariates of `cal` that the export can write: offset and scale
/// drifts (an angle drift would need sines and cosines per reading, which
/// the self-contained code does not have).
fn exportable_covariates(cal: &CalibrationFile) -> Result<&[Covariate]> {
    let covs = cal.covariates.as_deref().unwrap_or(&[]);
    if !covs.is_empty() && cal.alignment.is_some() {
        return Err(Error::InvalidData(
            "the calibration has both drift terms and a vector-reference alignment: the export writes one or the other, not both yet".into(),
        ));
    }
    for c in covs {
        c.coefficients
            .validate()
            .map_err(|m| Error::InvalidData(format!("the calibration cannot be exported: {m}")))?;
        if c.coefficients.angles_deg.is_some() {
            return Err(Error::InvalidData(format!(
                "the calibration's angles drift with {} (column '{}'): the export writes offset and scale drifts only; refit with `temp_terms` offset,scale (or `time_terms`) to export it",
                c.kind, c.column
            )));
        }
        if !(c.reference.is_finite()
            && c.range.iter().all(|v| v.is_finite())
            && c.range[0] <= c.range[1])
        {
            return Err(Error::InvalidData(format!(
                "the calibration cannot be exported: the {} reference or range is not finite",
                c.kind
            )));
        }
    }
    Ok(covs)
}

/// The floating-point type of the exported code.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Precision {
    /// `double` / `f64`: the numbers of `fluxcal apply` to rounding.
    #[default]
    F64,
    /// `float` / `f32`, for microcontrollers without a double-precision
    /// FPU: the constants are rounded to the nearest `f32` and the
    /// arithmetic is single precision; the generated file states the error
    /// this makes against the f64 calibration ([`f32_error`]).
    F32,
}

impl FromStr for Precision {
    type Err = Error;
    fn from_str(s: &str) -> Result<Precision> {
        match s.to_ascii_lowercase().as_str() {
            "f64" | "double" => Ok(Precision::F64),
            "f32" | "float" => Ok(Precision::F32),
            other => Err(Error::option(
                "precision",
                format!("unknown precision '{other}': use f32 or f64"),
            )),
        }
    }
}

/// The type names of a [`Precision`] in generated code.
pub(crate) struct Types {
    /// The C type.
    pub(crate) dt: &'static str,
    /// The Rust type.
    pub(crate) rt: &'static str,
    /// The literal 1 of the type (C: `1.0f` for float, so that the
    /// expression stays single precision).
    pub(crate) one: &'static str,
}

impl Precision {
    pub(crate) fn types(self, lang: Lang) -> Types {
        match (self, lang) {
            (Precision::F64, _) => Types {
                dt: "double",
                rt: "f64",
                one: "1.0",
            },
            (Precision::F32, Lang::C) => Types {
                dt: "float",
                rt: "f32",
                one: "1.0f",
            },
            (Precision::F32, Lang::Rust) => Types {
                dt: "float",
                rt: "f32",
                one: "1.0",
            },
        }
    }

    /// A literal of `x` in the type: the shortest form that reads back to
    /// `x` (f64), or to `x` rounded to the nearest f32 (with C's `f`
    /// suffix; Rust takes the type from the constant's).
    pub(crate) fn literal(self, x: f64, lang: Lang) -> String {
        match (self, lang) {
            (Precision::F64, _) => lit(x),
            (Precision::F32, Lang::C) => format!("{:?}f", x as f32),
            (Precision::F32, Lang::Rust) => format!("{:?}", x as f32),
        }
    }
}

/// Options of [`export`]: the language, the prefix of the names, the
/// source named in the header comment and the floating-point type.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ExportOptions {
    /// Language of the code.
    pub lang: Lang,
    /// Prefix of every identifier (`{name}_apply`, `{NAME}_OFFSET`, ...):
    /// an identifier in C and Rust.
    pub name: String,
    /// Where the calibration came from (e.g. the calibration file's path),
    /// named in the header comment; `None` names nothing.
    pub source: Option<String>,
    /// Floating-point type of the constants and the arithmetic.
    pub precision: Precision,
}

impl ExportOptions {
    /// The options for `lang` with the names prefixed `fluxcal`, no source
    /// and double precision.
    pub fn new(lang: Lang) -> ExportOptions {
        ExportOptions {
            lang,
            name: "fluxcal".into(),
            source: None,
            precision: Precision::F64,
        }
    }
}

/// Source code applying the calibration in `cal` as `options` say:
/// constants named with `options.name` and one function `{name}_apply`,
/// in `options.precision`.
///
/// C is a header: an include guard `{NAME}_CALIBRATION_H`, `static const`
/// constants and `static inline` functions, so that several translation
/// units can include it (C99; clean under `-Wall -Wextra
/// -Wmissing-prototypes`). Rust is a module of `pub const`s and `pub fn`s.
///
/// ```
/// use fluxcal::format::export::{export, ExportOptions, Lang, Precision};
/// use fluxcal::sim::simulate::{mag3300_params, rng, synthesize_random};
/// use fluxcal::{calibrate, CalibrateOptions, CalibrationFile, ModelChoice, ModelSpec};
///
/// let data = synthesize_random(&mag3300_params(), 500, 49_000.0, 1.0, &mut rng(1));
/// let cal = calibrate(&data, &CalibrateOptions::new(ModelChoice::Fixed(ModelSpec::LINEAR)))?;
/// let file = CalibrationFile::from_calibration(&cal, "nT", None);
/// let c = export(&file, &ExportOptions {
///     name: "mag".into(),
///     source: Some("cal.json".into()),
///     ..ExportOptions::new(Lang::C)
/// })?;
/// assert!(c.contains("mag_apply(const double m[3], double b[3])"));
/// let f = export(&file, &ExportOptions {
///     precision: Precision::F32,
///     ..ExportOptions::new(Lang::Rust)
/// })?;
/// assert!(f.contains("pub fn fluxcal_apply(m: [f32; 3]) -> [f32; 3]"));
/// # Ok::<(), fluxcal::Error>(())
/// ```
pub fn export(cal: &CalibrationFile, options: &ExportOptions) -> Result<String> {
    let ExportOptions {
        lang,
        ref name,
        ref source,
        precision: prec,
    } = *options;
    let name = name.as_str();
    let source = source.as_deref();
    check_name(name)?;
    cal.params
        .validate()
        .map_err(|m| Error::InvalidData(format!("the calibration cannot be exported: {m}")))?;
    let covs = exportable_covariates(cal)?;
    let p = &cal.params;
    let upper = name.to_ascii_uppercase();
    let args = covariate_args(covs, &upper);
    let t = angle_matrix(
        p.alpha_deg.to_radians(),
        p.beta_deg.to_radians(),
        p.gamma_deg.to_radians(),
    );
    let Types { dt, rt, .. } = prec.types(lang);
    let lv = |x: f64| prec.literal(x, lang);
    if prec == Precision::F32 {
        let all =
            p.k.iter()
                .flatten()
                .chain(&p.offset)
                .copied()
                .chain(covs.iter().flat_map(|c| {
                    let groups = [&c.coefficients.offset, &c.coefficients.scale];
                    groups
                        .into_iter()
                        .flatten()
                        .flatten()
                        .flatten()
                        .copied()
                        .chain([c.reference, c.range[0], c.range[1]])
                        .collect::<Vec<_>>()
                }));
        if let Some(v) = all.into_iter().find(|v| !(*v as f32).is_finite()) {
            return Err(Error::InvalidData(format!(
                "the calibration cannot be exported in f32: the constant {v:e} is outside the f32 range; use `precision` f64"
            )));
        }
    }
    let mut s = String::new();
    let (c0, c1, cl) = match lang {
        Lang::C => ("/*", " *", " */"),
        Lang::Rust => ("//", "//", "//"),
    };
    let _ = writeln!(
        s,
        "{c0} Magnetometer calibration exported by fluxcal {}{}.",
        env!("CARGO_PKG_VERSION"),
        source
            .map(|p| format!(" from {}", comment_text(p)))
            .unwrap_or_default()
    );
    let _ = writeln!(
        s,
        "{c1} Model {}; raw readings in {}; the output is in the reference's unit.",
        comment_text(&cal.model),
        comment_text(&cal.units)
    );
    if let Some(fit) = &cal.fit {
        let _ = writeln!(
            s,
            "{c1} Fitted to {} samples: RMS |m|-F {} before, |B|-F {} after (eq. 8), in the reference's unit.",
            fit.n, fit.rms_before, fit.rms_after
        );
    }
    if let Some(l) = &cal.layout {
        let reference = match (&l.reference_column, l.field, &l.wmm, &l.reference_columns) {
            (Some(c), ..) => format!("column '{}'", comment_text(c)),
            (_, Some(f), ..) => format!("the constant field {}", lit(f)),
            (_, _, Some(w), _) => format!(
                "{} at {}",
                match l.field_model.as_deref() {
                    Some("igrf") => "IGRF-14",
                    _ => "the World Magnetic Model",
                },
                comment_text(w)
            ),
            (.., Some(r)) => format!("the vector columns {}", comment_text(&r.join(","))),
            _ => "unknown".into(),
        };
        let _ = writeln!(
            s,
            "{c1} Reference: {reference}; readings from columns {}.",
            comment_text(&l.columns.join(","))
        );
    }
    match prec {
        Precision::F64 => {}
        Precision::F32 => match f32_error(cal) {
            Some(x) => {
                let [mx, my, mz] = x.reading_bounds;
                let _ = writeln!(
                    s,
                    "{c1} Single precision: against fluxcal apply (f64), |B_f32 - B| is at most {:.3e}",
                    x.bound
                );
                let _ = writeln!(
                    s,
                    "{c1}   (reference's unit; at most {:.2e} of |B| where |B| >= {:.4e}) for every reading",
                    x.relative_bound,
                    x.min_field
                );
                let _ = writeln!(
                    s,
                    "{c1}   with |mx| <= {mx:.4e}, |my| <= {my:.4e}, |mz| <= {mz:.4e} (fields to {:.0} % above the fit's)",
                    crate::calibrate::extrapolation::FIELD_MARGIN * 100.0
                );
                let _ = writeln!(
                    s,
                    "{c1}   at any covariate value: a bound on IEEE f32 rounding in this code's order. Measured"
                );
                let _ = writeln!(
                    s,
                    "{c1}   on {} readings over all directions at the fitted field: largest {:.3e}, RMS {:.3e}.",
                    x.n, x.measured_max, x.measured_rms
                );
            }
            None => {
                let _ = writeln!(
                    s,
                    "{c1} Single precision: the error against fluxcal apply (f64) is not bounded: the file records no field magnitude, or a scale factor may come near zero within the fitted field."
                );
            }
        },
    }
    let _ = writeln!(
        s,
        "{c1} B = T diag(kx(mx), ky(my), kz(mz)) (m - offset)   (Pang et al., IEEE Trans. Magn. 2013, eq. 7)"
    );
    let _ = writeln!(
        s,
        "{c1} k_i(m_i) = k_i[0] + k_i[1] m_i + k_i[2] m_i^2 + ...   (eq. 6), in Horner form"
    );
    let _ = writeln!(
        s,
        "{c1} T (eq. 1) from alpha = {} deg, beta = {} deg, gamma = {} deg.",
        lit(p.alpha_deg),
        lit(p.beta_deg),
        lit(p.gamma_deg)
    );
    for (c, (arg, _)) in covs.iter().zip(&args) {
        let _ = writeln!(
            s,
            "{c1} Drift with {} (argument `{arg}`, column '{}', unit '{}'): u = {arg} - {}, the",
            c.kind,
            comment_text(&c.column),
            comment_text(&c.unit),
            lit(c.reference)
        );
        let _ = writeln!(
            s,
            "{c1}   {arg} clamped to the fitted range {} to {} first (as fluxcal apply does by",
            lit(c.range[0]),
            lit(c.range[1])
        );
        let _ = writeln!(
            s,
            "{c1}   default); offset_i += sum_p d_i[p-1] u^p; k_i[0] *= 1 + sum_p s_i[p-1] u^p."
        );
    }
    let _ = writeln!(s, "{c1} Self-contained: no headers, crates or libraries.");
    let guard = format!("{upper}_CALIBRATION_H");
    if lang == Lang::C {
        let _ = writeln!(s, "{cl}");
        let _ = writeln!(s, "\n#ifndef {guard}\n#define {guard}");
    }
    let axes = ["X", "Y", "Z"];
    let list = |v: &[f64]| v.iter().map(|&x| lv(x)).collect::<Vec<_>>().join(", ");
    let tnames = [
        ("T00", t[0][0]),
        ("T01", t[0][1]),
        ("T11", t[1][1]),
        ("T20", t[2][0]),
        ("T21", t[2][1]),
    ];
    let x = ["x", "y", "z"];
    match lang {
        Lang::C => {
            let _ = writeln!(s, "\n/* Offsets Er1..Er3, raw units. */");
            let _ = writeln!(
                s,
                "static const {dt} {upper}_OFFSET[3] = {{{}}};",
                list(&p.offset)
            );
            let _ = writeln!(
                s,
                "/* Scale-factor polynomials k[n] in (raw unit)^-n, paper Table I. */"
            );
            for (i, a) in axes.iter().enumerate() {
                let _ = writeln!(
                    s,
                    "static const {dt} {upper}_K{a}[{}] = {{{}}};",
                    p.k[i].len(),
                    list(&p.k[i])
                );
            }
            let _ = writeln!(
                s,
                "/* Non-zero entries of T: T02 = T10 = T12 = 0, T22 = 1. */"
            );
            for (n, v) in tnames {
                let _ = writeln!(s, "static const {dt} {upper}_{n} = {};", lv(v));
            }
            for (c, (_, konst)) in covs.iter().zip(&args) {
                let order = c.coefficients.order();
                let _ = writeln!(
                    s,
                    "/* {} drift: reference, fitted range, coefficients [axis][p - 1]. */",
                    c.kind
                );
                let _ = writeln!(s, "static const {dt} {konst}_REF = {};", lv(c.reference));
                let _ = writeln!(s, "static const {dt} {konst}_MIN = {};", lv(c.range[0]));
                let _ = writeln!(s, "static const {dt} {konst}_MAX = {};", lv(c.range[1]));
                for (group, g) in [
                    ("DOFFSET", &c.coefficients.offset),
                    ("DSCALE", &c.coefficients.scale),
                ] {
                    if let Some(g) = g {
                        let rows: Vec<String> =
                            g.iter().map(|r| format!("{{{}}}", list(r))).collect();
                        let _ = writeln!(
                            s,
                            "static const {dt} {konst}_{group}[3][{order}] = {{{}}};",
                            rows.join(", ")
                        );
                    }
                }
            }
            let extra: String = args.iter().map(|(a, _)| format!(", {dt} {a}")).collect();
            let what = if covs.is_empty() {
                ""
            } else {
                " at the given covariates"
            };
            let _ = writeln!(s, "\n/* Calibrated vector b of one raw reading m{what}. */");
            let _ = writeln!(
                s,
                "static inline void {name}_apply(const {dt} m[3]{extra}, {dt} b[3])\n{{"
            );
            let _ = writeln!(s, "    const {dt} x = m[0], y = m[1], z = m[2];");
            let (e_of, k0_of) = drift_lines(&mut s, lang, prec, covs, &args, &upper);
            for (i, a) in axes.iter().enumerate() {
                let e = horner_expr(p.k[i].len() - 1, x[i], |n| match (n, &k0_of) {
                    (0, Some(k0)) => k0[i].clone(),
                    _ => format!("{upper}_K{a}[{n}]"),
                });
                let _ = writeln!(
                    s,
                    "    const {dt} v{} = {e} * ({} - {});",
                    x[i], x[i], e_of[i]
                );
            }
            let _ = writeln!(s, "    b[0] = {upper}_T00 * vx + {upper}_T01 * vy;");
            let _ = writeln!(s, "    b[1] = {upper}_T11 * vy;");
            let _ = writeln!(s, "    b[2] = {upper}_T20 * vx + {upper}_T21 * vy + vz;");
            let _ = writeln!(s, "}}");
        }
        Lang::Rust => {
            let _ = writeln!(s, "\n/// Offsets Er1..Er3, raw units.");
            let _ = writeln!(
                s,
                "pub const {upper}_OFFSET: [{rt}; 3] = [{}];",
                list(&p.offset)
            );
            for (i, a) in axes.iter().enumerate() {
                let _ = writeln!(
                    s,
                    "/// Scale-factor polynomial of the {} axis, k[n] in (raw unit)^-n.",
                    x[i]
                );
                let _ = writeln!(
                    s,
                    "pub const {upper}_K{a}: [{rt}; {}] = [{}];",
                    p.k[i].len(),
                    list(&p.k[i])
                );
            }
            for (n, v) in tnames {
                let _ = writeln!(
                    s,
                    "/// Entry {} of the angle matrix T of eq. 1 (T02 = T10 = T12 = 0, T22 = 1).",
                    &n[1..]
                );
                let _ = writeln!(s, "pub const {upper}_{n}: {rt} = {};", lv(v));
            }
            for c in covs.iter().zip(&args) {
                let (c, (_, konst)) = c;
                let order = c.coefficients.order();
                let _ = writeln!(s, "/// Reference of the {} drift.", c.kind);
                let _ = writeln!(s, "pub const {konst}_REF: {rt} = {};", lv(c.reference));
                let _ = writeln!(
                    s,
                    "/// Fitted range of the {} (values outside are clamped).",
                    c.kind
                );
                let _ = writeln!(s, "pub const {konst}_MIN: {rt} = {};", lv(c.range[0]));
                let _ = writeln!(
                    s,
                    "/// Fitted range of the {} (values outside are clamped).",
                    c.kind
                );
                let _ = writeln!(s, "pub const {konst}_MAX: {rt} = {};", lv(c.range[1]));
                for (group, what, g) in [
                    ("DOFFSET", "Offset drift", &c.coefficients.offset),
                    ("DSCALE", "Relative scale drift", &c.coefficients.scale),
                ] {
                    if let Some(g) = g {
                        let rows: Vec<String> =
                            g.iter().map(|r| format!("[{}]", list(r))).collect();
                        let _ = writeln!(s, "/// {what} with the {}, `[axis][p - 1]`.", c.kind);
                        let _ = writeln!(
                            s,
                            "pub const {konst}_{group}: [[{rt}; {order}]; 3] = [{}];",
                            rows.join(", ")
                        );
                    }
                }
            }
            let extra: String = args.iter().map(|(a, _)| format!(", {a}: {rt}")).collect();
            let what = if covs.is_empty() {
                ""
            } else {
                " at the given covariates"
            };
            let _ = writeln!(s, "\n/// Calibrated vector of one raw reading `m`{what}.");
            let _ = writeln!(
                s,
                "pub fn {name}_apply(m: [{rt}; 3]{extra}) -> [{rt}; 3] {{"
            );
            let _ = writeln!(s, "    let [x, y, z] = m;");
            let (e_of, k0_of) = drift_lines(&mut s, lang, prec, covs, &args, &upper);
            for (i, a) in axes.iter().enumerate() {
                let e = horner_expr(p.k[i].len() - 1, x[i], |n| match (n, &k0_of) {
                    (0, Some(k0)) => k0[i].clone(),
                    _ => format!("{upper}_K{a}[{n}]"),
                });
                let _ = writeln!(s, "    let v{} = {e} * ({} - {});", x[i], x[i], e_of[i]);
            }
            let _ = writeln!(s, "    [");
            let _ = writeln!(s, "        {upper}_T00 * vx + {upper}_T01 * vy,");
            let _ = writeln!(s, "        {upper}_T11 * vy,");
            let _ = writeln!(s, "        {upper}_T20 * vx + {upper}_T21 * vy + vz,");
            let _ = writeln!(s, "    ]");
            let _ = writeln!(s, "}}");
        }
    }
    if let Some(a) = &cal.alignment {
        alignment_block(&mut s, a, lang, name, prec);
    }
    if lang == Lang::C {
        let _ = writeln!(s, "\n#endif /* {guard} */");
    }
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::format::{FORMAT, VERSION};
    use crate::model::covariate::CovariateKind;
    use crate::Params;

    fn cal() -> CalibrationFile {
        CalibrationFile {
            format: FORMAT.into(),
            version: VERSION,
            covariates: None,
            alignment: None,
            layout: None,
            model: "poly3,2,0".into(),
            units: "nT".into(),
            params: Params {
                k: [
                    vec![0.9668, -4.9e-9, -9.8e-14, 4.1e-23],
                    vec![1.01, 6.9e-9, 4.1e-14],
                    vec![1.0036],
                ],
                alpha_deg: -0.06628,
                beta_deg: 0.01718,
                gamma_deg: -0.25009,
                offset: [-1009.3, -799.2, 1.0 / 3.0],
            },
            uncertainty: None,
            fit: None,
        }
    }

    fn options(lang: Lang, name: &str, source: Option<&str>) -> ExportOptions {
        ExportOptions {
            name: name.into(),
            source: source.map(String::from),
            ..ExportOptions::new(lang)
        }
    }

    #[test]
    fn options_default_to_double_precision_and_the_fluxcal_prefix() {
        let o = ExportOptions::new(Lang::Rust);
        assert_eq!(
            (o.name.as_str(), o.source, o.precision),
            ("fluxcal", None, Precision::F64)
        );
        let code = export(&cal(), &ExportOptions::new(Lang::C)).unwrap();
        assert!(
            code.contains("static const double FLUXCAL_OFFSET[3]"),
            "{code}"
        );
        let f = export(
            &cal(),
            &ExportOptions {
                precision: Precision::F32,
                ..ExportOptions::new(Lang::C)
            },
        )
        .unwrap();
        assert!(f.contains("static const float FLUXCAL_OFFSET[3]"), "{f}");
    }

    /// The refusals name the options of this API (in backticks, which a
    /// program may show as its own flags), not a command line's flags.
    #[test]
    fn refusals_name_the_api_options() {
        let mut c = cal();
        c.params.offset[0] = 1e39;
        let e = export(
            &c,
            &ExportOptions {
                precision: Precision::F32,
                ..ExportOptions::new(Lang::C)
            },
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("outside the f32 range; use `precision` f64"),
            "{e}"
        );
        assert!(!e.contains("--"), "{e}");
        assert!(export(&c, &ExportOptions::new(Lang::C)).is_ok());

        let mut c = cal();
        c.covariates = Some(vec![Covariate {
            kind: CovariateKind::Temperature,
            column: "T".into(),
            unit: "K".into(),
            reference: 300.0,
            range: [290.0, 310.0],
            coefficients: crate::model::covariate::DriftGroups {
                offset: None,
                scale: None,
                angles_deg: Some([vec![1e-3], vec![0.0], vec![0.0]]),
            },
            std_errors: None,
        }]);
        let e = export(&c, &ExportOptions::new(Lang::Rust))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("refit with `temp_terms` offset,scale (or `time_terms`) to export it"),
            "{e}"
        );
        assert!(!e.contains("--"), "{e}");
    }

    #[test]
    fn hostile_strings_stay_inside_the_comments() {
        let mut c = cal();
        c.units = "nT */ int injected = 1; /*\n</script>\"'".into();
        let source = "dir*/x/*y\nfn injected() {}\r??/\u{2028}.json";
        for lang in [Lang::C, Lang::Rust] {
            let code = export(&c, &options(lang, "m", Some(source))).unwrap();
            let header: Vec<&str> = code.lines().take_while(|l| !l.is_empty()).collect();
            let comment = if lang == Lang::C { " *" } else { "//" };
            for line in &header[1..] {
                assert!(line.starts_with(comment) || *line == " */", "{line}");
            }
            let body = code.split_once('\n').unwrap().1;
            assert!(!body.contains("injected() {}\n"), "{code}");
            assert!(!code.contains("*/x"), "{code}");
            assert!(!code.contains("*/ int"), "{code}");
            assert!(!code.contains("??/"), "{code}");
            let closes = header
                .iter()
                .map(|l| l.matches("*/").count())
                .sum::<usize>();
            assert_eq!(closes, usize::from(lang == Lang::C), "{code}");
        }
    }

    #[test]
    fn horner_nests_like_the_model() {
        let e = horner_expr(3, "x", |n| format!("k{n}"));
        assert_eq!(e, "(((k3 * x + k2) * x + k1) * x + k0)");
        assert_eq!(horner_expr(0, "x", |n| format!("k{n}")), "k0");
    }

    #[test]
    fn literals_round_trip() {
        for v in [0.1 + 0.2, 1e-23, -4.1e-23, 1.0, 1e16, 1.0 / 3.0, -0.0] {
            assert_eq!(lit(v).parse::<f64>().unwrap().to_bits(), v.to_bits());
        }
    }

    #[test]
    fn code_names_every_constant() {
        let c = export(&cal(), &options(Lang::C, "mag", Some("cal.json"))).unwrap();
        assert!(c.contains("void mag_apply(const double m[3], double b[3])"));
        assert!(c.contains("static const double MAG_KX[4] = {0.9668, -4.9e-9, -9.8e-14, 4.1e-23};"));
        assert!(c.contains("MAG_KZ[1] = {1.0036}"));
        assert!(!c.contains("#include"));
        let r = export(&cal(), &options(Lang::Rust, "mag", None)).unwrap();
        assert!(r.contains("pub fn mag_apply(m: [f64; 3]) -> [f64; 3]"));
        assert!(r.contains("(MAG_KY[2] * y + MAG_KY[1]) * y + MAG_KY[0]"));
        assert!(export(&cal(), &options(Lang::C, "9x", None)).is_err());
        assert!("fortran".parse::<Lang>().is_err());
    }
}
