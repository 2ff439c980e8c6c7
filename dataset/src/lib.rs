//! Takes to training data.
//!
//! Image metrics ([`metrics`]: MSE and SSIM as Wang 2004), colour
//! alignment ([`align`]), Bayer demosaicing ([`demosaic`]: bilinear and
//! Malvar-He-Cutler, by PFNC name), env maps ([`envmap`]: Radiance HDR and
//! OpenEXR loading, bad texels refused or sanitized, resampling, rotation,
//! normalization, point lights and dome-light weights), and the
//! Goliath-style export of a take ([`export`], with its stored-ZIP writer
//! [`zip`], OpenEXR in memory [`openexr`], and its destinations [`dest`]), relighting from an OLAT
//! basis ([`relight`]), OLAT directories extracted from a take's
//! single-light frames, written and read back ([`olat`]), and recovering
//! OLAT images from pattern frames by least squares with a light-graph
//! prior ([`recon`]). Depends only on `lightstage-schemas`,
//! `lightstage-take` and `lightstage-patterns` (the take's plan,
//! regenerated for OLAT extraction).

pub mod align;
pub mod demosaic;
pub mod dest;
pub mod envmap;
pub mod export;
pub mod metrics;
pub mod olat;
pub mod openexr;
pub mod recon;
pub mod relight;
pub mod zip;
