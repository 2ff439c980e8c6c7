//! A preview picture of a plan, as plain RGB pixels (encoding is the
//! caller's business, which keeps this crate free of I/O).
//!
//! Top left: a lat-long map of the session's lights coloured by stratum.
//! Top right: the same map coloured by group (Group patterns) or by the
//! order the lights fire in the first cycle, dark to bright (OLAT, Random).
//! Below: the first frames, one small map each, lit lights bright in their
//! stratum's colour, fully-lit frames on a lighter ground; each is numbered
//! with its frame index. Longitude 0 (the face's front, `+z`) is the map's
//! centre, `+x` (the subject's left) to the right, up at the top.

use lightstage_schemas::StepKind;

use crate::plan::Plan;

/// An 8-bit RGB image, row-major, 3 bytes per pixel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RgbImage {
    pub width: u32,
    pub height: u32,
    pub pixels: Vec<u8>,
}

type Rgb = [u8; 3];

const BACKGROUND: Rgb = [28, 28, 32];
const MAP_GROUND: Rgb = [44, 44, 52];
const GRID: Rgb = [62, 62, 72];
const UNLIT: Rgb = [78, 78, 84];
const FULLY_LIT_GROUND: Rgb = [70, 66, 52];
const FULLY_LIT: Rgb = [255, 238, 170];
const INK: Rgb = [220, 220, 220];

/// Eight well-separated colours for the default eight strata.
const STRATUM_COLOURS: [Rgb; 8] = [
    [230, 25, 75],
    [60, 180, 75],
    [255, 225, 25],
    [0, 130, 200],
    [245, 130, 48],
    [145, 30, 180],
    [70, 240, 240],
    [240, 50, 230],
];

fn hsv(h: f64, s: f64, v: f64) -> Rgb {
    let h = h.rem_euclid(1.0) * 6.0;
    let i = h.floor() as i32;
    let f = h - f64::from(i);
    let (p, q, t) = (v * (1.0 - s), v * (1.0 - s * f), v * (1.0 - s * (1.0 - f)));
    let (r, g, b) = match i {
        0 => (v, t, p),
        1 => (q, v, p),
        2 => (p, v, t),
        3 => (p, q, v),
        4 => (t, p, v),
        _ => (v, p, q),
    };
    [(r * 255.0) as u8, (g * 255.0) as u8, (b * 255.0) as u8]
}

fn stratum_colour(s: usize) -> Rgb {
    STRATUM_COLOURS
        .get(s)
        .copied()
        .unwrap_or_else(|| hsv(s as f64 * 0.618_034, 0.8, 0.95))
}

/// Neighbouring groups have neighbouring indexes, so golden-ratio hue steps
/// keep adjacent groups apart in colour.
fn group_colour(g: usize) -> Rgb {
    hsv(
        g as f64 * 0.618_034,
        0.75,
        0.5 + 0.45 * ((g * 7 % 5) as f64 / 4.0),
    )
}

/// 3x5 digits, one row of three bits per entry, top to bottom.
const DIGITS: [[u8; 5]; 10] = [
    [7, 5, 5, 5, 7],
    [2, 6, 2, 2, 7],
    [7, 1, 7, 4, 7],
    [7, 1, 7, 1, 7],
    [5, 5, 7, 1, 1],
    [7, 4, 7, 1, 7],
    [7, 4, 7, 5, 7],
    [7, 1, 1, 1, 1],
    [7, 5, 7, 5, 7],
    [7, 5, 7, 1, 7],
];

struct Canvas {
    image: RgbImage,
}

impl Canvas {
    fn new(width: u32, height: u32) -> Self {
        let mut pixels = Vec::with_capacity((width * height * 3) as usize);
        for _ in 0..width * height {
            pixels.extend_from_slice(&BACKGROUND);
        }
        Self {
            image: RgbImage {
                width,
                height,
                pixels,
            },
        }
    }

    fn set(&mut self, x: i64, y: i64, c: Rgb) {
        if x >= 0 && y >= 0 && (x as u32) < self.image.width && (y as u32) < self.image.height {
            let at = ((y as u32 * self.image.width + x as u32) * 3) as usize;
            self.image.pixels[at..at + 3].copy_from_slice(&c);
        }
    }

    fn rect(&mut self, x: i64, y: i64, w: i64, h: i64, c: Rgb) {
        for yy in y..y + h {
            for xx in x..x + w {
                self.set(xx, yy, c);
            }
        }
    }

    fn disc(&mut self, cx: f64, cy: f64, r: f64, c: Rgb) {
        let (x0, x1) = ((cx - r).floor() as i64, (cx + r).ceil() as i64);
        let (y0, y1) = ((cy - r).floor() as i64, (cy + r).ceil() as i64);
        for y in y0..=y1 {
            for x in x0..=x1 {
                let (dx, dy) = (x as f64 + 0.5 - cx, y as f64 + 0.5 - cy);
                if dx * dx + dy * dy <= r * r {
                    self.set(x, y, c);
                }
            }
        }
    }

    fn number(&mut self, x: i64, y: i64, value: u64, scale: i64, c: Rgb) {
        for (n, ch) in value.to_string().bytes().enumerate() {
            let glyph = DIGITS[usize::from(ch - b'0')];
            for (row, bits) in glyph.iter().enumerate() {
                for col in 0..3 {
                    if bits & (4 >> col) != 0 {
                        let px = x + (n as i64 * 4 + col) * scale;
                        self.rect(px, y + row as i64 * scale, scale, scale, c);
                    }
                }
            }
        }
    }

    /// A lat-long map frame at (x, y) of w x h with 30-degree grid lines.
    fn map(&mut self, x: i64, y: i64, w: i64, h: i64, ground: Rgb) {
        self.rect(x, y, w, h, ground);
        for i in 1..12 {
            self.rect(x + w * i / 12, y, 1, h, GRID);
        }
        for i in 1..6 {
            self.rect(x, y + h * i / 6, w, 1, GRID);
        }
    }
}

fn map_xy(d: [f64; 3], x: i64, y: i64, w: i64, h: i64) -> (f64, f64) {
    let (u, v) = crate::geom::map_point(d);
    (x as f64 + u * w as f64, y as f64 + v * h as f64)
}

/// Renders the preview with the first `frames` frames in the strip.
pub fn render(plan: &Plan, frames: usize) -> RgbImage {
    const MARGIN: i64 = 16;
    const MAP_W: i64 = 720;
    const MAP_H: i64 = 360;
    const PER_ROW: i64 = 8;
    const THUMB_W: i64 = (2 * MAP_W + MARGIN - (PER_ROW - 1) * 8) / PER_ROW;
    const THUMB_H: i64 = THUMB_W / 2;
    let rows = ((frames as u64).div_ceil(PER_ROW as u64) as i64).max(1);
    let width = 3 * MARGIN + 2 * MAP_W;
    let height = 2 * MARGIN + MAP_H + rows * (THUMB_H + 8) + MARGIN;
    let mut canvas = Canvas::new(width as u32, height as u32);
    let dirs = plan.light_directions();
    let n = dirs.len();

    let mut stratum_of = vec![0usize; n];
    for (s, cell) in plan.strata().iter().enumerate() {
        for &i in cell {
            stratum_of[i] = s;
        }
    }
    // Right-hand colouring: by group, or by first firing in cycle one.
    let mut right = vec![UNLIT; n];
    match plan.groups() {
        Some(groups) => {
            for (g, members) in groups.iter().enumerate() {
                for &i in members {
                    right[i] = group_colour(g);
                }
            }
        }
        None => {
            let patterns = plan.patterns_per_cycle().max(1);
            let mut order = 0usize;
            let mut steps = plan.steps();
            while let Some(step) = steps.advance() {
                if step.kind == StepKind::Pattern {
                    if order >= patterns {
                        break;
                    }
                    let t = order as f64 / patterns as f64;
                    for &i in steps.lit() {
                        right[i] = hsv(0.66 - 0.5 * t, 0.85, 0.35 + 0.65 * t);
                    }
                    order += 1;
                }
            }
        }
    }

    let (lx, rx, my) = (MARGIN, 2 * MARGIN + MAP_W, MARGIN);
    canvas.map(lx, my, MAP_W, MAP_H, MAP_GROUND);
    canvas.map(rx, my, MAP_W, MAP_H, MAP_GROUND);
    for i in 0..n {
        let (x, y) = map_xy(dirs[i], lx, my, MAP_W, MAP_H);
        canvas.disc(x, y, 5.0, stratum_colour(stratum_of[i]));
        let (x, y) = map_xy(dirs[i], rx, my, MAP_W, MAP_H);
        canvas.disc(x, y, 5.0, right[i]);
    }

    let mut steps = plan.steps();
    let mut lit = vec![false; n];
    for f in 0..frames as i64 {
        let Some(step) = steps.advance() else { break };
        let tx = MARGIN + (f % PER_ROW) * (THUMB_W + 8);
        let ty = 2 * MARGIN + MAP_H + (f / PER_ROW) * (THUMB_H + 8);
        let fully = step.kind == StepKind::FullyLit;
        canvas.map(
            tx,
            ty,
            THUMB_W,
            THUMB_H,
            if fully { FULLY_LIT_GROUND } else { MAP_GROUND },
        );
        lit.iter_mut().for_each(|l| *l = false);
        for &i in steps.lit() {
            lit[i] = true;
        }
        for i in 0..n {
            let (x, y) = map_xy(dirs[i], tx, ty, THUMB_W, THUMB_H);
            let (colour, r) = match (lit[i], fully) {
                (true, true) => (FULLY_LIT, 1.6),
                (true, false) => (stratum_colour(stratum_of[i]), 3.5),
                (false, _) => (UNLIT, 1.2),
            };
            canvas.disc(x, y, r, colour);
        }
        canvas.number(tx + 4, ty + 4, step.frame, 2, INK);
    }
    canvas.image
}

#[cfg(test)]
mod tests {
    use super::*;
    use lightstage_schemas::{
        DomeCalibration, PatternKind, PatternSpec, SessionConfig, SimDomeSpec, TakeLength,
    };

    #[test]
    fn preview_draws_lit_lights_in_stratum_colours() {
        let dome = DomeCalibration::simulated(&SimDomeSpec::default());
        let mut cfg = SessionConfig::new(
            PatternSpec::new(PatternKind::Group, 5),
            TakeLength::Frames(30),
        );
        cfg.photosensitivity_acknowledged = true;
        let plan = Plan::new(&dome, &cfg).unwrap();
        let img = render(&plan, 24);
        assert_eq!(img.pixels.len(), (img.width * img.height * 3) as usize);
        let count = |c: Rgb| img.pixels.chunks(3).filter(|p| *p == c).count();
        // Every stratum colour appears, and fully-lit frames are drawn.
        for s in 0..8 {
            assert!(count(stratum_colour(s)) > 100, "stratum {s} missing");
        }
        assert!(count(FULLY_LIT) > 0 && count(FULLY_LIT_GROUND) > 0);
    }
}
