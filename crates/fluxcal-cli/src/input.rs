//! How the samples of `fit` and `eval` are read: columns, reference (a
//! column, a constant or the World Magnetic Model), units, and the optional
//! averaging of still positions.

use crate::args::{CovariateColumns, ReferenceColumn, VectorColumns};
use anyhow::{Context, Result};
use clap::Args;
use fluxcal::csv::prep::{self, Prepared, StationaryOptions};
use fluxcal::csv::{self, Columns, NamedColumn, ReadOptions};
use fluxcal::format::CalibrationFile;
use fluxcal::model::covariate::CovariateKind;
use fluxcal::reference::{self, FieldModel, FieldValue, ReferenceSource, Site, Unit};
use fluxcal::{Observer, Samples};
use std::path::Path;

/// Options that say how to read the samples.
#[derive(Debug, Clone, Args)]
pub struct InputArgs {
    #[command(flatten)]
    pub vector: VectorColumns,
    #[command(flatten)]
    pub reference: ReferenceColumn,
    /// A constant field magnitude instead of a reference column: 1 for a
    /// unit sphere when the magnitude is unknown (the RMS figures are then
    /// fractions of the field, unit F), or a value measured on site, in
    /// --units or with its unit (48500, 48.5uT).
    #[arg(long, value_name = "VALUE[UNIT]", conflicts_with = "wmm", value_parser = parse_field, allow_hyphen_values = true)]
    pub field: Option<FieldValue>,
    /// Reference magnitude from the World Magnetic Model at a site and date
    /// (WGS 84 degrees, metres above the ellipsoid), e.g.
    /// 52.51,13.32,50,2026-06-01. It is in --units when that is a physical
    /// unit, in nT for counts.
    #[arg(long, value_name = "LAT,LON,ALT_M,DATE", value_parser = parse_site, allow_hyphen_values = true)]
    pub wmm: Option<Site>,
    /// Reference magnitude from a geomagnetic field model at a site and
    /// date, as --wmm (WGS 84 degrees, metres above the ellipsoid), e.g.
    /// 28.48,-89.052,0,2003-06-14; the model is --field-model's. In --units
    /// when that is a physical unit, in nT for counts.
    #[arg(long, value_name = "LAT,LON,ALT_M,DATE", value_parser = parse_geomag, allow_hyphen_values = true, conflicts_with_all = ["field", "wmm", "reference", "ref_cols"])]
    pub geomag: Option<Site>,
    /// The field model of --geomag: auto chooses by date (the World Magnetic
    /// Model for 2020-01-01 to 2029-12-31, IGRF-14 for the other dates from
    /// 1900-01-01 to 2030-01-01), wmm or igrf ask for one [default: auto]
    #[arg(long, value_name = "auto|wmm|igrf", requires = "geomag", value_parser = parse_field_model)]
    pub field_model: Option<FieldModel>,
    /// Unit of the raw readings (nT, uT, mG, G, counts): stored in the
    /// calibration file, and magnitudes implausible for it are warned about
    /// [default: the calibration file's for eval/report, else nT].
    #[arg(long, value_parser = parse_units)]
    pub units: Option<String>,
    /// Skip malformed rows instead of stopping at the first.
    #[arg(long)]
    pub skip_bad: bool,
    /// Ignore the first N lines of the input (a logger's preamble): line
    /// N+1 is the header. Messages keep the file's line numbers [default:
    /// the calibration file's for eval/report, else 0].
    #[arg(long, value_name = "N", value_parser = crate::args::parse_u64)]
    pub skip_lines: Option<u64>,
    /// Average all samples with the same label in this column (one sample
    /// per position, the paper's symmetric strategy); positions that were not
    /// still are dropped.
    #[arg(long, value_name = "COLUMN", conflicts_with = "detect_stationary")]
    pub average_by: Option<String>,
    /// Find the still segments of a raw stream (rotation stops between
    /// positions) and average each; segments that were not still are dropped.
    #[arg(long)]
    pub detect_stationary: bool,
    /// Window of --detect-stationary, in samples (20 = 1 s at 20 Hz)
    ///
    /// [default: 20]
    // An Option, so that a window given without --detect-stationary (where
    // it would do nothing) is refused even when it equals the default.
    #[arg(long, value_name = "SAMPLES", value_parser = crate::args::parse_positive_count)]
    pub still_window: Option<usize>,
    /// Largest spread (RMS distance from the mean, input units) of a still
    /// window or position; default: from the data (3 × the lower quartile of
    /// the windows' spreads, or 5 × the median spread of the labelled positions).
    #[arg(long, value_name = "VALUE")]
    pub still_threshold: Option<f64>,
    /// Shortest still segment kept by --detect-stationary, in samples
    ///
    /// [default: 40]
    #[arg(long, value_name = "SAMPLES", value_parser = crate::args::parse_positive_count)]
    pub min_still: Option<usize>,
    /// A vector reference: the true field vector of every row in these
    /// three columns (a coil facility's field or a reference vector
    /// magnetometer), in the reference's own frame and in the unit the
    /// calibrated output should have (the same unit as a scalar reference).
    /// `fit` then also fits the rotation from the sensor's orthogonalised
    /// frame to that frame (roll, pitch, yaw) by minimising |R B - B_ref|,
    /// and reports the vector RMS; the scalar reference is |B_ref|, so no
    /// --ref-col is needed. `eval` reports the vector RMS too.
    #[arg(long = "ref-cols", value_name = "BX,BY,BZ", value_parser = crate::args::parse_three, conflicts_with_all = ["reference", "average_by", "detect_stationary"])]
    pub ref_cols: Option<[String; 3]>,
    /// The options [`InputArgs::adopt`] took from a calibration file's
    /// layout (`--cols`, `--ref-col`, `--ref-cols`), so that messages name
    /// the file's layout, not a flag the user did not give.
    #[arg(skip)]
    pub adopted: Vec<&'static str>,
}

/// How messages name a column that came from a calibration file's layout
/// instead of the flag `flag`.
fn from_layout(flag: &'static str) -> &'static str {
    match flag {
        "--cols" => "the calibration file's layout.columns (--cols)",
        "--ref-col" => "the calibration file's layout.reference_column (--ref-col)",
        "--ref-cols" => "the calibration file's layout.reference_columns (--ref-cols)",
        other => other,
    }
}

fn parse_units(s: &str) -> Result<String, String> {
    s.parse::<Unit>()
        .map(|u| u.name().to_string())
        .map_err(|e| e.to_string())
}

fn parse_field(s: &str) -> Result<FieldValue, String> {
    s.parse::<FieldValue>().map_err(|e| e.to_string())
}

fn parse_site(s: &str) -> Result<Site, String> {
    s.parse::<Site>().map_err(|e| e.to_string())
}

fn parse_geomag(s: &str) -> Result<Site, String> {
    Site::parse_option(s, "geomag").map_err(|e| e.to_string())
}

fn parse_field_model(s: &str) -> Result<FieldModel, String> {
    s.parse::<FieldModel>().map_err(|e| e.to_string())
}

impl InputArgs {
    /// The stated unit of the raw readings.
    pub fn unit(&self) -> Unit {
        // `units` went through `parse_units`, so it always parses.
        self.units
            .as_deref()
            .map_or(Unit::Nanotesla, |u| u.parse().unwrap_or(Unit::Counts))
    }

    /// The name of the readings' unit (`nT` unless --units says otherwise).
    pub fn units_name(&self) -> String {
        self.unit().name().to_string()
    }

    /// Uses `units` (the calibration file's) when --units was not given.
    pub fn default_units(&mut self, units: &str) {
        if self.units.is_none() && units.parse::<Unit>().is_ok() {
            self.units = Some(units.to_string());
        }
    }

    /// Where the reference magnitude comes from.
    pub fn reference_source(&self) -> ReferenceSource {
        match (&self.field, self.model_site()) {
            (Some(f), _) => ReferenceSource::Field(*f),
            (None, Some(_)) => ReferenceSource::Wmm,
            _ => ReferenceSource::Column,
        }
    }

    /// The site of a model field, from --wmm or --geomag.
    fn model_site(&self) -> Option<&Site> {
        self.wmm.as_ref().or(self.geomag.as_ref())
    }

    /// The unit of the reference, the calibrated output and every RMS
    /// (`fluxcal::reference` documents the rule).
    pub fn reference_unit(&self) -> String {
        self.reference_source().unit(self.unit())
    }

    /// Lines before the header to ignore (0 unless given).
    pub fn skip_lines(&self) -> u64 {
        self.skip_lines.unwrap_or(0)
    }

    /// Takes what the options leave unsaid from a calibration file: its
    /// recorded input layout (vector columns, reference, preamble lines)
    /// and the unit of its readings. Options given on the command line
    /// win; the reference is taken only when none of --ref-col, --field,
    /// --wmm and --ref-cols is given (and a vector reference only without
    /// --average-by/--detect-stationary, which it cannot be combined with).
    pub fn adopt(&mut self, cal: &fluxcal::CalibrationFile) -> Result<()> {
        self.default_units(&cal.units);
        let Some(layout) = &cal.layout else {
            return Ok(());
        };
        if self.vector.vector.is_none() {
            self.vector.vector = Some(layout.columns.clone());
            self.adopted.push("--cols");
        }
        if self.skip_lines.is_none() {
            self.skip_lines = Some(layout.skip_lines);
        }
        let given = self.reference.reference.is_some()
            || self.field.is_some()
            || self.model_site().is_some()
            || self.ref_cols.is_some();
        if !given {
            if let Some(c) = &layout.reference_column {
                self.reference.reference = Some(c.clone());
                self.adopted.push("--ref-col");
            } else if let Some(f) = layout.field {
                // Recorded in the reference's unit (the unit sphere is no
                // unit name: a bare value).
                self.field = Some(FieldValue {
                    value: f,
                    unit: cal.reference_units().parse().ok(),
                });
            } else if let Some(w) = &layout.wmm {
                // A bad site in the file is the file's fault (exit 1), not
                // an option's: the message names neither --wmm nor a usage.
                let bad = |e: fluxcal::Error| {
                    let why = match e {
                        fluxcal::Error::InvalidOption { message, .. } => message,
                        other => other.to_string(),
                    };
                    anyhow::anyhow!(
                        "the calibration file's layout.wmm '{}': {}; give the reference with --ref-col, --field or --wmm",
                        crate::text::short(w),
                        crate::text::short(&why)
                    )
                };
                let site = w.parse::<Site>().map_err(bad)?;
                // A model recorded by --geomag is asked for by name.
                match layout.field_model.as_deref().map(str::parse::<FieldModel>) {
                    Some(model) => {
                        let model = model.map_err(bad)?;
                        reference::model_field(&site, model).map_err(bad)?;
                        (self.geomag, self.field_model) = (Some(site), Some(model));
                    }
                    None => {
                        reference::wmm_field(&site).map_err(bad)?;
                        self.wmm = Some(site);
                    }
                }
            } else if let Some(r) = &layout.reference_columns {
                if self.average_by.is_none() && !self.detect_stationary {
                    self.ref_cols = Some(r.clone());
                    self.adopted.push("--ref-cols");
                }
            }
        }
        Ok(())
    }

    /// The input layout these options read (recorded in a calibration
    /// file by `fit`).
    pub fn layout(&self) -> fluxcal::format::InputLayout {
        let constant =
            self.field.is_some() || self.model_site().is_some() || self.ref_cols.is_some();
        fluxcal::format::InputLayout {
            columns: self.vector.get(),
            reference_column: (!constant).then(|| self.reference.get()),
            field: self
                .field
                .and_then(|f| ReferenceSource::Field(f).resolve(self.unit()).0),
            wmm: self.model_site().map(|s| {
                format!(
                    "{},{},{},{:04}-{:02}-{:02}",
                    s.latitude_deg, s.longitude_deg, s.altitude_m, s.year, s.month, s.day
                )
            }),
            field_model: self
                .geomag
                .map(|s| self.field_model.unwrap_or_default().resolve(&s).to_string()),
            reference_columns: self.ref_cols.clone(),
            skip_lines: self.skip_lines(),
        }
    }

    /// The constant reference, from --field, --wmm or --geomag (printing
    /// the model).
    fn constant_field(&self) -> Result<Option<f64>> {
        let ru = self.unit().reference_unit();
        let per = ru.nanotesla_per_unit().unwrap_or(1.0);
        if let Some(site) = &self.geomag {
            let m = reference::model_field(site, self.field_model.unwrap_or_default())?;
            eprintln!("fluxcal: reference {}", m.summary(site));
            return Ok(Some(self.in_reference_unit(m.f_nt / per)));
        }
        let Some(site) = &self.wmm else {
            return Ok(self.reference_source().resolve(self.unit()).0);
        };
        let w = reference::wmm_field(site)?;
        let f = w.f_nt / per;
        eprintln!(
            "fluxcal: reference {} (epoch {}.0) at {:.4}°, {:.4}°, {} m on {}: F = {:.1} nT ± {:.0} nT (1σ, the model's stated uncertainty of F); inclination {:.2}°, declination {:.2}°",
            w.model,
            w.epoch,
            site.latitude_deg,
            site.longitude_deg,
            site.altitude_m,
            w.date,
            w.f_nt,
            w.f_sigma_nt,
            w.inclination_deg,
            w.declination_deg
        );
        Ok(Some(self.in_reference_unit(f)))
    }

    /// Says in which unit the model's field `f` is (the unit rule of
    /// `fluxcal::reference`), and returns it.
    fn in_reference_unit(&self, f: f64) -> f64 {
        let ru = self.unit().reference_unit();
        if ru != Unit::Nanotesla {
            eprintln!("fluxcal: reference in {ru}: F = {f}");
        } else if self.unit() == Unit::Counts {
            eprintln!("fluxcal: raw readings in counts: the calibrated output will be in nT");
        }
        f
    }

    /// Says which reference wins when a constant field (--field, --wmm) is
    /// given for a file that also has the reference column (a file on
    /// standard input is not reopened to look).
    fn note_constant_field(&self, path: &Path, field: Option<f64>) {
        let Some(f) = field else { return };
        if path.as_os_str() == csv::STDIO {
            return;
        }
        let col = &self.reference.get();
        let has = csv::CsvInput::open_skipping(path, self.skip_lines())
            .is_ok_and(|input| input.header_names().iter().any(|h| h == col));
        if has {
            let from = if self.field.is_some() {
                "--field"
            } else if self.geomag.is_some() {
                "--geomag"
            } else {
                "--wmm"
            };
            eprintln!(
                "fluxcal: note: the reference is the constant {} from {from}; the file's column '{}' is ignored (--ref-col NAME without {from} uses a column)",
                crate::text::short_number(f),
                crate::text::short(col)
            );
        }
    }

    /// The window of --detect-stationary.
    fn window(&self) -> usize {
        self.still_window
            .unwrap_or(StationaryOptions::default().window)
    }

    /// The columns these options read, each with the flag that names it
    /// (the reference column only when it is read: not with --field,
    /// --wmm or --ref-cols).
    pub fn named_columns(&self) -> Vec<(&'static str, &str)> {
        let label = |flag: &'static str| {
            if self.adopted.contains(&flag) {
                from_layout(flag)
            } else {
                flag
            }
        };
        let mut named: Vec<(&'static str, &str)> = self
            .vector
            .names()
            .into_iter()
            .map(|c| (label("--cols"), c))
            .collect();
        match &self.ref_cols {
            Some(cols) => named.extend(cols.iter().map(|c| (label("--ref-cols"), c.as_str()))),
            None if self.field.is_none() && self.model_site().is_none() => {
                named.push((label("--ref-col"), self.reference.name()))
            }
            None => {}
        }
        if let Some(label) = &self.average_by {
            named.push(("--average-by", label.as_str()));
        }
        named
    }

    /// Refuses, before anything is read, options that contradict each
    /// other or would have no effect, and a column named twice among these
    /// options and `more` (the caller's other columns, e.g. covariates).
    pub fn validate(&self, more: &[(&'static str, &str)]) -> Result<()> {
        let usage = |m: String| Err(crate::args::Usage(m).into());
        fluxcal::request::ReferenceRequest {
            field: self.field.is_some() || self.wmm.is_some(),
            vector: self.ref_cols.is_some(),
        }
        .check()?;
        let prepares = self.detect_stationary || self.average_by.is_some();
        if self.still_threshold.is_some() && !prepares {
            return usage(
                "--still-threshold has no effect without --detect-stationary or --average-by"
                    .into(),
            );
        }
        for (flag, given) in [
            ("--still-window", self.still_window.is_some()),
            ("--min-still", self.min_still.is_some()),
        ] {
            if given && !self.detect_stationary {
                let why = if self.average_by.is_some() {
                    " (--average-by averages whole labelled positions)"
                } else {
                    ""
                };
                return usage(format!(
                    "{flag} has no effect without --detect-stationary{why}"
                ));
            }
        }
        if let Some(t) = self.still_threshold {
            if !(t > 0.0 && t.is_finite()) {
                return usage(format!(
                    "--still-threshold must be a positive number, got {t}"
                ));
            }
        }
        for (flag, name) in [
            ("--ref-col", self.reference.reference.as_ref()),
            ("--average-by", self.average_by.as_ref()),
        ] {
            if name.is_some_and(|n| n.trim().is_empty()) {
                return usage(format!("{flag} needs a column name, not an empty one"));
            }
        }
        let mut named = self.named_columns();
        named.extend_from_slice(more);
        if let Some((flag, _)) = named.iter().find(|(_, c)| c.trim().is_empty()) {
            return usage(format!("{flag} needs a column name, not an empty one"));
        }
        crate::args::distinct_columns(&named)?;
        Ok(())
    }

    /// Reads the samples of `path` in one pass, with the covariate columns
    /// `covariates` names and, with `--ref-cols`, the reference vectors
    /// (whose magnitudes are then the scalar reference); warns about
    /// skipped rows and implausible units, and averages positions when
    /// asked (not with covariates or reference vectors).
    pub fn load(
        &self,
        path: &Path,
        covariates: &[(CovariateKind, NamedColumn)],
    ) -> Result<Samples> {
        self.validate(&[])?;
        let reference_column = self.reference.get();
        if let Some(c) = self.vector.get().iter().find(|c| **c == reference_column) {
            if self.field.is_none() && self.model_site().is_none() && self.ref_cols.is_none() {
                return Err(crate::args::Usage(format!(
                    "column '{c}' is named both as a vector component (--cols) and as the reference (--ref-col)"
                ))
                .into());
            }
        }
        if let Some(c) = self
            .ref_cols
            .iter()
            .flatten()
            .find(|c| self.vector.get().contains(c))
        {
            return Err(crate::args::Usage(format!(
                "column '{}' is named both as a vector component (--cols) and as a reference component (--ref-cols)",
                crate::text::short(c)
            ))
            .into());
        }
        if !covariates.is_empty() && (self.average_by.is_some() || self.detect_stationary) {
            return Err(crate::args::Usage("covariate columns (--temp-col/--time-col or the calibration file's) cannot be combined with --average-by or --detect-stationary yet".into()).into());
        }
        // With reference vectors the scalar reference is their magnitude
        // (the reader's rule when no column or constant is named).
        let field = match self.ref_cols {
            Some(_) => None,
            None => self.constant_field()?,
        };
        let covariate = |kind| {
            covariates
                .iter()
                .find(|(k, _)| *k == kind)
                .map(|(_, c)| c.clone())
        };
        let columns = Columns {
            vector: self.vector.get(),
            reference: (field.is_none() && self.ref_cols.is_none()).then_some(reference_column),
            temperature: covariate(CovariateKind::Temperature),
            time: covariate(CovariateKind::Time),
            reference_vector: self.ref_cols.clone(),
        };
        let options = ReadOptions {
            columns,
            field,
            skip_bad: self.skip_bad,
            skip_lines: self.skip_lines(),
            ..ReadOptions::default()
        };
        let (table, labels) = match &self.average_by {
            Some(col) => {
                let (t, l) = prep::read_labelled(path, &options, col)?;
                (t, Some(l))
            }
            None => {
                // A bar on stderr for large inputs when it is a terminal.
                let bar = crate::output::progress_bar(path);
                let options = ReadOptions {
                    progress: bar
                        .clone()
                        .map(|bar| Observer::new(move |bytes: &u64| bar.set_position(*bytes))),
                    ..options
                };
                let table = csv::read_samples(path, &options);
                if let Some(bar) = bar {
                    bar.finish_and_clear();
                }
                (table?, None)
            }
        };
        crate::output::report_skipped_of(&table.skipped, table.skipped_rows);
        self.note_constant_field(path, field);
        for w in reference::check_units(self.unit(), &table.m, &table.f, field.is_none()) {
            eprintln!("fluxcal: warning: {}", crate::text::in_flag_words(&w));
        }
        let prepared = if let Some(labels) = labels {
            let p = prep::average_by_label(&table, &labels, self.still_threshold)
                .with_context(|| format!("averaging {} by its labels", path.display()))?;
            Some(p)
        } else if self.detect_stationary {
            let p = prep::detect_stationary(
                &table,
                &StationaryOptions {
                    window: self.window(),
                    threshold: self.still_threshold,
                    min_samples: self
                        .min_still
                        .unwrap_or(StationaryOptions::default().min_samples),
                },
            )
            .with_context(|| format!("finding the still segments of {}", path.display()))?;
            Some(p)
        } else {
            None
        };
        match prepared {
            Some(p) => {
                self.print_segments(&p, table.m.len());
                Ok(p.samples)
            }
            None => Ok(table),
        }
    }

    /// The segment report, on standard error (standard output may be JSON).
    fn print_segments(&self, p: &Prepared, raw: usize) {
        const MAX_ROWS: usize = 100;
        let u = self.units_name();
        let what = match &self.average_by {
            Some(col) => format!("positions labelled by column '{col}'"),
            None => format!("still segments (window {} samples)", self.window()),
        };
        let how = if p.threshold_auto {
            match &self.average_by {
                Some(_) => format!("{} × the median spread", prep::LABEL_THRESHOLD_FACTOR),
                None => format!(
                    "{} × the lower quartile of the windows' spreads",
                    prep::STILL_THRESHOLD_FACTOR
                ),
            }
        } else {
            "--still-threshold".to_string()
        };
        eprintln!(
            "fluxcal: {} {what} in {raw} samples; stillness threshold {:.6} {u} ({how}): {} kept, {} dropped",
            p.segments.len(),
            p.threshold,
            p.kept(),
            p.segments.len() - p.kept()
        );
        if p.unlabelled > 0 {
            eprintln!(
                "fluxcal: {} samples with an empty label belong to no position and were left out",
                p.unlabelled
            );
        }
        let share = p.kept_samples() as f64 / raw.max(1) as f64;
        if self.average_by.is_none() && share < 0.25 {
            eprintln!(
                "fluxcal: warning: only {:.1} % of the samples lie in kept still segments: --detect-stationary expects a stop-and-go log (the sensor held still at each position); for continuous rotation fit the raw samples instead",
                100.0 * share
            );
        }
        eprintln!(
            "  {:>4}  {:<12} {:>17}  {:>8}  {:>14}  status",
            "#", "label", "lines", "samples", "spread"
        );
        for (i, s) in p.segments.iter().enumerate() {
            if i == MAX_ROWS {
                eprintln!(
                    "  ... {} more segments ({} of them dropped)",
                    p.segments.len() - MAX_ROWS,
                    p.segments[MAX_ROWS..].iter().filter(|s| !s.kept).count()
                );
                break;
            }
            eprintln!(
                "  {:>4}  {:<12} {:>17}  {:>8}  {:>14}  {}",
                i + 1,
                s.label.as_deref().unwrap_or("-"),
                format!("{}-{}", s.first_line, s.last_line),
                s.n,
                format!("{:.4} {u}", s.spread),
                crate::text::in_flag_words(s.reason.as_deref().unwrap_or("kept"))
            );
        }
    }
}

/// Reads the calibration file of `eval`/`report` (refused when it is the
/// input file), takes from it what the options leave unsaid (columns,
/// reference, preamble, the readings' unit), checks the options against
/// it, and returns it with the unit of its RMS figures.
pub fn open_calibration(
    calibration: &std::path::Path,
    input: &std::path::Path,
    input_args: &mut crate::input::InputArgs,
    covariates: &CovariateColumns,
) -> Result<(CalibrationFile, String)> {
    fluxcal::csv::ensure_distinct_all(&[], &[calibration, input])?;
    let cal = CalibrationFile::read(calibration)?;
    input_args.adopt(&cal)?;
    let covariate_columns = covariates.named_with(cal.covariates.as_deref());
    input_args.validate(
        &covariate_columns
            .iter()
            .map(|(f, c)| (*f, c.as_str()))
            .collect::<Vec<_>>(),
    )?;
    covariates.check_used(cal.covariates.as_deref(), calibration)?;
    let ru = input_args.reference_unit();
    Ok((cal, ru))
}
