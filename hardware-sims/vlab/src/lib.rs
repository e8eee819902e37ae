//! vlab (under construction).
