//! Solvers that know nothing of magnetometers: Levenberg–Marquardt over
//! streamed normal equations, and the algebraic quadric start.

pub mod lm;
pub mod quadric;
