//! fit (under construction).
