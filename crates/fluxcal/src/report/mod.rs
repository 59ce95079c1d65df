//! `fluxcal report`: plots and one self-contained HTML page that show how
//! good a calibration is on a data set.
//!
//! The plots are SVG drawn with plotters ([`crate::report::plot`]):
//!
//! - **Scalar error per sample**, before (`|m_k| - F_k`) and after
//!   (`|B(m_k)| - F_k`, paper eq. 7) calibration, as the paper's Figs. 4–7.
//! - **Residual histogram** after calibration with the normal density of the
//!   same RMS (eq. 8) over it: heavy tails mean outliers.
//! - **Residual against each axis's raw reading**: a curve left over here is
//!   scale-factor nonlinearity the model does not hold (paper eq. 6).
//! - **Directions on the sphere**: the calibrated field directions in the
//!   sensor frame, upper and lower hemisphere in Lambert's azimuthal
//!   equal-area projection (`r = √(2(1 - |u_z|))`), so that equal areas of
//!   the sphere look equal: gaps are orientations the data never visited.
//!
//! The HTML page holds the SVG inline (no external file, script or font) and
//! the tables: summary, parameters with standard errors, correlations,
//! coverage, the `auto` comparison and the down-weighted/rejected samples
//! stored in the calibration file.

pub mod plot;

use crate::calibrate::coverage::{self, Coverage};
use crate::error::Result;
use crate::format::CalibrationFile;
use crate::model::metrics;
use crate::model::norm;
use crate::report::plot::{
    plot_directions, plot_histogram_noted, plot_residual_vs_axis, scalar_error_svg, ScalarErrors,
    MAX_POINTS,
};
use std::fmt::Write;

/// One plot: a file name and its SVG text.
#[derive(Debug, Clone, PartialEq)]
pub struct Plot {
    /// File name, e.g. `error_per_sample.svg`.
    pub file: String,
    /// Title shown above it in the page.
    pub title: String,
    /// The SVG document.
    pub svg: String,
}

/// A report: the plots and the HTML page that embeds them.
#[derive(Debug, Clone, PartialEq)]
pub struct Report {
    /// The SVG plots.
    pub plots: Vec<Plot>,
    /// The self-contained HTML page.
    pub html: String,
    /// Eq. 8 RMS before calibration on the data, reference units.
    pub rms_before: f64,
    /// Eq. 8 RMS after calibration on the data, reference units.
    pub rms_after: f64,
    /// Coverage of the data for the calibration's model.
    pub coverage: Coverage,
}

/// Escapes text for HTML.
pub fn escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            _ => out.push(c),
        }
    }
    out
}

fn fmt_opt(v: Option<f64>, digits: usize) -> String {
    v.map_or("–".into(), |x| format!("{x:.digits$}"))
}

/// Builds the report of calibration `cal` on samples `m`, `f` (named `input`
/// in the page).
///
/// ```
/// use fluxcal::sim::simulate::{mag3300_params, rng, synthesize_random};
/// use fluxcal::{calibrate, CalibrateOptions, CalibrationFile, ModelChoice, ModelSpec};
///
/// let data = synthesize_random(&mag3300_params(), 500, 49_000.0, 1.0, &mut rng(2));
/// let cal = calibrate(&data, &CalibrateOptions::new(ModelChoice::Fixed(ModelSpec::LINEAR)))?;
/// let file = CalibrationFile::from_calibration(&cal, "nT", None);
/// let report = fluxcal::report::build(&file, &data.m, &data.f, "simulated")?;
/// assert!(report.html.contains("<svg") && report.rms_after < report.rms_before);
/// # Ok::<(), fluxcal::Error>(())
/// ```
pub fn build(cal: &CalibrationFile, m: &[[f64; 3]], f: &[f64], input: &str) -> Result<Report> {
    let spec = cal.spec()?;
    let units = cal.units.as_str();
    let ap = cal.params.applier();
    // The RMS figures stream over all samples; the plots use the thinned
    // series (above MAX_POINTS every k-th sample): no per-sample vector of
    // the whole table is made.
    // Summed in sample order (the same bits as over a vector of them).
    let rms_before = metrics::rms_eq8(m.iter().zip(f).map(|(x, fk)| norm(*x) - fk));
    let rms_after = metrics::rms_eq8(m.iter().zip(f).map(|(x, fk)| ap.magnitude(*x) - fk));
    let cov = coverage::assess(m, f, spec);
    let step = m.len().div_ceil(MAX_POINTS).max(1);
    let shown: Vec<usize> = (0..m.len()).step_by(step).collect();
    let before: Vec<f64> = shown.iter().map(|&i| norm(m[i]) - f[i]).collect();
    let after: Vec<f64> = shown.iter().map(|&i| ap.magnitude(m[i]) - f[i]).collect();
    let m_shown: Vec<[f64; 3]> = shown.iter().map(|&i| m[i]).collect();
    let dirs: Vec<[f64; 3]> = m_shown
        .iter()
        .filter_map(|x| {
            let b = ap.apply(*x);
            let r = norm(b);
            (r > 0.0 && r.is_finite()).then(|| b.map(|c| c / r))
        })
        .collect();
    let title = if step > 1 {
        format!(
            "Scalar error per measurement (every {} of {}; RMS over the shown ones)",
            coverage::ordinal(step),
            m.len()
        )
    } else {
        "Scalar error per measurement".to_string()
    };
    let histogram_note = if step > 1 {
        format!(" (every {} of {})", coverage::ordinal(step), m.len())
    } else {
        String::new()
    };
    let after_label = format!("after {} calibration", cal.model);
    let plots = vec![
        Plot {
            file: "error_per_sample.svg".into(),
            title: "Scalar error per sample, before and after calibration".into(),
            svg: scalar_error_svg(&ScalarErrors {
                title: &title,
                before: &before,
                after: &after,
                after_label: &after_label,
                unit: units,
            })?,
        },
        Plot {
            file: "residual_histogram.svg".into(),
            title: "Residual histogram".into(),
            svg: plot_histogram_noted(&after, units, &histogram_note)?,
        },
        Plot {
            file: "residual_vs_axis.svg".into(),
            title: "Residual against each axis's reading (a curve = unmodelled nonlinearity)"
                .into(),
            svg: plot_residual_vs_axis(&m_shown, &after, units)?,
        },
        Plot {
            file: "directions.svg".into(),
            title: "Sampled field directions on the sphere".into(),
            svg: plot_directions(
                &dirs,
                &format!(
                    "Field directions in the sensor frame (equal-area): {} of {} cells hit, within {:.1}° of one plane, cap {:.0}°",
                    cov.cells_hit, cov.cells, cov.plane_deg, cov.cap_deg
                ),
            )?,
        },
    ];
    let html = html_page(cal, input, m.len(), rms_before, rms_after, &cov, &plots);
    Ok(Report {
        plots,
        html,
        rms_before,
        rms_after,
        coverage: cov,
    })
}

const STYLE: &str = "body{font-family:sans-serif;margin:24px;max-width:1240px;color:#222}\
h1{font-size:22px}h2{font-size:18px;margin-top:28px;border-bottom:1px solid #ccc}\
table{border-collapse:collapse;margin:8px 0}td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}\
th{background:#f0f0f0}td.l,th.l{text-align:left}.poor{color:#b00;font-weight:bold}.marginal{color:#a60}\
.good{color:#070}figure{margin:12px 0}figcaption{font-weight:bold;margin-bottom:4px}svg{max-width:100%;height:auto}\
table.corr td{padding:2px 4px;font-size:12px}";

fn html_page(
    cal: &CalibrationFile,
    input: &str,
    n: usize,
    rms_before: f64,
    rms_after: f64,
    cov: &Coverage,
    plots: &[Plot],
) -> String {
    let u = escape(&cal.units);
    let mut h = String::new();
    let _ = write!(
        h,
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>fluxcal report: {}</title>\n<style>{STYLE}</style>\n</head>\n<body>\n<h1>fluxcal calibration report</h1>\n",
        escape(input)
    );
    let fit = cal.fit.as_ref();
    let _ = write!(
        h,
        "<h2>Summary</h2>\n<table>\n<tr><th class=\"l\">model</th><td class=\"l\">{} ({} parameters)</td></tr>\n<tr><th class=\"l\">data</th><td class=\"l\">{} ({n} samples)</td></tr>\n<tr><th class=\"l\">RMS before calibration (eq. 8, |m| − F)</th><td>{rms_before:.4} {u}</td></tr>\n<tr><th class=\"l\">RMS after calibration (eq. 8, |B| − F)</th><td>{rms_after:.4} {u}</td></tr>\n",
        escape(&cal.model),
        cal.spec().map(|s| s.n_params()).unwrap_or(0),
        escape(input),
    );
    if let Some(fs) = fit {
        let _ = write!(
            h,
            "<tr><th class=\"l\">fitted to</th><td class=\"l\">{} ({} samples)</td></tr>\n<tr><th class=\"l\">in-sample RMS at fit time</th><td>{:.4} {u}</td></tr>\n",
            escape(fs.input.as_deref().unwrap_or("?")),
            fs.n,
            fs.rms_after
        );
        if let Some(cv) = &fs.cv {
            let _ = writeln!(
                h,
                "<tr><th class=\"l\">{}-fold cross-validated RMS (seed {})</th><td>{:.4} ± {:.4} {u}</td></tr>",
                cv.folds, cv.seed, cv.rms, cv.std_error
            );
        }
        let _ = writeln!(
            h,
            "<tr><th class=\"l\">termination</th><td class=\"l\">{} after {} iterations</td></tr>",
            escape(&fs.termination.to_string()),
            fs.iterations
        );
    }
    h.push_str("</table>\n");

    h.push_str("<h2>Plots</h2>\n");
    for pl in plots {
        let svg = pl.svg.trim_start_matches(|c: char| c != '<').trim_start();
        let _ = write!(
            h,
            "<figure id=\"{}\">\n<figcaption>{}</figcaption>\n{}\n</figure>\n",
            escape(pl.file.trim_end_matches(".svg")),
            escape(&pl.title),
            svg
        );
    }
    // Coverage.
    let level = |l: coverage::Level| match l {
        coverage::Level::Good => ("good", "good"),
        coverage::Level::Marginal => ("marginal", "marginal"),
        coverage::Level::Poor => ("poor", "poor"),
    };
    let (cls, word) = level(cov.level);
    let _ = write!(
        h,
        "<h2>Orientation coverage of this data</h2>\n<p>Level: <span class=\"{cls}\">{word}</span></p>\n<table>\n<tr><th class=\"l\">samples within this angle of one plane (90° = full sphere)</th><td>{:.1}°</td></tr>\n<tr><th class=\"l\">direction scatter eigenvalues (1/3 each = uniform)</th><td>{:.3}, {:.3}, {:.3}</td></tr>\n<tr><th class=\"l\">cap: largest angle from the mean direction</th><td>{:.0}°</td></tr>\n<tr><th class=\"l\">equal-area cells hit</th><td>{} of {}</td></tr>\n<tr><th class=\"l\">scaled Jacobian condition number</th><td>{}</td></tr>\n</table>\n",
        cov.plane_deg,
        cov.eigenvalues[0],
        cov.eigenvalues[1],
        cov.eigenvalues[2],
        cov.cap_deg,
        cov.cells_hit,
        cov.cells,
        cov.condition
            .map(|c| format!("{c:.3e} (weakest: {})", escape(cov.weakest.as_deref().unwrap_or("?"))))
            .unwrap_or_else(|| "–".into())
    );
    if !cov.findings.is_empty() {
        h.push_str("<ul>\n");
        for fd in &cov.findings {
            let (cls, word) = level(fd.level);
            let _ = writeln!(
                h,
                "<li><span class=\"{cls}\">{word}</span>: {}</li>",
                escape(&fd.message)
            );
        }
        h.push_str("</ul>\n");
    }

    // Parameters.
    let p = &cal.params;
    let unc = cal.uncertainty.as_ref();
    let _ = writeln!(h, "<h2>Parameters (paper Table I layout)</h2>");
    // Which standard errors (absent: the iid ones).
    if let Some(d) = unc.and_then(|u| u.dependence.as_ref()) {
        let how = match (d.lags, d.blocks) {
            (Some(l), _) => format!("HAC sandwich (Newey–West, {l} lags)"),
            (_, Some(b)) => format!("delete-one-block jackknife over {b} contiguous blocks"),
            _ => d.method.to_string(),
        };
        let _ = writeln!(
            h,
            "<p>Standard errors and correlations: {how}; the residuals correlate at {:.4} between neighbours, worth {:.0} independent samples (the independent-noise figures are in the file's <code>uncertainty.dependence.iid_std_errors</code>).</p>",
            d.residual_correlation, d.effective_samples
        );
    }
    let _ = write!(
        h,
        "<table>\n<tr><th class=\"l\">parameter</th><th>value</th><th>standard error</th><th class=\"l\">unit</th></tr>\n"
    );
    let mut row = |name: String, v: f64, se: Option<f64>, unit: String| {
        let _ = writeln!(
            h,
            "<tr><td class=\"l\">{name}</td><td>{v:.6e}</td><td>{}</td><td class=\"l\">{unit}</td></tr>",
            se.map_or("–".into(), |e| format!("{e:.3e}"))
        );
    };
    for (i, axis) in ["x", "y", "z"].iter().enumerate() {
        for (k, v) in p.k[i].iter().enumerate() {
            let unit = if k == 0 {
                "1".to_string()
            } else {
                format!("{u}<sup>−{k}</sup>")
            };
            row(
                format!("k{axis}{k}"),
                *v,
                unc.and_then(|x| x.k[i].get(k).copied()),
                unit,
            );
        }
    }
    for (name, v, se) in [
        ("α", p.alpha_deg, unc.and_then(|x| x.alpha_deg)),
        ("β", p.beta_deg, unc.and_then(|x| x.beta_deg)),
        ("γ", p.gamma_deg, unc.and_then(|x| x.gamma_deg)),
    ] {
        row(name.into(), v, se, "degrees".into());
    }
    for i in 0..3 {
        row(
            format!("Er{}", i + 1),
            p.offset[i],
            unc.map(|x| x.offset[i]),
            u.clone(),
        );
    }
    h.push_str("</table>\n");

    if let Some(unc) = unc {
        h.push_str(
            "<h2>Correlations of the parameters</h2>\n<table class=\"corr\">\n<tr><th></th>",
        );
        for nme in &unc.names {
            let _ = write!(h, "<th>{}</th>", escape(nme));
        }
        h.push_str("</tr>\n");
        for (i, nme) in unc.names.iter().enumerate() {
            let _ = write!(h, "<tr><th>{}</th>", escape(nme));
            for r in &unc.correlation[i] {
                // Shade by |r|: white at 0, saturated at 1.
                let a = r.abs().min(1.0);
                let (cr, cg, cb) = if *r >= 0.0 {
                    (255.0 - 120.0 * a, 255.0 - 120.0 * a, 255.0)
                } else {
                    (255.0, 255.0 - 120.0 * a, 255.0 - 120.0 * a)
                };
                let _ = write!(
                    h,
                    "<td style=\"background:rgb({},{},{})\">{r:+.2}</td>",
                    cr as u8, cg as u8, cb as u8
                );
            }
            h.push_str("</tr>\n");
        }
        h.push_str("</table>\n");
    }

    if let Some(sel) = fit.and_then(|f| f.selection.as_ref()) {
        let _ = write!(
            h,
            "<h2>Model choice (auto)</h2>\n<p>{}: chosen <b>{}</b> (lowest CV RMS: {}).</p>\n<table>\n<tr><th class=\"l\">model</th><th>parameters</th><th>in-sample RMS</th><th>CV RMS</th><th>CV SE</th><th class=\"l\">note</th></tr>\n",
            escape(&sel.rule),
            escape(&sel.chosen),
            escape(&sel.best_cv)
        );
        for c in &sel.candidates {
            let _ = writeln!(
                h,
                "<tr><td class=\"l\">{}{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td class=\"l\">{}</td></tr>",
                escape(&c.model),
                if c.model == sel.chosen { " ←" } else { "" },
                c.n_params,
                fmt_opt(c.rms, 4),
                fmt_opt(c.cv_rms, 4),
                fmt_opt(c.cv_std_error, 4),
                escape(c.skipped.as_deref().unwrap_or(""))
            );
        }
        h.push_str("</table>\n");
    }

    if let Some(rb) = fit.and_then(|f| f.robust.as_ref()) {
        let _ = write!(
            h,
            "<h2>Robust fit ({})</h2>\n<p>Robust scale {:.4} {u}; {} samples down-weighted, {} rejected (at fit time, on {}).</p>\n",
            escape(&rb.method),
            rb.scale,
            rb.downweighted.len(),
            rb.rejected.len(),
            escape(fit.and_then(|f| f.input.as_deref()).unwrap_or("the fitted data"))
        );
        for (what, list) in [
            ("rejected", &rb.rejected),
            ("down-weighted", &rb.downweighted),
        ] {
            if list.is_empty() {
                continue;
            }
            let _ = write!(
                h,
                "<table>\n<tr><th class=\"l\">{what}</th><th>line</th><th>residual ({u})</th><th>weight</th></tr>\n"
            );
            for x in list.iter().take(20) {
                let _ = writeln!(
                    h,
                    "<tr><td></td><td>{}</td><td>{:.4}</td><td>{:.3}</td></tr>",
                    x.line.map_or("?".into(), |l| l.to_string()),
                    x.residual,
                    x.weight
                );
            }
            if list.len() > 20 {
                let _ = writeln!(
                    h,
                    "<tr><td class=\"l\" colspan=\"4\">… {} more in the calibration file</td></tr>",
                    list.len() - 20
                );
            }
            h.push_str("</table>\n");
        }
    }

    h.push_str("</body>\n</html>\n");
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn escape_covers_markup() {
        assert_eq!(
            escape("<a href='x'>&\""),
            "&lt;a href=&#39;x&#39;&gt;&amp;&quot;"
        );
    }
}
