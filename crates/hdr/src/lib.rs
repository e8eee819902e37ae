//! hdr (under construction).
