//! Fitting the proxy world from ALFRED's own interaction boxes, and
//! measuring its fidelity against THOR's boxes: the size table, put rules
//! and slice layouts ([`fidelity`]). `calibrate` runs these fits.

pub mod atlas;
pub mod fidelity;
pub mod slices;
