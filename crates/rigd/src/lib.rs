//! rigd (under construction).
