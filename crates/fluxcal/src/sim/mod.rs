//! Simulated sensors and the paper's experiment.

pub mod experiment;
pub mod simulate;
