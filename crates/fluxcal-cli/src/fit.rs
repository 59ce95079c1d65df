//! `fluxcal fit`: fit a calibration to a CSV of raw readings and a reference.

use crate::output::{print_out, write_out};
use crate::text::format_params;
use anyhow::Result;
use clap::{Args, ValueEnum};
use fluxcal::calibrate::crossval::Split;
use fluxcal::calibrate::select::{calibrate, Calibration, ModelChoice, DEFAULT_CV_LIMIT};
use fluxcal::calibrate::uncertainty::SeMethod;
use fluxcal::csv::{self, NamedColumn};
use fluxcal::model::covariate::{CovariateKind, CovariateSpec, DriftTerms};
use fluxcal::FitRequest;
use std::fmt::Write as _;
use std::path::PathBuf;

/// Fit a calibration: raw vector readings plus the true field magnitude in,
/// calibration parameters (paper Table I units) and quality figures out.
#[derive(Debug, Args)]
#[command(after_help = "\
Models (paper eq. 2, 6, 7):
  offset   offsets + one common scale (4 parameters)
  diag     offsets + three scale factors (6)
  linear   offsets, scale factors, 3 non-orthogonality angles (9; paper eq. 2)
  poly1..3 each scale factor a polynomial of its axis reading (poly3 = the paper's 18)
  polyA,B,C  one order per axis, e.g. poly3,3,1 (or --model linear --orders 3,3,1)
  auto     fit offset, diag, linear, poly1..3 and keep the fewest parameters whose
           cross-validated RMS is within one standard error of the best

Quality figures: in-sample RMS (eq. 8) beside the k-fold cross-validated RMS,
standard errors and correlations of the parameters, orientation coverage.
Data that cannot determine the model (one plane, a small cap, fewer samples
than parameters) is refused unless --force.

Vector reference (--ref-cols BX,BY,BZ): with the true field vector of every
row (a coil facility, or a reference vector magnetometer), the fit minimises
|R B(m) - B_ref| and also determines the rotation R from the sensor's
orthogonalised frame to the reference's (roll, pitch, yaw with standard
errors, stored in the calibration file; `apply` then writes components in the
reference frame). B_ref is in the unit the calibrated output should have, the
same unit as a scalar reference; |B_ref| serves as the scalar reference, so
no F column is needed. Works with every fixed model and --temp-col/--time-col.

Examples:
  fluxcal fit rotation.csv --model poly3 -o cal.json
  fluxcal fit coil.csv --ref-cols bx,by,bz --model linear --temp-col T -o cal.json
  fluxcal fit rotation.csv --model auto --folds 10 --seed 1
  fluxcal fit rotation.csv --model linear --robust huber --reject-sigma 4")]
pub struct FitArgs {
    /// CSV file with a header row (`-` for standard input).
    pub input: PathBuf,
    /// Calibration model, or `auto`.
    #[arg(long, short, default_value = "linear", value_parser = parse_model)]
    pub model: ModelChoice,
    /// Polynomial order of each axis's scale factor, e.g. 3,3,1 (applies to
    /// the structure of --model: diag or linear/polyN).
    #[arg(long, value_name = "X,Y,Z", value_parser = parse_orders, allow_hyphen_values = true)]
    pub orders: Option<[usize; 3]>,
    /// Number of cross-validation folds (0: none). Default: 5 up to 100000
    /// samples; above, none (each fold costs a full fit, and with that many
    /// samples the in-sample RMS is within P/N of the out-of-sample one),
    /// except for --model auto, which always cross-validates.
    #[arg(long, value_parser = crate::args::parse_count)]
    pub folds: Option<usize>,
    /// Seed of the cross-validation split
    ///
    /// [default: 0]
    // An Option, so that a seed that would do nothing (--folds 0,
    // --cv-blocks) is refused even when it equals the default.
    #[arg(long, value_parser = crate::args::parse_u64)]
    pub seed: Option<u64>,
    /// Cross-validate on contiguous blocks of rows. The default chooses:
    /// blocks when neighbouring readings correlate above 0.9 (a log sampled
    /// in time, where a shuffled split puts near-copies of each held-out
    /// sample into training and flatters the model), a shuffle otherwise.
    #[arg(long, conflicts_with = "cv_shuffle")]
    pub cv_blocks: bool,
    /// Cross-validate on a seeded shuffle of the rows, whatever their order
    /// (for independent samples, e.g. one averaged reading per position).
    #[arg(long)]
    pub cv_shuffle: bool,
    /// Robust fitting: Huber weights by iteratively reweighted least squares.
    #[arg(long, value_enum)]
    pub robust: Option<RobustMethod>,
    /// Reject samples whose residual exceeds S robust standard deviations,
    /// and refit without them.
    #[arg(long, value_name = "S")]
    pub reject_sigma: Option<f64>,
    /// Fit even when the orientation coverage cannot determine the model.
    #[arg(long)]
    pub force: bool,
    /// Run the whole continuation (ellipsoid, linear, poly1, poly2, poly3)
    /// on all samples. By default, above 40000 samples it runs on every
    /// k-th sample (about 10000) and only the order-0 fit (linear; diag for
    /// diag-polyN) and the requested model are then refined on all samples:
    /// the same optimum, 2.7 times faster at 10^5 samples and 5.3 at 10^6.
    #[arg(long)]
    pub no_warm_start: bool,
    /// Standard errors: auto (the block jackknife for a time series, i.e.
    /// neighbouring readings correlating above 0.9 or a --time-col; iid
    /// otherwise), iid (independent residuals), hac (Newey-West sandwich,
    /// Andrews bandwidth), jackknife (delete-one-block over 20 contiguous
    /// blocks). The iid figures stay in the file and --json.
    #[arg(long, default_value = "auto", value_parser = parse_se)]
    pub se: SeMethod,
    /// Write the calibration file here (JSON).
    #[arg(long, short)]
    pub output: Option<PathBuf>,
    /// Print one JSON object on stdout instead of the human-readable report.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub input_args: crate::input::InputArgs,
    #[command(flatten)]
    pub covariates: CovariateArgs,
}

/// The covariate columns of a fit (docs/architecture.md §6).
#[derive(Debug, Args)]
pub struct CovariateArgs {
    /// Fit offsets and scale factors that drift with the sensor
    /// temperature in this column (polynomials in T - T0, T0 the median).
    #[arg(long, value_name = "NAME")]
    pub temp_col: Option<String>,
    /// Polynomial order of the temperature drifts (1 to 3).
    #[arg(long, value_name = "N", default_value_t = 1, requires = "temp_col", value_parser = crate::args::parse_count)]
    pub temp_order: usize,
    /// Which groups drift with temperature: offset, scale, angles.
    #[arg(long, value_name = "LIST", default_value = "offset,scale", value_parser = parse_terms, requires = "temp_col")]
    pub temp_terms: DriftTerms,
    /// Unit of the temperature column, stored in the file.
    #[arg(long, value_name = "UNIT", default_value = "K", requires = "temp_col")]
    pub temp_unit: String,
    /// Fit drifts in time from this column (e.g. seconds).
    #[arg(long, value_name = "NAME")]
    pub time_col: Option<String>,
    /// Polynomial order of the time drifts (1 to 3).
    #[arg(long, value_name = "N", default_value_t = 1, requires = "time_col", value_parser = crate::args::parse_count)]
    pub time_order: usize,
    /// Which groups drift with time: offset, scale, angles.
    #[arg(long, value_name = "LIST", default_value = "offset,scale", value_parser = parse_terms, requires = "time_col")]
    pub time_terms: DriftTerms,
    /// Unit of the time column, stored in the file.
    #[arg(long, value_name = "UNIT", default_value = "s", requires = "time_col")]
    pub time_unit: String,
}

fn parse_terms(s: &str) -> Result<DriftTerms, String> {
    s.parse().map_err(|e: fluxcal::Error| e.to_string())
}

impl CovariateArgs {
    /// The covariates asked for, as (spec, column, unit).
    fn wanted(&self) -> Vec<(CovariateSpec, String, String)> {
        let mut out = Vec::new();
        if let Some(col) = &self.temp_col {
            out.push((
                CovariateSpec {
                    kind: CovariateKind::Temperature,
                    order: self.temp_order,
                    terms: self.temp_terms,
                },
                col.clone(),
                self.temp_unit.clone(),
            ));
        }
        if let Some(col) = &self.time_col {
            out.push((
                CovariateSpec {
                    kind: CovariateKind::Time,
                    order: self.time_order,
                    terms: self.time_terms,
                },
                col.clone(),
                self.time_unit.clone(),
            ));
        }
        out
    }

    /// The covariate columns to read beside the samples, and their
    /// specifications.
    fn columns(&self) -> (Vec<(CovariateKind, NamedColumn)>, Vec<CovariateSpec>) {
        self.wanted()
            .into_iter()
            .map(|(spec, name, unit)| ((spec.kind, NamedColumn { name, unit }), spec))
            .unzip()
    }
}

/// Robust fitting methods.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum RobustMethod {
    /// Huber weights (c = 1.345 robust standard deviations).
    Huber,
}

/// The model named by `--model` (clap names the flag in its message, so
/// only the library's reason follows).
fn parse_se(s: &str) -> std::result::Result<SeMethod, String> {
    s.parse().map_err(|e: fluxcal::Error| e.to_string())
}

fn parse_model(s: &str) -> Result<ModelChoice, String> {
    s.parse().map_err(|e: fluxcal::Error| match e {
        fluxcal::Error::InvalidOption { message, .. } => message,
        other => other.to_string(),
    })
}

fn parse_orders(s: &str) -> Result<[usize; 3], String> {
    if s.split(',').any(|t| t.trim().starts_with('-')) {
        return Err(format!(
            "the orders must be whole numbers, 0 or more (0: a constant scale factor), got '{}'",
            crate::text::short(s)
        ));
    }
    let v: Vec<usize> = s
        .split(',')
        .map(|t| t.trim().parse::<usize>())
        .collect::<Result<_, _>>()
        .map_err(|_| {
            format!(
                "expected three orders such as 3,3,1, got '{}'",
                crate::text::short(s)
            )
        })?;
    <[usize; 3]>::try_from(v).map_err(|_| {
        format!(
            "expected three orders such as 3,3,1, got '{}'",
            crate::text::short(s)
        )
    })
}

/// The fit the flags ask for, in the library's terms (it checks them).
fn request(args: &FitArgs, covariates: Vec<fluxcal::CovariateSpec>) -> FitRequest {
    let input = &args.input_args;
    FitRequest {
        model: args.model,
        orders: args.orders,
        robust: args.robust.map(|_| "huber".to_string()),
        reject_sigma: args.reject_sigma,
        folds: args.folds,
        cv_blocks: args.cv_blocks,
        cv_shuffle: args.cv_shuffle,
        seed: args.seed,
        force: args.force,
        warm_start: !args.no_warm_start,
        se: args.se,
        covariates,
        averaged: input.average_by.is_some() || input.detect_stationary,
        reference: fluxcal::request::ReferenceRequest {
            field: input.field.is_some() || input.wmm.is_some(),
            vector: input.ref_cols.is_some(),
        },
    }
}

/// Refuses options that contradict each other or would have no effect,
/// and a column named twice, before anything is read.
fn validate(args: &FitArgs) -> Result<()> {
    let (_, covariates) = args.covariates.columns();
    request(args, covariates).check()?;
    let c = &args.covariates;
    let mut more: Vec<(&'static str, &str)> = Vec::new();
    if let Some(t) = &c.temp_col {
        more.push(("--temp-col", t));
    }
    if let Some(t) = &c.time_col {
        more.push(("--time-col", t));
    }
    args.input_args.validate(&more)
}

pub fn run(args: FitArgs) -> Result<()> {
    validate(&args)?;
    // `-o -` puts the calibration file on standard output: the report then
    // goes to standard error, and a JSON report would mix with the file.
    let file_on_stdout = args
        .output
        .as_ref()
        .is_some_and(|o| o.as_os_str() == csv::STDIO);
    if file_on_stdout && args.json {
        return Err(crate::args::Usage(
            "-o - writes the calibration file to standard output, where --json would print its report too: write the calibration to a file, or drop --json".into(),
        )
        .into());
    }
    if let Some(out) = &args.output {
        csv::ensure_distinct(out, &[&args.input])?;
    }
    let model = request(&args, Vec::new()).model()?;
    let (columns, covariates) = args.covariates.columns();
    let table = args.input_args.load(&args.input, &columns)?;
    let options = request(&args, covariates).options()?;
    let name = match model {
        ModelChoice::Auto => "auto".to_string(),
        ModelChoice::Fixed(s) => s.to_string(),
    };
    // An invalid option is about the command line, not the data: no
    // "fitting model ... to FILE" in front (as for the options refused
    // before the fit).
    let cal = calibrate(&table, &options).map_err(|e| match e {
        e @ fluxcal::Error::InvalidOption { .. } => anyhow::Error::new(e),
        e => anyhow::Error::new(e).context(format!(
            "fitting model '{name}' to {}",
            args.input.display()
        )),
    })?;
    // The file as the loader will read it (angles reduced to their
    // equivalents), or the reason it cannot be written.
    let file = fluxcal::format::CalibrationFile::from_fit(
        &cal,
        &args.input_args.units_name(),
        args.input.to_str(),
        &args.input_args.reference_unit(),
        Some(args.input_args.layout()),
    )
    .map_err(|e| {
        anyhow::Error::new(e).context(format!(
            "writing the calibration of {}",
            args.input.display()
        ))
    })?;
    // Written now, renamed into place only after the report is printed: a
    // failed print (a full disk behind stdout) leaves an existing file as it was.
    let mut staged = None;
    if let Some(out) = &args.output {
        let mut set = csv::OutputSet::new(&[out], &[&args.input])?;
        set.write(out, file.to_json().as_bytes())?;
        staged = Some(set);
    }
    let findings = fluxcal::evaluate::fit_findings(&cal, &options);
    if args.json {
        let output = args.output.as_ref().map(|p| p.to_string_lossy());
        let json = fluxcal::format::FitJson {
            calibration: &cal,
            file: &file,
            samples: table.m.len(),
            skipped_rows: table.skipped_rows,
            output: output.as_deref(),
        };
        write_out(|out| json.write(out))?;
    } else {
        let mut o = print_human(&args, &cal, &file, &findings);
        if cal.cv.is_none()
            && cal.cv_note.is_none()
            && args.folds.is_none()
            && table.m.len() > DEFAULT_CV_LIMIT
        {
            let _ = writeln!(
                o,
                "  (no cross-validation by default above {DEFAULT_CV_LIMIT} samples; --folds 5 adds it at the cost of 5 more fits)"
            );
        }
        if file_on_stdout {
            eprint!("{o}");
        } else {
            print_out(&o)?;
        }
    }
    if let Some(set) = staged {
        set.commit()?;
    }
    crate::output::print_findings(&findings);
    Ok(())
}

fn print_human(
    args: &FitArgs,
    cal: &Calibration,
    file: &fluxcal::format::CalibrationFile,
    findings: &[fluxcal::Finding],
) -> String {
    let mut o = String::new();
    let report = &cal.report;
    // RMS figures in the reference's unit; offsets in the readings'.
    let u = &file.reference_units().to_string();
    let readings = &file.units;
    if let Some(sel) = &cal.selection {
        let _ =
            writeln!(
                o,
                "Model choice (--model auto; {} folds, {}): {}",
                cal.cv.as_ref().map_or(0, |c| c.folds),
                cal.cv.as_ref().map_or(
                    format!("seed {}", args.seed.unwrap_or(0)),
                    |c| split_words(c.split, c.seed, c.neighbour_correlation)
                ),
                sel.rule
            );
        // Candidates with covariates are named e.g. poly3+T1+t1.
        let w = sel
            .candidates
            .iter()
            .map(|c| c.model.len())
            .fold(8, usize::max);
        let _ = writeln!(
            o,
            "  {:<w$} {:>6} {:>14} {:>14} {:>10}",
            "model", "params", "in-sample RMS", "CV RMS", "CV SE"
        );
        let f = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.4}"));
        for c in &sel.candidates {
            let mark = if c.model == sel.chosen {
                " <- chosen"
            } else {
                ""
            };
            let _ = writeln!(
                o,
                "  {:<w$} {:>6} {:>14} {:>14} {:>10}{mark}{}",
                c.model,
                c.n_params,
                f(c.rms),
                f(c.cv_rms),
                f(c.cv_std_error),
                c.skipped
                    .as_ref()
                    .map(|s| format!(" skipped: {s}"))
                    .unwrap_or_default()
            );
        }
    }
    let _ = writeln!(
        o,
        "fluxcal fit: model {} ({} parameters), {} samples from {}",
        report.model,
        report.model.n_params(),
        report.n,
        args.input.display()
    );
    if u != readings {
        let _ = writeln!(o, "  {}", crate::text::units_line(readings, u));
    }
    let before_u = crate::text::before_unit(readings, u);
    let _ = writeln!(
        o,
        "  RMS before (raw |m| - F, eq. 8):   {:.4} {before_u}",
        report.rms_before
    );
    let _ = writeln!(
        o,
        "  RMS after, in-sample (eq. 8):      {:.4} {u}",
        report.rms_after
    );
    if let Some(vec) = &cal.vector {
        let r = &vec.rms;
        let c = |v: [f64; 3]| format!("{:.4} {:.4} {:.4}", v[0], v[1], v[2]);
        let frame = vec.alignment.frame.join(",");
        let _ = writeln!(
            o,
            "  vector RMS before (raw m - B_ref):  {:.4} {before_u} (per component {}{})",
            r.rms_vector_before,
            c(r.rms_components_before),
            if readings == u {
                format!(" {u}")
            } else {
                String::new()
            }
        );
        let _ = writeln!(
            o,
            "  vector RMS after (R B - B_ref):    {:.4} {u} (per component {} {u}, frame {frame})",
            r.rms_vector_after,
            c(r.rms_components_after)
        );
        let a = &vec.alignment;
        let se = |i: usize| {
            a.std_errors_deg
                .map_or(String::new(), |s| format!(" ± {:.5}", s[i]))
        };
        let _ = writeln!(
            o,
            "  alignment to the reference frame (R = Rz Ry Rx): roll {:.5}{}°, pitch {:.5}{}°, yaw {:.5}{}°",
            a.angles_deg[0],
            se(0),
            a.angles_deg[1],
            se(1),
            a.angles_deg[2],
            se(2)
        );
    }
    if let (Some(cv), Some(rms)) = (&cal.cv, cal.cv_rms()) {
        let _ = writeln!(
            o,
            "  RMS after, {}-fold cross-validated: {:.4} ± {:.4} {u} ({})",
            cv.folds,
            rms,
            cv.std_error(),
            split_words(cv.split, cv.seed, cv.neighbour_correlation)
        );
    }
    let _ = writeln!(
        o,
        "  {} after {} iterations",
        report.termination, report.iterations
    );
    for s in &report.stages {
        let on = if s.samples < report.n {
            format!(" (warm start on {} samples)", s.samples)
        } else {
            String::new()
        };
        let _ = writeln!(
            o,
            "    stage {:<10} RMS {:.4} {u}, {} iterations{on}",
            s.model, s.rms, s.iterations
        );
    }
    let c = &cal.coverage;
    let _ = writeln!(o,
        "Coverage: within {:.1}° of one plane (90 = full sphere), directions' scatter eigenvalues {:.3} {:.3} {:.3} (1/3 each = uniform), cap {:.0}°, {} of {} equal-area cells hit, scaled Jacobian condition {}",
        c.plane_deg,
        c.eigenvalues[0],
        c.eigenvalues[1],
        c.eigenvalues[2],
        c.cap_deg,
        c.cells_hit,
        c.cells,
        c.condition
            .map(|x| format!("{x:.3e} (weakest {})", c.weakest.as_deref().unwrap_or("?")))
            .unwrap_or_else(|| "not computed".into())
    );
    if let Some(x) = &cal.extrapolation {
        let _ = writeln!(o,
            "Extrapolation: the parameters' uncertainty predicts an error of |B| of {:.4} {u} where the data are, {:.4} {u} over all directions ({:.1}x), so about {:.4} {u} RMS elsewhere (flagged above {}x and {}x the in-sample RMS)",
            x.se_data,
            x.se_sphere,
            x.ratio,
            x.predicted_rms_sphere,
            fluxcal::calibrate::extrapolation::EXTRAPOLATION_WARN_RATIO,
            fluxcal::calibrate::extrapolation::EXTRAPOLATION_WARN_DEGRADATION
        );
    }
    if let Some(r) = &cal.robust {
        let _ = writeln!(o,
            "Robust fit ({}): robust scale {:.4} {u}, {} fits, {} samples down-weighted, {} rejected",
            r.method,
            r.scale,
            r.fits,
            r.downweighted_count(),
            r.rejected_count()
        );
        for (what, list, total) in [
            ("rejected", &r.rejected, r.rejected_count()),
            ("down-weighted", &r.downweighted, r.downweighted_count()),
        ] {
            for x in list.iter().take(10) {
                let _ = writeln!(
                    o,
                    "  {what:<13} line {:>7}: residual {:>12.4} {u}, weight {:.3}",
                    x.line.map_or("?".to_string(), |l| l.to_string()),
                    x.residual,
                    x.weight
                );
            }
            if list.len() < total {
                let _ = writeln!(
                    o,
                    "  ... {} more {what} ({} listed in --json, the largest residuals)",
                    total - list.len().min(10),
                    list.len()
                );
            } else if list.len() > 10 {
                let _ = writeln!(o, "  ... {} more {what} (all in --json)", list.len() - 10);
            }
        }
        if let Some(h) = &r.downweighted_by_weight {
            let bins: Vec<String> = h
                .iter()
                .enumerate()
                .filter(|(_, c)| **c > 0)
                .map(|(j, c)| format!("{:.1}-{:.1}: {c}", j as f64 / 10.0, (j + 1) as f64 / 10.0))
                .collect();
            let _ = writeln!(o, "  down-weighted by weight: {}", bins.join(", "));
        }
    }
    let _ = writeln!(
        o,
        "Parameters (paper Table I layout; ± one standard error):"
    );
    // The iid figures are named only when asked for (otherwise they are
    // the long-standing default of independent samples).
    if let Some(why) = findings
        .iter()
        .find(|f| f.kind == fluxcal::FindingKind::StandardErrors)
    {
        let _ = writeln!(
            o,
            "  (standard errors: {})",
            crate::text::in_flag_words(&why.message)
        );
    } else if let Some(se) = report
        .se
        .as_ref()
        .filter(|s| s.method != SeMethod::Iid || args.se == SeMethod::Iid)
    {
        let _ = writeln!(o, "  ({})", se_words(se, report.n));
    }
    let _ = write!(
        o,
        "{}",
        format_params(&file.params, file.uncertainty.as_ref(), readings)
    );
    if let Some(d) = &report.drift {
        // A vector fit's stages (and so its static RMS) are vector RMS values.
        let (what, after) = match &cal.vector {
            Some(v) => ("vector RMS", v.rms.rms_vector_after),
            None => ("RMS", report.rms_after),
        };
        let _ = writeln!(
            o,
            "Covariate drifts (static fit {what} {:.4} {u} -> {:.4} {u} with drifts; ± one standard error):",
            d.static_rms, after
        );
        let _ = write!(
            o,
            "{}",
            crate::text::format_covariates(&d.covariates, readings)
        );
    }
    if let Some(unc) = &file.uncertainty {
        let n = unc.names.len();
        let mut strong = Vec::new();
        for i in 0..n {
            for j in i + 1..n {
                let r = unc.correlation[i][j];
                if r.abs() >= 0.5 {
                    strong.push((r, &unc.names[i], &unc.names[j]));
                }
            }
        }
        strong.sort_by(|a, b| b.0.abs().total_cmp(&a.0.abs()));
        if strong.is_empty() {
            let _ = writeln!(
                o,
                "Correlations: none with |r| >= 0.5 (full matrix in the file and --json)"
            );
        } else {
            let _ = writeln!(
                o,
                "Correlations with |r| >= 0.5 (full matrix in the file and --json):"
            );
            for (r, a, b) in strong.iter().take(12) {
                let _ = writeln!(o, "  {a:<6} {b:<6} {r:+.3}");
            }
            if strong.len() > 12 {
                let _ = writeln!(o, "  ... {} more", strong.len() - 12);
            }
        }
    }
    if let Some(out) = &args.output {
        let _ = writeln!(o, "wrote {}", out.display());
    }
    o
}

/// Which standard errors a report carries, in words.
fn se_words(se: &fluxcal::calibrate::uncertainty::SeSummary, n: usize) -> String {
    let rho = se.residual_correlation;
    match se.method {
        SeMethod::Hac => format!(
            "standard errors: HAC sandwich (Newey-West, {} lags): residuals correlate at {rho:.4} between neighbours, worth {:.0} independent samples of {n}; --se iid for the independent-noise figures",
            se.lags.unwrap_or(1),
            se.effective_samples
        ),
        SeMethod::Jackknife => format!(
            "standard errors: delete-one-block jackknife over {} contiguous blocks: residuals correlate at {rho:.4} between neighbours, worth {:.0} independent samples of {n}; --se iid for the independent-noise figures",
            se.blocks.unwrap_or(0),
            se.effective_samples
        ),
        _ => format!(
            "standard errors: independent residuals (iid); residuals correlate at {rho:.4} between neighbours"
        ),
    }
}

/// How the folds were split, in words: which split and, when fluxcal chose
/// it, why.
fn split_words(split: Split, seed: u64, rho: Option<f64>) -> String {
    let what = match split {
        Split::Blocks => "contiguous blocks".to_string(),
        _ => format!("shuffled, seed {seed}"),
    };
    match rho {
        Some(r) if split == Split::Blocks => format!(
            "{what}: a time series, neighbouring readings correlate at {r:.4}; --cv-shuffle for independent samples"
        ),
        Some(r) => format!("{what}; neighbouring readings correlate at {r:.4}"),
        None => what,
    }
}
