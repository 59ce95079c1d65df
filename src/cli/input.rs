//! How the samples of `fit` and `eval` are read: columns, reference, units.

use super::{ReferenceColumn, VectorColumns};
use anyhow::Result;
use clap::Args;
use fluxcal::io::{self, Columns, ReadOptions, Table};
use std::path::Path;

/// Options that say how to read the samples.
#[derive(Debug, Clone, Args)]
pub struct InputArgs {
    #[command(flatten)]
    pub vector: VectorColumns,
    #[command(flatten)]
    pub reference: ReferenceColumn,
    /// A constant field magnitude instead of a reference column (e.g. 1 for
    /// a unit sphere when the magnitude is unknown).
    #[arg(long, value_name = "VALUE")]
    pub field: Option<f64>,
    /// Unit of the raw readings, stored in the calibration file.
    #[arg(long, default_value = "nT")]
    pub units: String,
    /// Skip malformed rows instead of stopping at the first.
    #[arg(long)]
    pub skip_bad: bool,
}

impl InputArgs {
    /// Reads the samples of `path` and warns about skipped rows.
    pub fn load(&self, path: &Path) -> Result<Table> {
        let columns = Columns {
            vector: self.vector.vector.clone(),
            reference: self
                .field
                .is_none()
                .then(|| self.reference.reference.clone()),
        };
        let table = io::read_samples(
            path,
            &ReadOptions {
                columns,
                field: self.field,
                skip_bad: self.skip_bad,
            },
        )?;
        super::report_skipped(&table.skipped);
        Ok(table)
    }
}
