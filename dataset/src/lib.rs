//! Takes to training data.
//!
//! Built so far: image metrics ([`metrics`]: MSE and SSIM as Wang 2004),
//! colour alignment ([`align`]) and Bayer demosaicing ([`demosaic`]:
//! bilinear and Malvar-He-Cutler, by PFNC name) and env map loading
//! ([`envmap`]: Radiance HDR, checked against OpenCV; bad texels refused or
//! sanitized) and relighting from an OLAT basis ([`relight`]). The
//! Goliath-style export (issue 7) is not built yet. Depends only on
//! `lightstage-schemas` (and serde for the OLAT directory's index).

pub mod align;
pub mod demosaic;
pub mod envmap;
pub mod metrics;
pub mod relight;
