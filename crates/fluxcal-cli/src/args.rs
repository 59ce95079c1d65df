//! The arguments that several subcommands share, their parsers, and the
//! usage error.

use crate::text::short;
use anyhow::Result;
use clap::Args;
use fluxcal::csv::NamedColumn;
use fluxcal::model::covariate::{Covariate, CovariateKind, Outside, OutsideCounts};

/// Exit code of a failure while running (bad data, failed fit, I/O error).
pub const EXIT_FAILURE: u8 = 1;
/// Exit code of a usage error: clap's own, one found after parsing
/// ([`Usage`]), and an option value the library rejects
/// ([`fluxcal::Error::InvalidOption`]).
pub const EXIT_USAGE: u8 = 2;

/// A usage error found after parsing: options that contradict each other or
/// one that would have no effect. Exits with [`EXIT_USAGE`].
#[derive(Debug)]
pub struct Usage(pub String);

impl std::fmt::Display for Usage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for Usage {}

/// Column names of the CSV input, shared by the subcommands.
#[derive(Debug, Clone, Args)]
pub struct VectorColumns {
    /// Names of the three raw vector columns, comma separated [default:
    /// the calibration file's columns for apply/eval/report, else x,y,z].
    #[arg(long = "cols", value_name = "X,Y,Z", value_parser = parse_three)]
    pub vector: Option<[String; 3]>,
}

impl VectorColumns {
    /// The columns given, or `x,y,z`.
    pub fn get(&self) -> [String; 3] {
        self.vector
            .clone()
            .unwrap_or_else(|| ["x", "y", "z"].map(String::from))
    }

    /// The columns given, or `x,y,z`, borrowed.
    pub fn names(&self) -> [&str; 3] {
        match &self.vector {
            Some([x, y, z]) => [x, y, z],
            None => ["x", "y", "z"],
        }
    }
}

/// The reference-magnitude column.
#[derive(Debug, Clone, Args)]
pub struct ReferenceColumn {
    /// Name of the scalar reference column (true field magnitude, e.g. from a
    /// proton magnetometer), in the unit the calibrated output should have
    /// [default: the calibration file's reference for eval/report, else f].
    // Refused with --field or --wmm, where it would be silently ignored.
    #[arg(long = "ref-col", value_name = "NAME", conflicts_with_all = ["field", "wmm"])]
    pub reference: Option<String>,
}

impl ReferenceColumn {
    /// The column given, or `f`.
    pub fn get(&self) -> String {
        self.name().to_string()
    }

    /// The column given, or `f`, borrowed.
    pub fn name(&self) -> &str {
        self.reference.as_deref().unwrap_or("f")
    }
}

/// A whole number of at least `min` (a count or a seed), for clap: `-1`
/// is a value here, and the message says what the option takes instead of
/// clap's "invalid digit found in string".
fn whole_at_least(s: &str, min: u64) -> std::result::Result<u64, String> {
    let t = s.trim();
    let what = match min {
        0 => "a whole number, 0 or more".to_string(),
        1 => "a positive whole number".to_string(),
        m => format!("a whole number of at least {m}"),
    };
    match t.parse::<u64>() {
        Ok(v) if v >= min => Ok(v),
        Ok(v) => Err(format!("must be at least {min}, got {v}")),
        Err(_)
            if t.strip_prefix('-')
                .is_some_and(|r| r.parse::<f64>().is_ok()) =>
        {
            Err(format!("must be {what}; got the negative value '{t}'"))
        }
        Err(_) => Err(format!("expected {what}, got '{}'", short(t))),
    }
}

/// [`whole_at_least`] 0, as `u64`.
pub fn parse_u64(s: &str) -> std::result::Result<u64, String> {
    whole_at_least(s, 0)
}

/// [`whole_at_least`] 0, as `usize`.
pub fn parse_count(s: &str) -> std::result::Result<usize, String> {
    whole_at_least(s, 0).and_then(|v| usize::try_from(v).map_err(|_| format!("{v} is too large")))
}

/// [`whole_at_least`] 1, as `usize`.
pub fn parse_positive_count(s: &str) -> std::result::Result<usize, String> {
    whole_at_least(s, 1).and_then(|v| usize::try_from(v).map_err(|_| format!("{v} is too large")))
}

/// Refuses a column named twice, by one option or by two (`--cols x,y,x`,
/// `--ref-col` equal to a `--cols` entry, `--temp-col` equal to
/// `--time-col`...): each pair is (flag, column name). One column cannot
/// be two quantities, and reading it as both gives a result that looks
/// right and is not.
pub fn distinct_columns(named: &[(&str, &str)]) -> std::result::Result<(), Usage> {
    for (i, (flag_a, a)) in named.iter().enumerate() {
        if let Some((flag_b, _)) = named[i + 1..].iter().find(|(_, b)| b == a) {
            let by = if flag_a == flag_b {
                format!("twice by {flag_a}")
            } else {
                format!("by both {flag_a} and {flag_b}")
            };
            return Err(Usage(format!(
                "column '{}' is named {by}: each option needs a column of its own",
                short(a)
            )));
        }
    }
    Ok(())
}

pub fn parse_three(s: &str) -> std::result::Result<[String; 3], String> {
    let parts: Vec<String> = s.split(',').map(|p| p.trim().to_string()).collect();
    match <[String; 3]>::try_from(parts) {
        // The same column twice would calibrate one axis from another's
        // reading and pass the third through raw.
        Ok(p) if p[0] == p[1] || p[0] == p[2] || p[1] == p[2] => {
            let twice = if p[0] == p[1] || p[0] == p[2] {
                &p[0]
            } else {
                &p[1]
            };
            Err(format!(
                "column '{}' is named twice: the three columns must be different, got '{}'",
                short(twice),
                short(s)
            ))
        }
        Ok(p) if p.iter().all(|c| !c.is_empty()) => Ok(p),
        _ => Err(format!(
            "expected three comma-separated column names such as x,y,z, got '{}'",
            short(s)
        )),
    }
}

/// Where a calibration with covariates reads them.
#[derive(Debug, Args)]
pub struct CovariateColumns {
    /// The temperature column (default: the column named in the calibration file).
    #[arg(long, value_name = "NAME")]
    pub temp_col: Option<String>,
    /// The time column (default: the column named in the calibration file).
    #[arg(long, value_name = "NAME")]
    pub time_col: Option<String>,
    /// Covariate values outside the fitted range: clamp to its ends (as
    /// PX4), extrapolate the drift polynomials, or error
    ///
    /// [default: clamp]
    // An Option, so that it is refused for a calibration without
    // covariates (where it would do nothing) even when it is the default.
    #[arg(long, value_name = "HOW", value_parser = parse_outside)]
    pub outside: Option<Outside>,
}

fn parse_outside(s: &str) -> std::result::Result<Outside, String> {
    s.parse().map_err(|e: fluxcal::Error| e.to_string())
}

impl CovariateColumns {
    /// What to do with covariate values outside the fitted range.
    pub fn outside(&self) -> Outside {
        self.outside.unwrap_or(Outside::Clamp)
    }

    /// The columns named by these options, with their flags.
    pub fn named(&self) -> Vec<(&'static str, &str)> {
        let mut named = Vec::new();
        if let Some(t) = &self.temp_col {
            named.push(("--temp-col", t.as_str()));
        }
        if let Some(t) = &self.time_col {
            named.push(("--time-col", t.as_str()));
        }
        named
    }

    /// [`CovariateColumns::named`] and the columns of the covariates of
    /// `covs` that no option overrides (named as the calibration file's),
    /// for the check that no column is read as two things.
    pub fn named_with(&self, covs: Option<&[Covariate]>) -> Vec<(&'static str, String)> {
        let mut named: Vec<(&'static str, String)> = self
            .named()
            .into_iter()
            .map(|(flag, c)| (flag, c.to_string()))
            .collect();
        for c in covs.unwrap_or(&[]) {
            let overridden = match c.kind {
                CovariateKind::Temperature => self.temp_col.is_some(),
                CovariateKind::Time => self.time_col.is_some(),
            };
            if !overridden {
                named.push(("the calibration file's covariate column", c.column.clone()));
            }
        }
        named
    }

    /// Refuses the options that have no effect on `covs`, the covariates
    /// of the calibration file `calibration`: a column for a covariate it
    /// does not have, or --outside for one without any.
    pub fn check_used(
        &self,
        covs: Option<&[Covariate]>,
        calibration: &std::path::Path,
    ) -> Result<()> {
        let has = |kind: CovariateKind| covs.is_some_and(|c| c.iter().any(|c| c.kind == kind));
        for (flag, given, kind) in [
            (
                "--temp-col",
                self.temp_col.is_some(),
                CovariateKind::Temperature,
            ),
            ("--time-col", self.time_col.is_some(), CovariateKind::Time),
        ] {
            if given && !has(kind) {
                return Err(crate::args::Usage(format!(
                    "{flag} has no effect: the calibration {} has no {kind} drift",
                    calibration.display()
                ))
                .into());
            }
        }
        if self.outside.is_some() && covs.is_none_or(|c| c.is_empty()) {
            return Err(crate::args::Usage(format!(
                "--outside has no effect: the calibration {} has no covariates (temperature or time drifts)",
                calibration.display()
            ))
            .into());
        }
        Ok(())
    }

    /// The columns to read beside the samples for the covariates of `covs`
    /// (none without covariates), in the units the file records.
    pub fn columns(&self, covs: Option<&[Covariate]>) -> Vec<(CovariateKind, NamedColumn)> {
        let covs = covs.unwrap_or(&[]);
        covs.iter()
            .zip(self.names(covs))
            .map(|(c, name)| {
                let unit = c.unit.clone();
                (c.kind, NamedColumn { name, unit })
            })
            .collect()
    }

    /// The column of each covariate of `covs`: the override or the file's.
    pub fn names(&self, covs: &[Covariate]) -> Vec<String> {
        covs.iter()
            .map(|c| {
                match c.kind {
                    CovariateKind::Temperature => self.temp_col.clone(),
                    CovariateKind::Time => self.time_col.clone(),
                }
                .unwrap_or_else(|| c.column.clone())
            })
            .collect()
    }

    /// Warns about (or, with `--outside error`, refuses) covariate values
    /// outside the fitted range, as the library words it.
    pub fn check_outside(
        &self,
        covs: &[Covariate],
        names: &[String],
        counts: &OutsideCounts,
        line_of: impl Fn(usize) -> u64,
        input: &std::path::Path,
    ) -> Result<()> {
        use fluxcal::evaluate::{covariate_findings, covariate_refusal};
        if self.outside() == Outside::Error {
            let location = format!("line {}", counts.first.map_or(0, &line_of));
            let input = input.display().to_string();
            if let Some(e) = covariate_refusal(covs, names, counts, Some(&input), &location) {
                return Err(e.into());
            }
        }
        crate::output::print_findings(&covariate_findings(covs, names, counts, self.outside()));
        Ok(())
    }
}
