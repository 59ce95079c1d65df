//! Simulated sensors: readings synthesised from known parameters, for tests,
//! benchmarks and the demo.
//!
//! One file per concept: readings synthesised from known parameters, the
//! shared sensors, the ranges the simulator takes, the bench of the
//! paper's experiment, its turntable runs and the coil facility. Every item
//! is reached by its path here, `fluxcal::sim::simulate::…`.

mod bench;
mod coil;
mod limits;
mod sensors;
mod synth;
mod turntable;

pub use bench::*;
pub use coil::*;
pub use limits::*;
pub use sensors::*;
pub use synth::*;
pub use turntable::*;
