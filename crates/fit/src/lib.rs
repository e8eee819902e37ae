//! fit (under construction).
#![deny(missing_docs)]
pub mod basis;
pub mod error;
pub mod field;
pub mod methods;
pub mod stats;
pub mod support;
pub use methods::*;
