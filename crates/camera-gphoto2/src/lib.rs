//! camera-gphoto2 (under construction).
