//! Python objects to the library's slices: (N, 3) vector arrays and (N,)
//! per-sample arrays, borrowed without a copy when the memory already has
//! the library's layout. A new per-sample input (a temperature, a time) is
//! one more call of [`scalars`].

use crate::errors::InputError;
use numpy::{
    PyArray1, PyArray2, PyArrayDescrMethods, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2,
    PyUntypedArray, PyUntypedArrayMethods,
};
use pyo3::prelude::*;

/// (N, 3) readings: borrowed from a C-contiguous float64 array, or copied.
pub enum Vectors<'py> {
    /// The array's own memory, read in place.
    Borrowed(PyReadonlyArray2<'py, f64>),
    /// A converted copy (float32, strided, Fortran order, a list, a DataFrame).
    Owned(Vec<[f64; 3]>),
}

impl Vectors<'_> {
    /// The readings as the library takes them.
    pub fn as_slice(&self) -> &[[f64; 3]] {
        match self {
            Vectors::Owned(v) => v,
            Vectors::Borrowed(a) => {
                // `vectors` made this only from a C-contiguous (N, 3) array.
                let flat = a.as_slice().expect("checked C-contiguous");
                // SAFETY: [f64; 3] has the size of three f64 and the alignment
                // of one, so a C-contiguous run of 3N f64 is N of them.
                unsafe { std::slice::from_raw_parts(flat.as_ptr().cast(), flat.len() / 3) }
            }
        }
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.as_slice().len()
    }
}

/// (N,) values: borrowed from a contiguous float64 array, or copied.
pub enum Scalars<'py> {
    /// The array's own memory, read in place.
    Borrowed(PyReadonlyArray1<'py, f64>),
    /// A converted copy, or a constant repeated.
    Owned(Vec<f64>),
}

impl Scalars<'_> {
    /// The values as the library takes them.
    pub fn as_slice(&self) -> &[f64] {
        match self {
            Scalars::Owned(v) => v,
            Scalars::Borrowed(a) => a.as_slice().expect("checked contiguous"),
        }
    }
}

fn shape_text(shape: &[usize]) -> String {
    let parts: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    if parts.len() == 1 {
        format!("({},)", parts[0])
    } else {
        format!("({})", parts.join(", "))
    }
}

/// `numpy.asarray(obj, dtype=float64)` for objects that are not arrays
/// (lists, tuples, pandas Series), naming the argument when it fails.
fn as_float_array<'py>(obj: &Bound<'py, PyAny>, name: &str) -> PyResult<Bound<'py, PyAny>> {
    let np = obj.py().import("numpy")?;
    let float64 = np.getattr("float64")?;
    let kwargs = pyo3::types::PyDict::new(obj.py());
    kwargs.set_item("dtype", float64)?;
    np.call_method("asarray", (obj,), Some(&kwargs))
        .map_err(|e| {
            InputError::new_err(format!(
                "{name} must be an array of numbers: numpy cannot convert it ({e})"
            ))
        })
}

/// The dtype rule for arrays: floats and integers (raw counts) are
/// numbers; booleans, complex numbers, strings, objects and dates are not
/// readings, and are refused rather than guessed at.
fn check_dtype(a: &Bound<'_, PyUntypedArray>, name: &str) -> PyResult<()> {
    let dt = a.dtype();
    if matches!(dt.kind(), b'f' | b'i' | b'u') {
        return Ok(());
    }
    Err(InputError::new_err(format!(
        "{name} has dtype {}; fluxcal takes float64 or float32 readings (integers are converted)",
        dt.str()?
    )))
}

/// (N, 3) readings from an array-like object named `name` in messages.
pub fn vectors<'py>(obj: &Bound<'py, PyAny>, name: &str) -> PyResult<Vectors<'py>> {
    let Ok(u) = obj.cast::<PyUntypedArray>() else {
        let a = as_float_array(obj, name)?;
        return vectors(&a, name);
    };
    let shape = u.shape();
    if shape.len() != 2 || shape[1] != 3 {
        return Err(InputError::new_err(format!(
            "{name} must have shape (N, 3), one row (x, y, z) per sample; got shape {}",
            shape_text(shape)
        )));
    }
    check_dtype(u, name)?;
    if let Ok(a) = obj.cast::<PyArray2<f64>>() {
        let ro = a
            .try_readonly()
            .map_err(|e| InputError::new_err(format!("{name}: {e}")))?;
        if a.is_c_contiguous() && ro.as_slice().is_ok() {
            return Ok(Vectors::Borrowed(ro));
        }
        let v = ro.as_array();
        return Ok(Vectors::Owned(
            v.rows().into_iter().map(|r| [r[0], r[1], r[2]]).collect(),
        ));
    }
    if let Ok(a) = obj.cast::<PyArray2<f32>>() {
        let ro = a
            .try_readonly()
            .map_err(|e| InputError::new_err(format!("{name}: {e}")))?;
        let v = ro.as_array();
        return Ok(Vectors::Owned(
            v.rows()
                .into_iter()
                .map(|r| [r[0] as f64, r[1] as f64, r[2] as f64])
                .collect(),
        ));
    }
    // Integers, other float sizes, the other byte order: numpy converts.
    let a = as_float_array(obj, name)?;
    let a = a
        .cast::<PyArray2<f64>>()
        .map_err(|e| InputError::new_err(format!("{name}: {e}")))?;
    let ro = a.readonly();
    let v = ro.as_array();
    Ok(Vectors::Owned(
        v.rows().into_iter().map(|r| [r[0], r[1], r[2]]).collect(),
    ))
}

/// (N,) values from an array-like object named `name`; `n` is the number of
/// samples they must match.
pub fn scalars<'py>(obj: &Bound<'py, PyAny>, name: &str, n: usize) -> PyResult<Scalars<'py>> {
    let Ok(u) = obj.cast::<PyUntypedArray>() else {
        let a = as_float_array(obj, name)?;
        return scalars(&a, name, n);
    };
    let shape = u.shape();
    if shape.len() != 1 || shape[0] != n {
        return Err(InputError::new_err(format!(
            "{name} must have shape ({n},), one value per sample; got shape {}",
            shape_text(shape)
        )));
    }
    check_dtype(u, name)?;
    if let Ok(a) = obj.cast::<PyArray1<f64>>() {
        let ro = a
            .try_readonly()
            .map_err(|e| InputError::new_err(format!("{name}: {e}")))?;
        if ro.as_slice().is_ok() {
            return Ok(Scalars::Borrowed(ro));
        }
        return Ok(Scalars::Owned(ro.as_array().iter().copied().collect()));
    }
    if let Ok(a) = obj.cast::<PyArray1<f32>>() {
        let ro = a
            .try_readonly()
            .map_err(|e| InputError::new_err(format!("{name}: {e}")))?;
        return Ok(Scalars::Owned(
            ro.as_array().iter().map(|&x| x as f64).collect(),
        ));
    }
    let a = as_float_array(obj, name)?;
    let a = a
        .cast::<PyArray1<f64>>()
        .map_err(|e| InputError::new_err(format!("{name}: {e}")))?;
    Ok(Scalars::Owned(
        a.readonly().as_array().iter().copied().collect(),
    ))
}

/// Whether `obj` is a data frame (pandas, polars): it has `columns` and is
/// not an array.
pub fn is_frame(obj: &Bound<'_, PyAny>) -> bool {
    obj.cast::<PyUntypedArray>().is_err() && obj.hasattr("columns").unwrap_or(false)
}

/// The column names of a data frame, as text.
fn frame_columns(df: &Bound<'_, PyAny>) -> PyResult<Vec<String>> {
    let cols = df.getattr("columns")?;
    let mut out = Vec::new();
    for c in cols.try_iter()? {
        out.push(c?.str()?.to_string());
    }
    Ok(out)
}

/// One column of a data frame as float64 values.
pub fn frame_column<'py>(
    df: &Bound<'py, PyAny>,
    col: &str,
    n: Option<usize>,
) -> PyResult<Scalars<'py>> {
    let names = frame_columns(df)?;
    if !names.iter().any(|c| c == col) {
        return Err(InputError::new_err(format!(
            "column '{col}': no such column; the columns are: {}",
            names.join(", ")
        )));
    }
    let series = df.get_item(col)?;
    let values = series.call_method0("to_numpy")?;
    let len = values.len()?;
    scalars(&values, &format!("column '{col}'"), n.unwrap_or(len))
}

/// The three vector columns of a data frame as (N, 3) readings.
pub fn frame_vectors(df: &Bound<'_, PyAny>, cols: &[String; 3]) -> PyResult<Vec<[f64; 3]>> {
    let x = frame_column(df, &cols[0], None)?;
    let n = x.as_slice().len();
    let y = frame_column(df, &cols[1], Some(n))?;
    let z = frame_column(df, &cols[2], Some(n))?;
    let (x, y, z) = (x.as_slice(), y.as_slice(), z.as_slice());
    Ok((0..n).map(|i| [x[i], y[i], z[i]]).collect())
}
