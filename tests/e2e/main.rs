//! End-to-end tests across crates, built as one test binary.

mod layering;
mod tidy;
