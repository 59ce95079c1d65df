//! The `layout` block of a calibration file: how the input it was fitted
//! to was read, checked so that no column is read as two things.

use crate::error::Error;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The input layout of a calibration file (its `layout` block): how the
/// CSV the calibration was fitted to was read. The unit of the readings is
/// the file's `units` and the covariate columns are the `covariates`
/// blocks' `column`s, so neither is repeated here.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InputLayout {
    /// The three raw vector columns (`--cols`).
    pub columns: [String; 3],
    /// The scalar reference column (`--ref-col`), when the reference was
    /// a column.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reference_column: Option<String>,
    /// The constant field magnitude (`--field`), in the reference's unit,
    /// when the reference was a constant.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub field: Option<f64>,
    /// The World Magnetic Model site and date (`--wmm`,
    /// `LAT,LON,ALT_M,YYYY-MM-DD`), when the reference was the model's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wmm: Option<String>,
    /// The geomagnetic model that gave the field at `wmm`'s site, `wmm` or
    /// `igrf` (IGRF-14), as chosen by `--geomag`; absent: the WMM (`--wmm`,
    /// and files written before fluxcal had IGRF-14).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub field_model: Option<String>,
    /// The three vector-reference columns (`--ref-cols`), when the
    /// reference was a vector.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reference_columns: Option<[String; 3]>,
    /// Lines before the header that were ignored (`--skip-lines`);
    /// absent when 0.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub skip_lines: u64,
}

/// Whether a count is 0 (serde's `skip_serializing_if`).
fn is_zero(n: &u64) -> bool {
    *n == 0
}

impl InputLayout {
    /// Checks the block: three different non-empty vector columns, at
    /// most one reference, which names none of the vector columns, a
    /// positive finite constant field, a World Magnetic Model site and
    /// date the model covers, and no vector or reference column that is
    /// also one of `covariates` (the file's covariate columns): one column
    /// read as two things would calibrate with the wrong numbers.
    pub(crate) fn validate(&self, covariates: &[&str]) -> std::result::Result<(), String> {
        let c = &self.columns;
        if c.iter().any(|s| s.trim().is_empty()) || c[0] == c[1] || c[0] == c[2] || c[1] == c[2] {
            return Err(format!(
                "layout.columns must be three different column names, got {}",
                shown_names(c)
            ));
        }
        let references = usize::from(self.reference_column.is_some())
            + usize::from(self.field.is_some())
            + usize::from(self.wmm.is_some())
            + usize::from(self.reference_columns.is_some());
        if references > 1 {
            return Err(
                "layout names more than one reference (reference_column, field, wmm, reference_columns): keep one".into(),
            );
        }
        if let Some(f) = self.field {
            if !(f.is_finite() && f > 0.0) {
                return Err(format!(
                    "layout.field is {f:e}: a constant field magnitude is a positive finite number"
                ));
            }
        }
        if let Some(w) = &self.wmm {
            // The form only (this layer is below the model): the reader
            // that adopts the site checks the model's validity.
            if !site_form(w) {
                return Err(format!(
                    "layout.wmm is '{}', not LAT,LON,ALT_M,YYYY-MM-DD (e.g. 52.51,13.32,50,2026-06-01)",
                    shown(w)
                ));
            }
        }
        match (&self.field_model, &self.wmm) {
            (Some(m), _) if m != "wmm" && m != "igrf" => {
                return Err(format!(
                    "layout.field_model is '{}', not wmm or igrf",
                    shown(m)
                ))
            }
            (Some(_), None) => {
                return Err("layout.field_model is given without the site layout.wmm".into())
            }
            _ => {}
        }
        let mut named: Vec<(&str, &str)> =
            c.iter().map(|s| ("layout.columns", s.as_str())).collect();
        if let Some(r) = &self.reference_column {
            if r.trim().is_empty() {
                return Err("layout.reference_column is empty".into());
            }
            named.push(("layout.reference_column", r));
        }
        if let Some(r) = &self.reference_columns {
            if r.iter().any(|s| s.trim().is_empty()) || r[0] == r[1] || r[0] == r[2] || r[1] == r[2]
            {
                return Err(format!(
                    "layout.reference_columns must be three different column names, got {}",
                    shown_names(r)
                ));
            }
            named.extend(r.iter().map(|s| ("layout.reference_columns", s.as_str())));
        }
        named.extend(covariates.iter().map(|s| ("covariates[].column", *s)));
        for (i, (a, name)) in named.iter().enumerate() {
            if let Some((b, _)) = named[i + 1..].iter().find(|(_, n)| n == name) {
                let by = if a == b {
                    format!("twice in {a}")
                } else {
                    format!("both in {a} and in {b}")
                };
                return Err(format!(
                    "column '{}' is named {by}: one column cannot be read as two things",
                    shown(name)
                ));
            }
        }
        Ok(())
    }
}

impl InputLayout {
    /// An error of reading input with this layout's `skip_lines`
    /// (adopted from the calibration file `calibration`, not given by the
    /// user), re-worded to name that field of the file: the reader's
    /// message names the option `skip_lines`, which a front end shows as
    /// its own flag (`--skip-lines`) the user never gave. Other errors
    /// pass unchanged.
    pub fn skip_lines_error(&self, error: Error, calibration: &Path) -> Error {
        match error {
            Error::Data {
                path,
                line,
                column,
                message,
                option: Some(option),
            } if option == "skip_lines" => {
                const NAME: &str = "`skip_lines` ";
                let message = match message.find(NAME) {
                    Some(i) => {
                        let rest = &message[i + NAME.len()..];
                        let n = rest.bytes().take_while(u8::is_ascii_digit).count();
                        format!(
                            "{}layout.skip_lines = {} in the calibration {}{}",
                            &message[..i],
                            &rest[..n],
                            calibration.display(),
                            &rest[n..]
                        )
                    }
                    None => format!(
                        "{message} (layout.skip_lines in the calibration {})",
                        calibration.display()
                    ),
                };
                Error::Data {
                    path,
                    line,
                    column,
                    message,
                    option: None,
                }
            }
            other => other,
        }
    }
}

/// Whether `w` has the form of a World Magnetic Model site and date,
/// `LAT,LON,ALT_M,YYYY-MM-DD`: three finite numbers, a latitude within
/// ±90°, and a date of digits.
fn site_form(w: &str) -> bool {
    let parts: Vec<&str> = w.split(',').map(str::trim).collect();
    let [lat, lon, alt, date] = parts.as_slice() else {
        return false;
    };
    let number = |t: &str| t.parse::<f64>().ok().filter(|v| v.is_finite());
    let date_ok = {
        let d: Vec<&str> = date.split('-').collect();
        d.len() == 3
            && [4, 2, 2]
                .iter()
                .zip(&d)
                .all(|(n, p)| p.len() == *n && p.bytes().all(|b| b.is_ascii_digit()))
    };
    number(lat).is_some_and(|v| v.abs() <= 90.0)
        && number(lon).is_some()
        && number(alt).is_some()
        && date_ok
}

/// `s` as echoed in a message: its first 40 characters (with `...` when
/// there are more), control characters escaped, so that a hostile name
/// of a megabyte or with terminal escapes stays a short, inert message.
pub(super) fn shown(s: &str) -> String {
    let head: String = s
        .chars()
        .take(40)
        .map(|c| {
            if c.is_control() {
                c.escape_default().to_string()
            } else {
                c.to_string()
            }
        })
        .collect();
    if s.chars().nth(40).is_some() {
        format!("{head}...")
    } else {
        head
    }
}

/// Three column names as echoed in a message (each [`shown`]).
fn shown_names(names: &[String; 3]) -> String {
    let quoted: Vec<String> = names.iter().map(|n| format!("'{}'", shown(n))).collect();
    format!("[{}]", quoted.join(", "))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn layout() -> InputLayout {
        InputLayout {
            columns: ["x", "y", "z"].map(String::from),
            reference_column: Some("f".into()),
            field: None,
            wmm: None,
            field_model: None,
            reference_columns: None,
            skip_lines: 0,
        }
    }

    #[test]
    fn a_layout_field_model_names_a_model_of_its_site() {
        let with = |w: Option<&str>, m: &str| {
            let mut l = layout();
            l.reference_column = None;
            l.wmm = w.map(String::from);
            l.field_model = Some(m.into());
            l.validate(&[])
        };
        let site = Some("28.48,-89.052,0,2003-06-14");
        assert_eq!(with(site, "igrf"), Ok(()));
        assert_eq!(with(site, "wmm"), Ok(()));
        let e = with(site, "auto").unwrap_err();
        assert!(
            e.contains("layout.field_model is 'auto', not wmm or igrf"),
            "{e}"
        );
        let e = with(None, "igrf").unwrap_err();
        assert!(e.contains("without the site layout.wmm"), "{e}");
    }

    #[test]
    fn a_layout_reads_no_column_as_two_things() {
        assert_eq!(layout().validate(&["T"]), Ok(()));
        let mut l = layout();
        l.reference_column = Some("y".into());
        let e = l.validate(&[]).unwrap_err();
        assert!(
            e.contains("'y'") && e.contains("layout.reference_column"),
            "{e}"
        );
        let e = layout().validate(&["z"]).unwrap_err();
        assert!(
            e.contains("'z'") && e.contains("covariates[].column"),
            "{e}"
        );
        let e = layout().validate(&["T", "T"]).unwrap_err();
        assert!(e.contains("twice in covariates[].column"), "{e}");
        let mut l = layout();
        l.reference_column = None;
        l.reference_columns = Some(["bx", "by", "x"].map(String::from));
        let e = l.validate(&[]).unwrap_err();
        assert!(
            e.contains("'x'") && e.contains("layout.reference_columns"),
            "{e}"
        );
    }

    #[test]
    fn a_layout_site_must_have_the_form_of_a_site_and_date() {
        let with = |w: &str| {
            let mut l = layout();
            l.reference_column = None;
            l.wmm = Some(w.into());
            l.validate(&[])
        };
        assert_eq!(with("-32.89,-68.84,750,2025-08-17"), Ok(()));
        assert!(with("garbage")
            .unwrap_err()
            .contains("LAT,LON,ALT_M,YYYY-MM-DD"));
        // The form only: the model's dates are checked where it is used.
        assert_eq!(with("0,0,0,2099-01-01"), Ok(()));
        assert!(with("91,0,0,2025-01-01").is_err());
        assert!(with("0,0,nan,2025-01-01").is_err());
        assert!(with("0,0,0,2025-1-01").is_err());
        // Echoed shortened and inert.
        let e = with(&"1,\u{1b}".repeat(10_000)).unwrap_err();
        assert!(e.len() < 200 && !e.contains('\u{1b}'), "{e}");
    }

    /// A preamble count adopted from a calibration file is blamed on the
    /// file's field, not on an option the user never gave.
    #[test]
    fn skip_lines_from_a_file_names_the_field() {
        let e = Error::Data {
            path: "in.csv".into(),
            line: 0,
            column: None,
            message: "the file has only 2 lines; `skip_lines` 1000000000000000000 leaves no header"
                .into(),
            option: Some("skip_lines".into()),
        };
        let e = layout().skip_lines_error(e, Path::new("cal.json"));
        assert!(matches!(&e, Error::Data { option: None, .. }), "{e:?}");
        assert_eq!(
            e.to_string(),
            "in.csv: the file has only 2 lines; layout.skip_lines = 1000000000000000000 in the calibration cal.json leaves no header"
        );
        let other = Error::InvalidData("x".into());
        assert_eq!(
            layout()
                .skip_lines_error(other, Path::new("cal.json"))
                .to_string(),
            "x"
        );
    }

    #[test]
    fn echoed_names_are_short_and_inert() {
        assert_eq!(shown("x"), "x");
        assert_eq!(shown("a\u{0}\n"), "a\\u{0}\\n");
        assert_eq!(shown(&"a".repeat(41)), format!("{}...", "a".repeat(40)));
        let e = InputLayout {
            columns: ["a".repeat(1 << 20), String::new(), "z".into()],
            ..layout()
        }
        .validate(&[])
        .unwrap_err();
        assert!(e.len() < 200, "{}", e.len());
    }
}
