//! serial-sims (under construction).
