//! aux-serial (under construction).
