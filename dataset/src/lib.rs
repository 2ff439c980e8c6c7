//! Takes to training data.
//!
//! Built so far: image metrics ([`metrics`]: MSE and SSIM as Wang 2004),
//! colour alignment ([`align`]) and Bayer demosaicing ([`demosaic`]:
//! bilinear and Malvar-He-Cutler, by PFNC name) and env map loading
//! ([`envmap`]: Radiance HDR, checked against OpenCV; bad texels refused or
//! sanitized). The Goliath-style export, env maps and
//! relighting (issue 7) are not built yet. Depends only on
//! `lightstage-schemas`.

pub mod align;
pub mod demosaic;
pub mod envmap;
pub mod metrics;
