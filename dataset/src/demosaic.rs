//! Bayer demosaicing: bilinear and Malvar-He-Cutler (2004), our own.
//!
//! The pattern is named by its PFNC pixel format, which names the top-left
//! 2x2 cell row by row: `BayerRG8` is `R G / G B`. OpenCV names the same
//! mosaic by the second row's first two pixels shifted by one, so its
//! `COLOR_BayerBG2RGB` decodes what PFNC calls `BayerRG8`; we never use
//! OpenCV's names. Borders mirror without repeating the edge (reflect-101),
//! which keeps the colour parity of the mosaic.

use lightstage_schemas::PixelFormat;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Method {
    Bilinear,
    MalvarHeCutler,
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DemosaicError {
    #[error("{0:?} is not a Bayer pixel format")]
    NotBayer(PixelFormat),
    #[error("mosaic holds {got} samples, {width} x {height} needs {expected}")]
    Size {
        got: usize,
        width: usize,
        height: usize,
        expected: usize,
    },
    #[error("a mosaic needs at least 2 x 2 pixels, got {width} x {height}")]
    TooSmall { width: usize, height: usize },
}

/// Colour index (0 R, 1 G, 2 B) of each cell of the 2x2 pattern.
fn cell(format: PixelFormat) -> Result<[usize; 4], DemosaicError> {
    let letters = format.bayer_cell().ok_or(DemosaicError::NotBayer(format))?;
    Ok(letters.map(|c| match c {
        'R' => 0,
        'G' => 1,
        _ => 2,
    }))
}

fn mirror(i: isize, n: usize) -> usize {
    let n = n as isize;
    let mut i = i;
    // Reflect-101 (…2 1 | 0 1 2 … n-2 n-1 | n-2 …); images are >= 2 wide.
    while i < 0 || i >= n {
        if i < 0 {
            i = -i;
        }
        if i >= n {
            i = 2 * (n - 1) - i;
        }
    }
    i as usize
}

/// Makes a Bayer mosaic from interleaved RGB: the test images' inverse.
pub fn mosaic(
    rgb: &[[f32; 3]],
    width: usize,
    height: usize,
    format: PixelFormat,
) -> Result<Vec<f32>, DemosaicError> {
    let pattern = cell(format)?;
    if rgb.len() != width * height {
        return Err(DemosaicError::Size {
            got: rgb.len(),
            width,
            height,
            expected: width * height,
        });
    }
    Ok((0..height)
        .flat_map(|y| (0..width).map(move |x| (x, y)))
        .map(|(x, y)| rgb[y * width + x][pattern[(y % 2) * 2 + x % 2]])
        .collect())
}

/// Demosaics `raw` (`width x height` samples, row-major) to RGB.
pub fn demosaic(
    raw: &[f32],
    width: usize,
    height: usize,
    format: PixelFormat,
    method: Method,
) -> Result<Vec<[f32; 3]>, DemosaicError> {
    let pattern = cell(format)?;
    if raw.len() != width * height {
        return Err(DemosaicError::Size {
            got: raw.len(),
            width,
            height,
            expected: width * height,
        });
    }
    if width < 2 || height < 2 {
        return Err(DemosaicError::TooSmall { width, height });
    }
    // The filters reach 2 pixels out: mirror a 2-pixel border once, so the
    // inner loop indexes directly. Reflect-101 maps i to c - i with c even,
    // so a mirrored pixel keeps its parity and hence its colour.
    const PAD: usize = 2;
    let padded_width = width + 2 * PAD;
    let padded: Vec<f32> = (0..height + 2 * PAD)
        .flat_map(|py| {
            let y = mirror(py as isize - PAD as isize, height);
            (0..padded_width)
                .map(move |px| raw[y * width + mirror(px as isize - PAD as isize, width)])
        })
        .collect();
    let at = |x: isize, y: isize| {
        padded[(y + PAD as isize) as usize * padded_width + (x + PAD as isize) as usize]
    };
    let colour = |x: isize, y: isize| pattern[((y & 1) * 2 + (x & 1)) as usize];
    let mut out = Vec::with_capacity(width * height);
    for y in 0..height as isize {
        for x in 0..width as isize {
            let own = colour(x, y);
            let mut px = [0.0f32; 3];
            px[own] = at(x, y);
            for c in (0..3).filter(|&c| c != own) {
                px[c] = match method {
                    Method::Bilinear => bilinear(&at, &colour, x, y, c),
                    Method::MalvarHeCutler => mhc(&at, &colour, x, y, own, c),
                };
            }
            out.push(px);
        }
    }
    Ok(out)
}

/// Weighted mean of the same-colour neighbours in the 3x3 window, weights
/// `[1 2 1; 2 4 2; 1 2 1]`: 4 orthogonal, 2 in line or 4 diagonal
/// neighbours, as the site requires.
fn bilinear(
    at: &impl Fn(isize, isize) -> f32,
    colour: &impl Fn(isize, isize) -> usize,
    x: isize,
    y: isize,
    c: usize,
) -> f32 {
    let (mut sum, mut weight) = (0.0f32, 0.0f32);
    for dy in -1..=1isize {
        for dx in -1..=1isize {
            if (dx, dy) != (0, 0) && colour(x + dx, y + dy) == c {
                let w = if dx == 0 || dy == 0 { 2.0 } else { 1.0 };
                sum += w * at(x + dx, y + dy);
                weight += w;
            }
        }
    }
    sum / weight
}

/// Malvar-He-Cutler's gradient-corrected 5x5 filters (coefficients / 8),
/// as `(dx, dy, weight)` lists.
const G_AT_RB: &[(isize, isize, f32)] = &[
    (0, 0, 4.0),
    (-1, 0, 2.0),
    (1, 0, 2.0),
    (0, -1, 2.0),
    (0, 1, 2.0),
    (-2, 0, -1.0),
    (2, 0, -1.0),
    (0, -2, -1.0),
    (0, 2, -1.0),
];
/// R (or B) at a green site whose row holds that colour.
const RB_AT_G_SAME_ROW: &[(isize, isize, f32)] = &[
    (0, 0, 5.0),
    (-1, 0, 4.0),
    (1, 0, 4.0),
    (-1, -1, -1.0),
    (1, -1, -1.0),
    (-1, 1, -1.0),
    (1, 1, -1.0),
    (-2, 0, -1.0),
    (2, 0, -1.0),
    (0, -2, 0.5),
    (0, 2, 0.5),
];
/// R (or B) at a green site whose column holds that colour.
const RB_AT_G_SAME_COLUMN: &[(isize, isize, f32)] = &[
    (0, 0, 5.0),
    (0, -1, 4.0),
    (0, 1, 4.0),
    (-1, -1, -1.0),
    (1, -1, -1.0),
    (-1, 1, -1.0),
    (1, 1, -1.0),
    (0, -2, -1.0),
    (0, 2, -1.0),
    (-2, 0, 0.5),
    (2, 0, 0.5),
];
/// R at a blue site, or B at a red one.
const RB_AT_BR: &[(isize, isize, f32)] = &[
    (0, 0, 6.0),
    (-1, -1, 2.0),
    (1, -1, 2.0),
    (-1, 1, 2.0),
    (1, 1, 2.0),
    (-2, 0, -1.5),
    (2, 0, -1.5),
    (0, -2, -1.5),
    (0, 2, -1.5),
];

fn mhc(
    at: &impl Fn(isize, isize) -> f32,
    colour: &impl Fn(isize, isize) -> usize,
    x: isize,
    y: isize,
    own: usize,
    c: usize,
) -> f32 {
    let kernel = match (own, c) {
        (0 | 2, 1) => G_AT_RB,
        (1, _) if colour(x + 1, y) == c => RB_AT_G_SAME_ROW,
        (1, _) => RB_AT_G_SAME_COLUMN,
        _ => RB_AT_BR,
    };
    kernel
        .iter()
        .map(|&(dx, dy, w)| w * at(x + dx, y + dy))
        .sum::<f32>()
        / 8.0
}

#[cfg(test)]
mod tests {

    #[test]
    fn the_padded_border_equals_mirroring_every_lookup() {
        // The reference: every sample and colour looked up through `mirror`.
        for (w, h) in [(7usize, 5usize), (2, 2), (3, 2), (2, 5)] {
            let raw: Vec<f32> = (0..w * h).map(|i| ((i * 37 + 11) % 97) as f32).collect();
            for format in [PixelFormat::BayerRG8, PixelFormat::BayerGB8] {
                let pattern = cell(format).unwrap();
                let at = |x: isize, y: isize| raw[mirror(y, h) * w + mirror(x, w)];
                let colour =
                    |x: isize, y: isize| pattern[(mirror(y, h) % 2) * 2 + mirror(x, w) % 2];
                for method in [Method::Bilinear, Method::MalvarHeCutler] {
                    let got = demosaic(&raw, w, h, format, method).unwrap();
                    for y in 0..h as isize {
                        for x in 0..w as isize {
                            let own = colour(x, y);
                            for c in (0..3).filter(|&c| c != own) {
                                let want = match method {
                                    Method::Bilinear => bilinear(&at, &colour, x, y, c),
                                    Method::MalvarHeCutler => mhc(&at, &colour, x, y, own, c),
                                };
                                let px = got[y as usize * w + x as usize];
                                assert_eq!(px[c], want, "{w}x{h} {format:?} {method:?} ({x}, {y})");
                                assert_eq!(px[own], at(x, y));
                            }
                        }
                    }
                }
            }
        }
    }

    use super::*;

    const BAYERS: [PixelFormat; 4] = [
        PixelFormat::BayerRG8,
        PixelFormat::BayerGR8,
        PixelFormat::BayerGB8,
        PixelFormat::BayerBG8,
    ];

    fn image(w: usize, h: usize, f: impl Fn(usize, usize) -> [f32; 3]) -> Vec<[f32; 3]> {
        (0..h)
            .flat_map(|y| (0..w).map(move |x| (x, y)))
            .map(|(x, y)| f(x, y))
            .collect()
    }

    #[test]
    fn pfnc_names_put_the_named_colour_top_left() {
        let red = image(4, 4, |_, _| [1.0, 0.0, 0.0]);
        let raw = mosaic(&red, 4, 4, PixelFormat::BayerRG8).unwrap();
        assert_eq!(&raw[..2], &[1.0, 0.0]); // R G
        assert_eq!(&raw[4..6], &[0.0, 0.0]); // G B
        let raw = mosaic(&red, 4, 4, PixelFormat::BayerGR8).unwrap();
        assert_eq!(&raw[..2], &[0.0, 1.0]); // G R
        let raw = mosaic(&red, 4, 4, PixelFormat::BayerBG8).unwrap();
        assert_eq!(raw[5], 1.0); // R sits bottom-right of each cell
    }

    #[test]
    fn a_flat_colour_comes_back_exactly_from_every_pattern() {
        let flat = image(9, 7, |_, _| [0.8, 0.5, 0.2]);
        for format in BAYERS {
            let raw = mosaic(&flat, 9, 7, format).unwrap();
            for method in [Method::Bilinear, Method::MalvarHeCutler] {
                let rgb = demosaic(&raw, 9, 7, format, method).unwrap();
                for p in &rgb {
                    for k in 0..3 {
                        assert!(
                            (p[k] - flat[0][k]).abs() < 1e-6,
                            "{format:?} {method:?}: {p:?}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn linear_ramps_are_exact_away_from_the_border() {
        let ramp = image(16, 12, |x, y| {
            [
                0.01 * x as f32,
                0.02 * y as f32 + 0.1,
                0.5 - 0.01 * (x + y) as f32,
            ]
        });
        for format in BAYERS {
            let raw = mosaic(&ramp, 16, 12, format).unwrap();
            for method in [Method::Bilinear, Method::MalvarHeCutler] {
                let rgb = demosaic(&raw, 16, 12, format, method).unwrap();
                for y in 2..10 {
                    for x in 2..14 {
                        let (got, want) = (rgb[y * 16 + x], ramp[y * 16 + x]);
                        for k in 0..3 {
                            assert!(
                                (got[k] - want[k]).abs() < 1e-5,
                                "{format:?} {method:?} ({x},{y}): {got:?} vs {want:?}"
                            );
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn decoding_with_the_wrong_pattern_name_swaps_colours() {
        let flat = image(8, 8, |_, _| [0.9, 0.5, 0.1]);
        let raw = mosaic(&flat, 8, 8, PixelFormat::BayerRG8).unwrap();
        let wrong = demosaic(&raw, 8, 8, PixelFormat::BayerBG8, Method::Bilinear).unwrap();
        assert!(
            (wrong[27][0] - 0.1).abs() < 1e-6 && (wrong[27][2] - 0.9).abs() < 1e-6,
            "{:?}",
            wrong[27]
        );
    }

    #[test]
    fn mhc_is_sharper_than_bilinear_on_an_edge() {
        // A vertical edge in luminance: MHC's gradient correction keeps
        // less colour fringing next to it.
        let edge = image(16, 8, |x, _| if x < 8 { [0.2; 3] } else { [0.8; 3] });
        let raw = mosaic(&edge, 16, 8, PixelFormat::BayerRG8).unwrap();
        let err = |m| {
            let rgb = demosaic(&raw, 16, 8, PixelFormat::BayerRG8, m).unwrap();
            rgb.iter()
                .zip(&edge)
                .map(|(a, b)| (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f32>())
                .sum::<f32>()
        };
        assert!(
            err(Method::MalvarHeCutler) < err(Method::Bilinear),
            "{} vs {}",
            err(Method::MalvarHeCutler),
            err(Method::Bilinear)
        );
    }

    #[test]
    fn bad_inputs_are_typed_errors() {
        assert!(matches!(
            demosaic(&[0.0; 4], 2, 2, PixelFormat::Mono8, Method::Bilinear),
            Err(DemosaicError::NotBayer(_))
        ));
        assert!(matches!(
            demosaic(&[0.0; 5], 2, 2, PixelFormat::BayerRG8, Method::Bilinear),
            Err(DemosaicError::Size { .. })
        ));
        assert!(matches!(
            demosaic(&[0.0; 3], 3, 1, PixelFormat::BayerRG8, Method::Bilinear),
            Err(DemosaicError::TooSmall { .. })
        ));
    }
}
