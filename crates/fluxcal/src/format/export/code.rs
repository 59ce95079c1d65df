//! The text of the exported code: literals, comments that no string can
//! close, Horner expressions, the drift lines and the alignment block.

use super::{Lang, Precision, Types};
use crate::model::covariate::{Covariate, CovariateKind};
use std::fmt::Write;

/// A literal that reads back to exactly `x` in C and in Rust.
pub(crate) fn lit(x: f64) -> String {
    // Debug prints the shortest round-trip form and always marks a float
    // ("1.0", "1e-23"), which both languages parse as a double.
    format!("{x:?}")
}

/// `text` made safe inside a generated comment (C `/* */` or Rust `//`):
/// line breaks and other control characters become `?` (a line break would
/// end a `//` comment), and the comment delimiters `*/` and `/*`, and C's
/// `??` trigraph start, are split by a space, so that no string from a
/// calibration file or its path can close the comment and become code.
pub(crate) fn comment_text(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        let c = if c.is_control() || matches!(c, '\u{2028}' | '\u{2029}' | '\u{85}') {
            '?'
        } else {
            c
        };
        if let (Some(prev), true) = (out.chars().last(), matches!(c, '/' | '*' | '?')) {
            if matches!((prev, c), ('*', '/') | ('/', '*') | ('?', '?')) {
                out.push(' ');
            }
        }
        out.push(c);
    }
    out
}

/// Horner expression of `c[0] + c[1] x + ...` with `c[n]` written as
/// `coef(n)`, in the order of the model's own Horner evaluation.
pub(crate) fn horner_expr(order: usize, x: &str, coef: impl Fn(usize) -> String) -> String {
    let mut e = coef(order);
    for n in (0..order).rev() {
        e = format!("({e} * {x} + {})", coef(n));
    }
    e
}

/// The argument of the generated function for one covariate: `temperature`
/// or `time` (a second covariate of the same kind gets its index appended),
/// and the prefix of its constants, `{NAME}_TEMPERATURE`.
pub(crate) fn covariate_args(covs: &[Covariate], upper: &str) -> Vec<(String, String)> {
    covs.iter()
        .enumerate()
        .map(|(k, c)| {
            let base = match c.kind {
                CovariateKind::Temperature => "temperature",
                CovariateKind::Time => "time",
            };
            let dup = covs[..k].iter().any(|o| o.kind == c.kind);
            let arg = if dup {
                format!("{base}{k}")
            } else {
                base.to_string()
            };
            let konst = format!("{upper}_{}", arg.to_ascii_uppercase());
            (arg, konst)
        })
        .collect()
}

/// `Σ_p c[p-1] u^p` as [`crate::model::covariate::params_at`] evaluates
/// it, `((c[P-1] u + c[P-2]) u + ...) u`, with `c[n]` written `coef(n)`.
pub(crate) fn drift_poly_expr(order: usize, u: &str, coef: impl Fn(usize) -> String) -> String {
    let mut e = format!("{} * {u}", coef(order - 1));
    for n in (0..order - 1).rev() {
        e = format!("({e} + {}) * {u}", coef(n));
    }
    e
}

/// The rotation of a vector-reference calibration
/// ([`crate::model::alignment`]) as a constant, and `{name}_apply_reference`,
/// which applies the calibration and then the rotation (the components
/// `fluxcal apply` writes for such a file).
pub(crate) fn alignment_block(
    s: &mut String,
    a: &crate::model::alignment::Alignment,
    lang: Lang,
    name: &str,
    prec: Precision,
) {
    let upper = name.to_ascii_uppercase();
    let Types { dt, rt, .. } = prec.types(lang);
    let lv = |x: f64| prec.literal(x, lang);
    let r = a.matrix();
    let rows = r.map(|row| row.map(lv).join(", "));
    let why = format!(
        "Rotation R to the frame of the reference {} (B_ref = R B), roll {} deg, pitch {} deg, yaw {} deg, R = Rz(yaw) Ry(pitch) Rx(roll).",
        comment_text(&a.frame.join(",")),
        lit(a.angles_deg[0]),
        lit(a.angles_deg[1]),
        lit(a.angles_deg[2])
    );
    let rb = |i: usize, b: &str| {
        format!(
            "{upper}_R[{i}][0] * {b}[0] + {upper}_R[{i}][1] * {b}[1] + {upper}_R[{i}][2] * {b}[2]"
        )
    };
    match lang {
        Lang::C => {
            let _ = writeln!(s, "\n/* {why} */");
            let _ = writeln!(
                s,
                "static const {dt} {upper}_R[3][3] = {{{{{}}}, {{{}}}, {{{}}}}};",
                rows[0], rows[1], rows[2]
            );
            let _ = writeln!(
                s,
                "\n/* Calibrated vector of one raw reading m in the reference's frame. */"
            );
            let _ = writeln!(
                s,
                "static inline void {name}_apply_reference(const {dt} m[3], {dt} out[3])\n{{"
            );
            let _ = writeln!(s, "    {dt} b[3];");
            let _ = writeln!(s, "    {name}_apply(m, b);");
            for i in 0..3 {
                let _ = writeln!(s, "    out[{i}] = {};", rb(i, "b"));
            }
            let _ = writeln!(s, "}}");
        }
        Lang::Rust => {
            let _ = writeln!(s, "\n/// {why}");
            let _ = writeln!(
                s,
                "pub const {upper}_R: [[{rt}; 3]; 3] = [[{}], [{}], [{}]];",
                rows[0], rows[1], rows[2]
            );
            let _ = writeln!(
                s,
                "\n/// Calibrated vector of one raw reading `m` in the reference's frame."
            );
            let _ = writeln!(
                s,
                "pub fn {name}_apply_reference(m: [{rt}; 3]) -> [{rt}; 3] {{"
            );
            let _ = writeln!(s, "    let b = {name}_apply(m);");
            let _ = writeln!(s, "    [{}, {}, {}]", rb(0, "b"), rb(1, "b"), rb(2, "b"));
            let _ = writeln!(s, "}}");
        }
    }
}

/// Writes the lines of the apply function that move the offsets and
/// `k_i[0]` to the covariates (the operations of
/// [`crate::model::covariate::params_at`] in its order: per covariate,
/// clamp, `u`, the offsets' polynomials added in turn; the relative scale
/// drifts summed, then `k_i[0] (1 + rel_i)`), and returns the expressions
/// of the offsets and (when a scale drifts) of the `k_i[0]`.
pub(crate) fn drift_lines(
    s: &mut String,
    lang: Lang,
    prec: Precision,
    covs: &[Covariate],
    args: &[(String, String)],
    upper: &str,
) -> ([String; 3], Option<[String; 3]>) {
    let Types { dt, one, .. } = prec.types(lang);
    let c_decl = format!("const {dt}");
    let axes = ["X", "Y", "Z"];
    let x = ["x", "y", "z"];
    let offsets = [0, 1, 2].map(|i| format!("{upper}_OFFSET[{i}]"));
    if covs.is_empty() {
        return (offsets, None);
    }
    let decl = match lang {
        Lang::C => c_decl.as_str(),
        Lang::Rust => "let",
    };
    let mut e = offsets;
    let mut rel: [Option<String>; 3] = [None, None, None];
    for (k, (c, (arg, konst))) in covs.iter().zip(args).enumerate() {
        let order = c.coefficients.order();
        let u = format!("u{k}");
        match lang {
            Lang::C => {
                let _ = writeln!(
                    s,
                    "    const {dt} {u} = ({arg} < {konst}_MIN ? {konst}_MIN : ({arg} > {konst}_MAX ? {konst}_MAX : {arg})) - {konst}_REF;"
                );
            }
            Lang::Rust => {
                let _ = writeln!(
                    s,
                    "    let {u} = {arg}.clamp({konst}_MIN, {konst}_MAX) - {konst}_REF;"
                );
            }
        }
        if c.coefficients.offset.is_some() {
            for i in 0..3 {
                let poly = drift_poly_expr(order, &u, |n| format!("{konst}_DOFFSET[{i}][{n}]"));
                let name = format!("e{}{k}", x[i]);
                let _ = writeln!(s, "    {decl} {name} = {} + {poly};", e[i]);
                e[i] = name;
            }
        }
        if c.coefficients.scale.is_some() {
            for i in 0..3 {
                let poly = drift_poly_expr(order, &u, |n| format!("{konst}_DSCALE[{i}][{n}]"));
                rel[i] = Some(match rel[i].take() {
                    None => poly,
                    Some(prev) => format!("{prev} + {poly}"),
                });
            }
        }
    }
    let k0 = rel.iter().all(Option::is_some).then(|| {
        [0, 1, 2].map(|i| {
            let name = format!("k{}0", x[i]);
            let _ = writeln!(
                s,
                "    {decl} {name} = {upper}_K{}[0] * ({one} + {});",
                axes[i],
                rel[i].as_deref().expect("checked")
            );
            name
        })
    });
    (e, k0)
}
