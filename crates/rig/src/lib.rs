//! rig (under construction).
