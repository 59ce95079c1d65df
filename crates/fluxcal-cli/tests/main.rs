//! The command-line integration tests, one module per file, in one test binary
//! (one link instead of one per file).

mod common;

mod cli_core;
mod coil;
mod covariates;
mod csv_fast;
mod demo;
mod drift_sim_export;
mod errors;
mod export_bound;
mod extrapolation;
mod geomag;
mod layout;
mod logs;
mod properties;
mod quality;
mod report;
mod sim_temperature_transfer;
mod simulate;
mod skip_lines;
mod standard_errors;
mod trust;
mod vector;
