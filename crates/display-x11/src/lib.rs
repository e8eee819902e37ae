//! display-x11 (under construction).
