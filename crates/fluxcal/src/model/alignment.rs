//! The alignment of a calibration to a vector reference: the rotation `R`
//! from the sensor's orthogonalised frame (the frame of `B` in paper eq. 2)
//! to the reference's frame, `B_ref = R B`.
//!
//! `R = Rz(yaw) Ry(pitch) Rx(roll)`, rotations about the x, y and z axes
//! applied in that order (the convention of the coil simulator,
//! [`crate::sim::simulate::CoilOptions::reference_misalignment_deg`]):
//!
//! ```text
//!     | cy cp   cy sp sr - sy cr   cy sp cr + sy sr |
//! R = | sy cp   sy sp sr + cy cr   sy sp cr - cy sr |
//!     | -sp          cp sr              cp cr       |
//! ```
//!
//! with `r, p, y` = roll, pitch, yaw. Its derivatives are `R [a_j]×` with
//! `a_roll = e_x`, `a_pitch = Rxᵀ e_y = (0, cr, -sr)`,
//! `a_yaw = (Ry Rx)ᵀ e_z = (-sp, cp sr, cp cr)`, so that
//! `∂(R B)/∂θ_j = R (a_j × B)`.

use serde::{Deserialize, Serialize};

/// The alignment stored in a calibration file of a vector-reference fit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Alignment {
    /// Roll, pitch and yaw (rotations about x, y, z; see the module
    /// documentation), degrees.
    pub angles_deg: [f64; 3],
    /// Their standard errors, degrees, when known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub std_errors_deg: Option<[f64; 3]>,
    /// The independent-residual (iid) standard errors of the angles,
    /// degrees, when `std_errors_deg` are dependent-residual ones (the
    /// method is in the file's `uncertainty.dependence`); absent otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub iid_std_errors_deg: Option<[f64; 3]>,
    /// The reference frame: the names of the three reference columns the
    /// fit used (e.g. `bx`, `by`, `bz`).
    pub frame: [String; 3],
}

impl Alignment {
    /// The rotation matrix `R` (row-major): `B_ref = R B`.
    pub fn matrix(&self) -> [[f64; 3]; 3] {
        rotation(self.angles_deg.map(f64::to_radians))
    }

    /// Checks the angles and the frame: roll and yaw between -180 and 180
    /// degrees and pitch between -90 and 90 (every rotation has angles
    /// there, see [`angles_of`]; beyond, a file holds an alias), standard
    /// errors finite and not negative, and three different, non-empty
    /// frame names (one column read as two components would calibrate
    /// with the wrong numbers). Messages name the file's field.
    pub fn validate(&self) -> Result<(), String> {
        let names = ["roll", "pitch", "yaw"];
        for (j, &a) in self.angles_deg.iter().enumerate() {
            let limit = if j == 1 { 90.0 } else { 180.0 };
            if a.is_nan() || a.abs() > limit {
                return Err(format!(
                    "alignment.angles_deg[{j}] ({}) is {} degrees: roll and yaw lie between -180 and 180 degrees, pitch between -90 and 90",
                    names[j],
                    super::rounded(a, 6)
                ));
            }
        }
        for (field, se) in [
            ("std_errors_deg", &self.std_errors_deg),
            ("iid_std_errors_deg", &self.iid_std_errors_deg),
        ] {
            if let Some((j, v)) = se
                .iter()
                .flatten()
                .enumerate()
                .find(|(_, v)| !(v.is_finite() && **v >= 0.0))
            {
                return Err(format!(
                    "alignment.{field}[{j}] ({}) is {}: a standard error is a finite number, not negative",
                    names[j],
                    super::rounded(*v, 4)
                ));
            }
        }
        if let Some(j) = self.frame.iter().position(|n| n.trim().is_empty()) {
            return Err(format!(
                "alignment.frame[{j}] is empty: the frame names three reference columns"
            ));
        }
        let f = &self.frame;
        if f[0] == f[1] || f[0] == f[2] || f[1] == f[2] {
            let twice = if f[0] == f[1] || f[0] == f[2] {
                &f[0]
            } else {
                &f[1]
            };
            return Err(format!(
                "alignment.frame names column '{}' twice: the frame is three different reference columns",
                twice.chars().take(40).flat_map(char::escape_default).collect::<String>()
            ));
        }
        Ok(())
    }

    /// The same rotation with its angles where [`Alignment::validate`]
    /// wants them: roll and yaw in (-180, 180], pitch in [-90, 90]. Exact:
    /// a multiple of 360 degrees changes no angle's sines and cosines, and
    /// `(roll + 180, 180 - pitch, yaw + 180)` is the same `Rz Ry Rx`; the
    /// standard errors stay as they are (only signs of the angles' errors
    /// change).
    pub fn reduced(&self) -> Alignment {
        let [mut r, mut p, mut y] = self.angles_deg.map(super::params::wrap_degrees);
        if p.abs() > 90.0 {
            p = super::params::wrap_degrees(p.signum() * 180.0 - p);
            r = super::params::wrap_degrees(r + 180.0);
            y = super::params::wrap_degrees(y + 180.0);
        }
        Alignment {
            angles_deg: [r, p, y],
            ..self.clone()
        }
    }
}

/// `Rz(yaw) Ry(pitch) Rx(roll)` from `[roll, pitch, yaw]` in radians,
/// row-major.
pub fn rotation([r, p, y]: [f64; 3]) -> [[f64; 3]; 3] {
    let (sr, cr) = r.sin_cos();
    let (sp, cp) = p.sin_cos();
    let (sy, cy) = y.sin_cos();
    [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
}

/// The axes `a_j` of the derivatives `∂R/∂θ_j = R [a_j]×` at
/// `[roll, pitch, yaw]` (radians; yaw does not enter).
pub fn derivative_axes([r, p, _]: [f64; 3]) -> [[f64; 3]; 3] {
    let (sr, cr) = r.sin_cos();
    let (sp, cp) = p.sin_cos();
    [[1.0, 0.0, 0.0], [0.0, cr, -sr], [-sp, cp * sr, cp * cr]]
}

/// Roll, pitch, yaw (radians) of a rotation matrix `R = Rz Ry Rx`
/// (pitch in [-90°, 90°]).
pub fn angles_of(r: &[[f64; 3]; 3]) -> [f64; 3] {
    [
        r[2][1].atan2(r[2][2]),
        (-r[2][0]).clamp(-1.0, 1.0).asin(),
        r[1][0].atan2(r[0][0]),
    ]
}

/// `R v`.
#[inline]
pub fn rotate(r: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    [
        r[0][0] * v[0] + r[0][1] * v[1] + r[0][2] * v[2],
        r[1][0] * v[0] + r[1][1] * v[1] + r[1][2] * v[2],
        r[2][0] * v[0] + r[2][1] * v[1] + r[2][2] * v[2],
    ]
}

/// `Rᵀ v`.
#[inline]
pub fn rotate_back(r: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    [
        r[0][0] * v[0] + r[1][0] * v[1] + r[2][0] * v[2],
        r[0][1] * v[0] + r[1][1] * v[1] + r[2][1] * v[2],
        r[0][2] * v[0] + r[1][2] * v[1] + r[2][2] * v[2],
    ]
}

/// `a × b`.
#[inline]
pub fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `∂R/∂θ_j = R [a_j]×` against central differences, and the angles
    /// round-trip.
    #[test]
    fn derivatives_and_angles_round_trip() {
        let th = [0.3, -0.2, 1.1];
        let r = rotation(th);
        let axes = derivative_axes(th);
        let v = [0.4, -0.7, 0.2];
        for j in 0..3 {
            let h = 1e-6;
            let mut a = th;
            a[j] += h;
            let mut b = th;
            b[j] -= h;
            let (p, m) = (rotate(&rotation(a), v), rotate(&rotation(b), v));
            let analytic = rotate(&r, cross(axes[j], v));
            for i in 0..3 {
                let fd = (p[i] - m[i]) / (2.0 * h);
                assert!(
                    (fd - analytic[i]).abs() < 1e-9,
                    "{j} {i}: {fd} {}",
                    analytic[i]
                );
            }
        }
        // The reduced angles are the same rotation, inside their ranges.
        for angles in [
            [400.0, 100.0, -190.0],
            [-725.0, -95.0, 181.0],
            [10.0, 20.0, 30.0],
        ] {
            let a = Alignment {
                angles_deg: angles,
                std_errors_deg: None,
                iid_std_errors_deg: None,
                frame: ["bx", "by", "bz"].map(String::from),
            };
            let b = a.reduced();
            assert_eq!(b.validate(), Ok(()), "{angles:?} -> {:?}", b.angles_deg);
            let (ma, mb) = (a.matrix(), b.matrix());
            for i in 0..3 {
                for k in 0..3 {
                    assert!((ma[i][k] - mb[i][k]).abs() < 1e-14, "{angles:?}");
                }
            }
        }
        assert_eq!(
            Alignment {
                angles_deg: [10.0, 20.0, 30.0],
                std_errors_deg: None,
                iid_std_errors_deg: None,
                frame: ["bx", "by", "bz"].map(String::from),
            }
            .reduced()
            .angles_deg,
            [10.0, 20.0, 30.0]
        );
        let back = angles_of(&r);
        for j in 0..3 {
            assert!((back[j] - th[j]).abs() < 1e-14);
        }
        let w = rotate_back(&r, rotate(&r, v));
        for i in 0..3 {
            assert!((w[i] - v[i]).abs() < 1e-15);
        }
    }
}
