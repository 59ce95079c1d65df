//! Text for the terminal: numbers and names shortened and made inert, the
//! library's messages in this program's words (its options as flags), and
//! the parameter tables.

/// `s` cut to 40 characters for a message (a value of a million digits is
/// not a message).
pub fn short(s: &str) -> String {
    let head: String = s.chars().take(40).collect();
    let more = if head.len() < s.len() { "..." } else { "" };
    format!("{}{more}", inert(&head))
}

/// `s` with its control characters (NUL, escape sequences, carriage
/// returns; not newlines and tabs) written as escapes, so that a name from
/// a hostile file cannot drive the terminal a message is printed on.
pub fn inert(s: &str) -> String {
    if !s.chars().any(|c| c.is_control() && c != '\n' && c != '\t') {
        return s.to_string();
    }
    s.chars()
        .map(|c| {
            if c.is_control() && c != '\n' && c != '\t' {
                c.escape_default().to_string()
            } else {
                c.to_string()
            }
        })
        .collect()
}

/// A number as echoed in a message: as written when it is short, else in
/// scientific notation (`1e308`, not 309 digits).
pub fn short_number(v: f64) -> String {
    let plain = v.to_string();
    if plain.len() <= 20 {
        plain
    } else {
        format!("{v:e}")
    }
}

/// The most bytes of one error message: a message is a few lines, and one
/// longer than this echoes a hostile input (a megabyte of header, of
/// digits) that every field's own shortening missed.
const MAX_MESSAGE_BYTES: usize = 4096;

/// An error message as printed: control characters made inert, and a
/// message longer than [`MAX_MESSAGE_BYTES`] cut in its middle (its start
/// names the file and line, its end says what to do).
pub fn printable(message: &str) -> String {
    let m = inert(message);
    if m.len() <= MAX_MESSAGE_BYTES {
        return m;
    }
    let mut head = MAX_MESSAGE_BYTES / 2;
    while !m.is_char_boundary(head) {
        head -= 1;
    }
    let mut tail = m.len() - MAX_MESSAGE_BYTES / 4;
    while !m.is_char_boundary(tail) {
        tail += 1;
    }
    format!(
        "{} [... {} bytes left out ...] {}",
        &m[..head],
        tail - head,
        &m[tail..]
    )
}

/// An error chain as `outer: inner` (as anyhow's `{:#}` prints it), with the
/// library's errors in the words of this program: option fields become
/// their flags, and refusals say which flag overrides them.
pub fn in_cli_words(e: &anyhow::Error) -> String {
    e.chain()
        .map(|c| match c.downcast_ref::<fluxcal::Error>() {
            Some(fe) => library_error(fe),
            None => c.to_string(),
        })
        .collect::<Vec<_>>()
        .join(": ")
}

/// One library error in the program's words.
fn library_error(e: &fluxcal::Error) -> String {
    use fluxcal::Error;
    match e {
        Error::InvalidOption { field, message } => {
            format!("invalid option {}: {message}", flag_of(field))
        }
        Error::PoorCoverage { model: Some(_), .. } => {
            format!("{e} (use --force to fit anyway)")
        }
        Error::Collapsed { .. } => format!("{e} (use --force to keep it)"),
        Error::UndeterminedDrift { .. } => format!(
            "{e} (--temp-terms/--time-terms choose the terms; --force fits them anyway)"
        ),
        Error::Fold {
            fold,
            folds,
            held_out,
            error,
        } => format!(
            "cross-validation fold {fold} of {folds} (fitted without {held_out} of the samples): {}",
            library_error(error)
        ),
        Error::Data {
            option: Some(field),
            ..
        } => {
            let text = e.to_string();
            let token = format!("`{field}`");
            match text.rfind(&token) {
                Some(i) => format!("{}{}{}", &text[..i], flag_of(field), &text[i + token.len()..]),
                None => text,
            }
        }
        // Its field names are the file's (serde's "expected one of
        // `format`, ..., `units`"), not options.
        Error::CalibrationFile { .. } => e.to_string(),
        _ => in_flag_words(&e.to_string()),
    }
}

/// The library options that its data messages and warnings name in
/// backticks (e.g. `` `skip_lines` ``), which this program shows as flags.
const NAMED_OPTIONS: &[&str] = &[
    "skip_lines",
    "field",
    "force",
    "se",
    "lag_s",
    "outside",
    "min_samples",
    "units",
    "precision",
    "temp_terms",
    "time_terms",
    "reference",
    "model",
    "folds",
    "seed",
    "orders",
    "covariates",
    "cv_blocks",
    "cv_shuffle",
    "average_by",
    "detect_stationary",
    "ref_vector",
];

/// `text` (a library message, warning or reason) with the options it
/// names in backticks written as this program's flags.
pub fn in_flag_words(text: &str) -> String {
    let mut out = text.to_string();
    for field in NAMED_OPTIONS {
        let token = format!("`{field}`");
        if out.contains(&token) {
            out = out.replace(&token, &flag_of(field));
        }
        // `name=value`: the flag and its value.
        let open = format!("`{field}=");
        while let Some(i) = out.find(&open) {
            let rest = &out[i + open.len()..];
            let Some(end) = rest.find('`') else { break };
            let value = rest[..end].to_string();
            out.replace_range(
                i..i + open.len() + end + 1,
                &format!("{} {value}", flag_of(field)),
            );
        }
    }
    out
}

/// The flag that sets a library option field.
fn flag_of(field: &str) -> String {
    match field {
        "orders" => "--orders".into(),
        "force" => "--force".into(),
        "seed" => "--seed".into(),
        "cv_blocks" => "--cv-blocks".into(),
        "cv_shuffle" => "--cv-shuffle".into(),
        "average_by" => "--average-by".into(),
        "detect_stationary" => "--detect-stationary".into(),
        "ref_vector" => "--ref-cols".into(),
        "se" => "--se".into(),
        "model" => "--model".into(),
        "units" => "--units".into(),
        "wmm" => "--wmm".into(),
        "geomag" => "--geomag".into(),
        "field_model" => "--field-model".into(),
        "lang" => "--lang".into(),
        "name" => "--name".into(),
        "folds" => "--folds".into(),
        "reject_sigma" => "--reject-sigma".into(),
        "lag_s" => "--lag".into(),
        "max_gap_s" => "--max-gap".into(),
        "threshold" => "--still-threshold".into(),
        "window" => "--still-window".into(),
        "profile" => "--sensor".into(),
        "params" => "--params".into(),
        "step_deg" => "--step".into(),
        "dwell_s" => "--dwell".into(),
        "n" => "-n".into(),
        "field" => "--field".into(),
        "columns" => "--ref-col/--field".into(),
        "terms" => "--temp-terms/--time-terms".into(),
        "temp_terms" => "--temp-terms".into(),
        "time_terms" => "--time-terms".into(),
        "directions" => "--directions".into(),
        "magnitudes" => "--magnitudes".into(),
        "min_field_nt" => "--min-field/--max-field".into(),
        "noise_nt" => "--noise".into(),
        "reference_noise_nt" => "--ref-noise".into(),
        "reference_misalignment_deg" => "--misalignment".into(),
        "thermal" => "--thermal-rise/--tempco/--thermal-field".into(),
        "order" => "--temp-order/--time-order".into(),
        "outside" => "--outside".into(),
        "digits" => "--digits".into(),
        "precision" => "--precision".into(),
        "skip_lines" => "--skip-lines".into(),
        "min_samples" => "--min-still".into(),
        "ambient_ramp_c" => "--temp-range".into(),
        "robust" => "--robust/--reject-sigma".into(),
        "covariates" => "--temp-col/--time-col".into(),
        "scalar" => "input".into(),
        "reference" => "--ref-cols".into(),
        // Options without a flag of their own (LM settings, simulator
        // parameters from a file) keep the library's name.
        other => other.into(),
    }
}

/// The line that says which figures are in which unit, when the reference's
/// unit differs from the readings' (`fluxcal::reference` has the rule).
pub fn units_line(readings: &str, reference: &str) -> String {
    let what = if reference == fluxcal::reference::UNIT_SPHERE {
        " (the unit sphere of a bare --field 1: fractions of the field magnitude, 0.01 F = 1 %)"
    } else {
        ""
    };
    format!("units: readings and offsets in {readings}; reference, calibrated output and RMS in {reference}{what}")
}

/// The unit beside an RMS "before" (`|m| - F`, `m - B_ref`): the reference
/// unit when the readings share it, else both units, so that the raw
/// readings' figure (e.g. counts against a unit-sphere `F`) is not read as
/// an error in the reference unit.
pub fn before_unit(readings: &str, reference: &str) -> String {
    if readings == reference {
        reference.to_string()
    } else {
        format!("({readings} against {reference}: the raw readings are in another unit)")
    }
}

/// Parameters (and standard errors when known) in paper Table I's layout
/// ([`fluxcal::Params::entries`]).
pub fn format_params(
    p: &fluxcal::Params,
    se: Option<&fluxcal::format::Uncertainty>,
    units: &str,
) -> String {
    use fluxcal::model::ParamKind;
    use std::fmt::Write;
    let mut s = String::new();
    let pm = |v: Option<f64>| v.map(|e| format!(" ± {e:.2e}")).unwrap_or_default();
    for entry in p.entries() {
        let (name, v) = (entry.kind.name(), entry.value);
        match entry.kind {
            ParamKind::Scale { axis, power: n } => {
                let unit = match n {
                    0 => String::new(),
                    1 => format!(" {units}^-1"),
                    _ => format!(" {units}^-{n}"),
                };
                let e = se.map(|u| u.k[axis][n]);
                let value = if n == 0 {
                    format!("{v:>14.7}")
                } else {
                    format!("{v:>14.4e}")
                };
                let _ = writeln!(s, "  {name:<4} = {value}{}{unit}", pm(e));
            }
            ParamKind::Angle(i) => {
                let e = se.and_then(|u| [u.alpha_deg, u.beta_deg, u.gamma_deg][i]);
                let _ = writeln!(
                    s,
                    "  {name:<5} = {v:>14.6} deg{}",
                    e.map(|e| format!(" ± {e:.6} deg ({:.2}\")", e * 3600.0))
                        .unwrap_or_default()
                );
            }
            ParamKind::Offset(i) => {
                let e = se.map(|u| u.offset[i]);
                let _ = writeln!(
                    s,
                    "  {name:<5} = {v:>14.3} {units}{}",
                    e.map(|e| format!(" ± {e:.3} {units}")).unwrap_or_default()
                );
            }
            // Params hold the offset structure's common scale on every
            // axis: entries() lists it as each axis's Scale.
            ParamKind::CommonScale => {}
        }
    }
    s
}

/// The covariate blocks of a calibration: reference, range and each drift
/// coefficient with its standard error, in plain units.
pub fn format_covariates(covs: &[fluxcal::model::covariate::Covariate], units: &str) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    for c in covs {
        let cu = &c.unit;
        let _ = writeln!(
            s,
            "  {} column '{}': reference {} {cu}, fitted range {} to {} {cu}",
            c.kind, c.column, c.reference, c.range[0], c.range[1]
        );
        let sym = c.kind.symbol();
        let groups = [
            (
                "dEr",
                c.coefficients.offset.as_ref(),
                c.std_errors.as_ref().and_then(|e| e.offset.as_ref()),
                units.to_string(),
            ),
            (
                "s",
                c.coefficients.scale.as_ref(),
                c.std_errors.as_ref().and_then(|e| e.scale.as_ref()),
                "1".to_string(),
            ),
            (
                "d",
                c.coefficients.angles_deg.as_ref(),
                c.std_errors.as_ref().and_then(|e| e.angles_deg.as_ref()),
                "deg".to_string(),
            ),
        ];
        for (prefix, values, errors, unit) in groups {
            let Some(values) = values else { continue };
            for (i, axis) in values.iter().enumerate() {
                let name = match prefix {
                    "dEr" => format!("dEr{}", i + 1),
                    "s" => format!("s{}", ["x", "y", "z"][i]),
                    _ => format!("d{}", ["alpha", "beta", "gamma"][i]),
                };
                for (p, v) in axis.iter().enumerate() {
                    let pow = if p == 0 {
                        String::new()
                    } else {
                        format!("^{}", p + 1)
                    };
                    let e = errors
                        .map(|e| format!(" ± {:.3e}", e[i][p]))
                        .unwrap_or_default();
                    let _ = writeln!(
                        s,
                        "  {:<12} = {v:>12.4e}{e} {unit}/{cu}{pow}",
                        format!("{name}/d{sym}{pow}")
                    );
                }
            }
        }
    }
    s
}

#[cfg(test)]
mod message_tests {
    use super::*;

    #[test]
    fn messages_are_bounded_and_inert() {
        assert_eq!(short_number(48997.4), "48997.4");
        assert_eq!(short_number(1e308), "1e308");
        assert_eq!(inert("a\u{0}b\u{1b}[31m\nc"), "a\\u{0}b\\u{1b}[31m\nc");
        let m = printable(&format!("f.csv:2: {} end", "x".repeat(1 << 20)));
        assert!(m.len() < MAX_MESSAGE_BYTES + 100, "{}", m.len());
        assert!(m.starts_with("f.csv:2: xxx") && m.ends_with("x end"), "{m}");
        assert!(m.contains("bytes left out"));
        assert_eq!(printable("short"), "short");
        // A cut never splits a character.
        let m = printable(&"é".repeat(10_000));
        assert!(m.contains("bytes left out"));
        assert_eq!(
            short(&format!("{}\u{7}", "q".repeat(39))),
            format!("{}\\u{{7}}", "q".repeat(39))
        );
    }
}
