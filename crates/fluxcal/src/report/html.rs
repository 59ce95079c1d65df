//! The report's HTML page: the summary, vector, coverage, parameter,
//! correlation, model-choice and robust-fit tables around the inline plots.

use super::{Plot, VectorFigures};
use crate::calibrate::coverage::{self, Coverage};
use crate::format::CalibrationFile;
use crate::model::covariate::OutsideCounts;
use crate::model::ParamKind;
use std::fmt::Write;

/// Escapes text for HTML (and XML): markup characters become references,
/// and characters that neither allows in text (control characters other
/// than tab and line breaks, noncharacters) become U+FFFD.
pub fn escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in crate::report::names::xml_chars(s).chars() {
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

/// The scalar figures of a report, for its page.
pub(crate) struct Figures<'a> {
    pub(crate) rms_before: f64,
    pub(crate) rms_after: f64,
    pub(crate) rms_after_kept: Option<f64>,
    pub(crate) rejected: usize,
    pub(crate) outside: Option<OutsideCounts>,
    pub(crate) units: &'a str,
    pub(crate) vector: Option<&'a VectorFigures>,
    /// The vector reference's columns.
    pub(crate) frame: Option<&'a [String; 3]>,
}

/// `v` with `decimals` decimals, digits grouped in threes by a narrow space
/// on both sides of the point and a real minus sign: `0.969 369 2`,
/// `−1 082.438`.
pub fn grouped(v: f64, decimals: usize) -> String {
    if !v.is_finite() {
        return v.to_string();
    }
    let t = format!("{:.decimals$}", v.abs());
    let (int, frac) = t.split_once('.').unwrap_or((&t, ""));
    let sep = '\u{202F}';
    let mut out = String::new();
    if v < 0.0 && t.chars().any(|c| c.is_ascii_digit() && c != '0') {
        out.push('−');
    }
    for (i, c) in int.chars().enumerate() {
        if i > 0 && (int.len() - i) % 3 == 0 && int.len() > 3 {
            out.push(sep);
        }
        out.push(c);
    }
    if !frac.is_empty() {
        out.push('.');
        for (i, c) in frac.chars().enumerate() {
            if i > 0 && i % 3 == 0 && frac.len() > 4 {
                out.push(sep);
            }
            out.push(c);
        }
    }
    out
}

/// `v` in scientific notation for the page: `−4.913 × 10<sup>−9</sup>`,
/// `digits` significant digits (fixed point between 10⁻³ and 10⁶).
pub fn scientific_html(v: f64, digits: usize) -> String {
    if v == 0.0 || !v.is_finite() {
        return grouped(v, 0);
    }
    let e = v.abs().log10().floor() as i32;
    if (-3..6).contains(&e) {
        return grouped(v, (digits as i32 - 1 - e).max(0) as usize);
    }
    let mant = v / 10f64.powi(e);
    let exp = if e < 0 {
        format!("−{}", -e)
    } else {
        e.to_string()
    };
    format!(
        "{} × 10<sup>{exp}</sup>",
        grouped(mant, digits.saturating_sub(1))
    )
}

const STYLE: &str = "body{font-family:sans-serif;margin:24px;max-width:1240px;color:#222}\
h1{font-size:22px}h2{font-size:18px;margin-top:28px;border-bottom:1px solid #ccc}\
table{border-collapse:collapse;margin:8px 0}td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}\
th{background:#f0f0f0}td.l,th.l{text-align:left}.poor{color:#b00;font-weight:bold}.marginal{color:#a60}\
.good{color:#070}figure{margin:12px 0}figcaption{font-weight:bold;margin-bottom:4px}svg{max-width:100%;height:auto}\
table.corr td{padding:2px 4px;font-size:12px}";

pub(crate) fn html_page(
    cal: &CalibrationFile,
    input: &str,
    n: usize,
    fig: &Figures,
    cov: &Coverage,
    plots: &[Plot],
) -> String {
    // RMS figures in the reference's unit, offsets in the readings'.
    let u = escape(fig.units);
    let ru = escape(&cal.units);
    let (rms_before, rms_after) = (fig.rms_before, fig.rms_after);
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
    if let Some(k) = fig.rms_after_kept {
        // The threshold the file records, in the library's words (the
        // report is read by users of every front end).
        let beyond = fit
            .and_then(|f| f.robust.as_ref())
            .and_then(|r| r.reject_sigma)
            .map(|k| format!(" beyond {k} robust σ"))
            .unwrap_or_default();
        let _ = writeln!(
            h,
            "<tr><th class=\"l\">RMS after on the {} samples the fit kept ({} rejected{beyond})</th><td>{k:.4} {u}</td></tr>",
            n - fig.rejected,
            fig.rejected
        );
    }
    if fig.units != cal.units {
        let _ = writeln!(
            h,
            "<tr><th class=\"l\">units</th><td class=\"l\">readings and offsets in {ru}; reference, calibrated output and RMS in {u}{}</td></tr>",
            if fig.units == crate::reference::UNIT_SPHERE {
                " (the unit sphere: fractions of the field magnitude)"
            } else {
                ""
            }
        );
    }
    if let (Some(o), Some(covs)) = (&fig.outside, cal.covariates.as_ref()) {
        for (c, k) in covs.iter().zip(&o.counts) {
            if *k > 0 {
                let _ = writeln!(
                    h,
                    "<tr><th class=\"l\">{} column '{}' outside the fitted range {} to {} {}</th><td>{k} samples</td></tr>",
                    c.kind,
                    escape(&c.column),
                    c.range[0],
                    c.range[1],
                    escape(&c.unit)
                );
            }
        }
    }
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
    if let Some(v) = fig.vector {
        vector_section(&mut h, cal, v, fig.frame, &u);
    }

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
    // Readable numbers: k0 to 7 decimals, angles to 6, offsets to 3,
    // digits grouped in threes; higher k in scientific notation; standard
    // errors to 2 significant digits.
    let mut row = |name: String, v: String, se: Option<f64>, unit: String| {
        let _ = writeln!(
            h,
            "<tr><td class=\"l\">{name}</td><td>{v}</td><td>{}</td><td class=\"l\">{unit}</td></tr>",
            se.map_or("–".into(), |e| scientific_html(e, 2))
        );
    };
    // The rows in the one layout of the parameters (Params::entries).
    for entry in p.entries() {
        let v = entry.value;
        match entry.kind {
            ParamKind::Scale { axis, power: k } => {
                let (unit, text) = if k == 0 {
                    let unit = if fig.units == cal.units {
                        "1".to_string()
                    } else {
                        format!("{u}/{ru}")
                    };
                    // 7 decimals near 1; 7 significant digits otherwise (a
                    // unit-sphere scale factor is 4.6e-4 F per count).
                    let text = if (0.1..1e4).contains(&v.abs()) {
                        grouped(v, 7)
                    } else {
                        scientific_html(v, 7)
                    };
                    (unit, text)
                } else {
                    (format!("{ru}<sup>−{k}</sup>"), scientific_html(v, 5))
                };
                row(
                    entry.kind.name(),
                    text,
                    unc.and_then(|x| x.k[axis].get(k).copied()),
                    unit,
                );
            }
            ParamKind::Angle(i) => row(
                ["α", "β", "γ"][i].into(),
                grouped(v, 6),
                unc.and_then(|x| [x.alpha_deg, x.beta_deg, x.gamma_deg][i]),
                "degrees".into(),
            ),
            ParamKind::Offset(i) => row(
                entry.kind.name(),
                grouped(v, 3),
                unc.map(|x| x.offset[i]),
                ru.clone(),
            ),
            // Params hold the offset structure's common scale on every
            // axis: entries() lists it as each axis's Scale.
            ParamKind::CommonScale => {}
        }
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
            rb.downweighted_count(),
            rb.rejected_count(),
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

/// The vector RMS per reference component and in all, before and after,
/// and the alignment to the reference frame with its standard errors (as
/// `fit` and `eval` print them).
fn vector_section(
    h: &mut String,
    cal: &CalibrationFile,
    v: &VectorFigures,
    frame: Option<&[String; 3]>,
    u: &str,
) {
    let names = frame.map_or(["x".into(), "y".into(), "z".into()], |f| {
        f.clone().map(|c| escape(&c))
    });
    let _ = write!(
        h,
        "<h2>Vector reference (columns {})</h2>\n<p>Vector RMS (eq. 8 of the vector residual) in {u}, in all and per component of the reference.</p>\n<table>\n<tr><th class=\"l\"></th><th>in all</th><th>{}</th><th>{}</th><th>{}</th></tr>\n",
        names.join(", "),
        names[0],
        names[1],
        names[2]
    );
    let after = if v.aligned {
        "after calibration and alignment (R B − B_ref)"
    } else {
        "after calibration (B − B_ref; the file has no alignment: compared in the sensor frame)"
    };
    for (what, total, c) in [
        (
            "before calibration (m − B_ref)",
            v.rms_before,
            v.components_before,
        ),
        (after, v.rms_after, v.components_after),
    ] {
        let _ = writeln!(
            h,
            "<tr><th class=\"l\">{what}</th><td>{total:.4} {u}</td><td>{:.4} {u}</td><td>{:.4} {u}</td><td>{:.4} {u}</td></tr>",
            c[0], c[1], c[2]
        );
    }
    h.push_str("</table>\n");
    if let Some(a) = &cal.alignment {
        let _ = write!(
            h,
            "<p>Alignment of the calibrated sensor to the reference frame (R = Rz Ry Rx, <code>B_ref = R B</code>).</p>\n<table>\n<tr><th class=\"l\">angle</th><th>value</th><th>standard error</th><th class=\"l\">unit</th></tr>\n"
        );
        for (i, name) in ["roll (about x)", "pitch (about y)", "yaw (about z)"]
            .iter()
            .enumerate()
        {
            let _ = writeln!(
                h,
                "<tr><td class=\"l\">{name}</td><td>{:.5}</td><td>{}</td><td class=\"l\">degrees</td></tr>",
                a.angles_deg[i],
                a.std_errors_deg.map_or("–".into(), |s| format!("{:.5}", s[i]))
            );
        }
        h.push_str("</table>\n");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parameters_read_in_groups_of_three() {
        let n = '\u{202F}';
        assert_eq!(grouped(0.9693692, 7), format!("0.969{n}369{n}2"));
        assert_eq!(grouped(-1082.4381, 3), format!("−1{n}082.438"));
        assert_eq!(grouped(56.5, 3), "56.500");
        assert_eq!(grouped(-0.0000001, 3), "0.000");
        assert_eq!(scientific_html(-4.9137e-9, 4), "−4.914 × 10<sup>−9</sup>");
        assert_eq!(scientific_html(6.461, 2), "6.5");
    }

    #[test]
    fn escape_covers_markup() {
        assert_eq!(
            escape("<a href='x'>&\""),
            "&lt;a href=&#39;x&#39;&gt;&amp;&quot;"
        );
    }
}
