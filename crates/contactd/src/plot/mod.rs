//! Plots with plotters and a bundled font, so no system fonts are needed.
