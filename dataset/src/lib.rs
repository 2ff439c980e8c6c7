//! Takes to training data.
//!
//! Built so far: image metrics ([`metrics`]: MSE and SSIM as Wang 2004),
//! colour alignment ([`align`]) and Bayer demosaicing ([`demosaic`]:
//! bilinear and Malvar-He-Cutler, by PFNC name). The Goliath-style export, env maps and
//! relighting (issue 7) are not built yet. Depends only on
//! `lightstage-schemas`.

pub mod align;
pub mod demosaic;
pub mod metrics;
