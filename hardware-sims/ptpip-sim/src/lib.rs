//! ptpip-sim (under construction).
