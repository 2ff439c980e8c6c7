//! Line plots as PNG for the reports under `docs/results/`: the approach of
//! `simulator/examples/render_report.rs` (an RGB canvas, a 3x5 bitmap
//! font, no plotting crate), with axis labels, tick labels and a legend.

use std::io::BufWriter;
use std::path::Path;

use anyhow::Context;

/// Colours of successive series (matplotlib's tab10 order).
pub(crate) const PALETTE: [[u8; 3]; 6] = [
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [214, 39, 40],
    [148, 103, 189],
    [140, 86, 75],
];

struct Canvas {
    w: usize,
    h: usize,
    px: Vec<u8>,
}

fn glyph(ch: char) -> [u8; 5] {
    match ch.to_ascii_uppercase() {
        '0' => [7, 5, 5, 5, 7],
        '1' => [2, 6, 2, 2, 7],
        '2' => [7, 1, 7, 4, 7],
        '3' => [7, 1, 7, 1, 7],
        '4' => [5, 5, 7, 1, 1],
        '5' => [7, 4, 7, 1, 7],
        '6' => [7, 4, 7, 5, 7],
        '7' => [7, 1, 1, 1, 1],
        '8' => [7, 5, 7, 5, 7],
        '9' => [7, 5, 7, 1, 7],
        'A' => [2, 5, 7, 5, 5],
        'B' => [6, 5, 6, 5, 6],
        'C' => [3, 4, 4, 4, 3],
        'D' => [6, 5, 5, 5, 6],
        'E' => [7, 4, 6, 4, 7],
        'F' => [7, 4, 6, 4, 4],
        'G' => [3, 4, 5, 5, 3],
        'H' => [5, 5, 7, 5, 5],
        'I' => [7, 2, 2, 2, 7],
        'J' => [1, 1, 1, 5, 2],
        'K' => [5, 5, 6, 5, 5],
        'L' => [4, 4, 4, 4, 7],
        'M' => [5, 7, 7, 5, 5],
        'N' => [6, 5, 5, 5, 5],
        'O' => [2, 5, 5, 5, 2],
        'P' => [6, 5, 6, 4, 4],
        'Q' => [2, 5, 5, 6, 3],
        'R' => [6, 5, 6, 5, 5],
        'S' => [3, 4, 2, 1, 6],
        'T' => [7, 2, 2, 2, 2],
        'U' => [5, 5, 5, 5, 7],
        'V' => [5, 5, 5, 5, 2],
        'W' => [5, 5, 7, 7, 5],
        'X' => [5, 5, 2, 5, 5],
        'Y' => [5, 5, 2, 2, 2],
        'Z' => [7, 1, 2, 4, 7],
        '.' => [0, 0, 0, 0, 2],
        ',' => [0, 0, 0, 2, 4],
        '-' => [0, 0, 7, 0, 0],
        '+' => [0, 2, 7, 2, 0],
        '=' => [0, 7, 0, 7, 0],
        '/' => [1, 1, 2, 4, 4],
        ':' => [0, 2, 0, 2, 0],
        '(' => [1, 2, 2, 2, 1],
        ')' => [4, 2, 2, 2, 4],
        '%' => [5, 1, 2, 4, 5],
        '^' => [2, 5, 0, 0, 0],
        '_' => [0, 0, 0, 0, 7],
        '>' => [4, 2, 1, 2, 4],
        '<' => [1, 2, 4, 2, 1],
        _ => [0; 5],
    }
}

/// Width in pixels of `s` as [`Canvas::text`] draws it.
fn text_width(s: &str) -> i64 {
    s.chars().count() as i64 * 8
}

impl Canvas {
    fn new(w: usize, h: usize) -> Self {
        Self {
            w,
            h,
            px: vec![255; w * h * 3],
        }
    }

    fn set(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as usize) < self.w && (y as usize) < self.h {
            let i = (y as usize * self.w + x as usize) * 3;
            self.px[i..i + 3].copy_from_slice(&c);
        }
    }

    fn line(&mut self, (x0, y0): (f64, f64), (x1, y1): (f64, f64), c: [u8; 3]) {
        let n = (x1 - x0).abs().max((y1 - y0).abs()).ceil().max(1.0) as usize;
        for i in 0..=n {
            let t = i as f64 / n as f64;
            let (x, y) = (x0 + (x1 - x0) * t, y0 + (y1 - y0) * t);
            // Two pixels thick, so lines read at a glance.
            self.set(x.round() as i64, y.round() as i64, c);
            self.set(x.round() as i64, y.round() as i64 + 1, c);
        }
    }

    fn marker(&mut self, (x, y): (f64, f64), c: [u8; 3]) {
        for dy in -3..=3 {
            for dx in -3..=3 {
                self.set(x.round() as i64 + dx, y.round() as i64 + dy, c);
            }
        }
    }

    /// 3x5 glyphs scaled 2x: 8 pixels per character, 10 high.
    fn text(&mut self, x: i64, y: i64, s: &str, c: [u8; 3]) {
        for (k, ch) in s.chars().enumerate() {
            for (r, bits) in glyph(ch).iter().enumerate() {
                for b in 0..3 {
                    if bits & (4 >> b) != 0 {
                        for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                            self.set(x + (k as i64 * 4 + b) * 2 + dx, y + r as i64 * 2 + dy, c);
                        }
                    }
                }
            }
        }
    }

    fn write(&self, path: &Path) -> anyhow::Result<()> {
        let file = std::fs::File::create(path).with_context(|| path.display().to_string())?;
        let mut enc = png::Encoder::new(BufWriter::new(file), self.w as u32, self.h as u32);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header()?;
        w.write_image_data(&self.px)?;
        w.finish()?;
        Ok(())
    }
}

/// One line of a plot.
#[derive(Debug, Clone)]
pub(crate) struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
}

/// A line plot with log10 axes (tick labels are decades, `1e-2`).
#[derive(Debug, Clone)]
pub(crate) struct Plot {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
}

impl Plot {
    pub(crate) fn write(&self, path: &Path) -> anyhow::Result<()> {
        let (w, h) = (760.0, 480.0);
        let (left, right, top, bottom) = (80.0, 20.0, 40.0, 60.0);
        let mut c = Canvas::new(w as usize, h as usize);
        let pts: Vec<(f64, f64)> = self
            .series
            .iter()
            .flat_map(|s| s.points.iter().copied())
            .filter(|(x, y)| *x > 0.0 && *y > 0.0 && x.is_finite() && y.is_finite())
            .map(|(x, y)| (x.log10(), y.log10()))
            .collect();
        let range = |f: fn(&(f64, f64)) -> f64| {
            let lo = pts.iter().map(f).fold(f64::MAX, f64::min);
            let hi = pts.iter().map(f).fold(f64::MIN, f64::max);
            if pts.is_empty() {
                (0.0, 1.0)
            } else {
                (lo.floor(), hi.ceil().max(lo.floor() + 1.0))
            }
        };
        let (x0, x1) = range(|p| p.0);
        let (y0, y1) = range(|p| p.1);
        let sx = |v: f64| left + (v - x0) / (x1 - x0) * (w - left - right);
        let sy = |v: f64| h - bottom - (v - y0) / (y1 - y0) * (h - top - bottom);
        let black = [0, 0, 0];
        let grey = [225, 225, 225];
        let mut t = x0;
        while t <= x1 + 1e-9 {
            c.line((sx(t), top), (sx(t), h - bottom), grey);
            c.line((sx(t), h - bottom), (sx(t), h - bottom + 6.0), black);
            let label = decade(t);
            c.text(
                sx(t) as i64 - text_width(&label) / 2,
                (h - bottom + 10.0) as i64,
                &label,
                black,
            );
            t += 1.0;
        }
        let mut t = y0;
        while t <= y1 + 1e-9 {
            c.line((left, sy(t)), (w - right, sy(t)), grey);
            c.line((left - 6.0, sy(t)), (left, sy(t)), black);
            let label = decade(t);
            c.text(
                (left - 10.0) as i64 - text_width(&label),
                sy(t) as i64 - 5,
                &label,
                black,
            );
            t += 1.0;
        }
        c.line((left, h - bottom), (w - right, h - bottom), black);
        c.line((left, h - bottom), (left, top), black);
        c.text(
            ((left + w - right) / 2.0) as i64 - text_width(&self.x_label) / 2,
            (h - 22.0) as i64,
            &self.x_label,
            black,
        );
        c.text(10, 12, &format!("Y: {}", self.y_label), black);
        c.text(
            (w - right) as i64 - text_width(&self.title),
            12,
            &self.title,
            [90, 90, 90],
        );
        for (i, s) in self.series.iter().enumerate() {
            let colour = PALETTE[i % PALETTE.len()];
            let p: Vec<(f64, f64)> = s
                .points
                .iter()
                .filter(|(x, y)| *x > 0.0 && *y > 0.0 && x.is_finite() && y.is_finite())
                .map(|(x, y)| (sx(x.log10()), sy(y.log10())))
                .collect();
            for pair in p.windows(2) {
                c.line(pair[0], pair[1], colour);
            }
            for q in &p {
                c.marker(*q, colour);
            }
        }
        // Legend, top right inside the axes.
        let longest = self
            .series
            .iter()
            .map(|s| text_width(&s.name))
            .max()
            .unwrap_or(0);
        let lx = (w - right) as i64 - longest - 40;
        let ly = top as i64 + 8;
        let box_h = self.series.len() as i64 * 16 + 8;
        for y in ly - 4..ly - 4 + box_h {
            for x in lx - 8..(w - right) as i64 - 4 {
                c.set(x, y, [250, 250, 250]);
            }
        }
        for (i, s) in self.series.iter().enumerate() {
            let colour = PALETTE[i % PALETTE.len()];
            let y = ly + i as i64 * 16;
            c.line(
                (lx as f64, y as f64 + 4.0),
                (lx as f64 + 20.0, y as f64 + 4.0),
                colour,
            );
            c.marker((lx as f64 + 10.0, y as f64 + 4.0), colour);
            c.text(lx + 28, y, &s.name, black);
        }
        c.write(path)
    }
}

fn decade(t: f64) -> String {
    let t = t.round() as i64;
    match t {
        0 => "1".into(),
        1 => "10".into(),
        2 => "100".into(),
        _ => format!("1e{t}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_plot_is_a_png_of_the_canvas_size_with_series_colours() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("p.png");
        Plot {
            title: "test".into(),
            x_label: "ms".into(),
            y_label: "error".into(),
            series: vec![
                Series {
                    name: "a".into(),
                    points: vec![(1.0, 0.1), (10.0, 0.01)],
                },
                Series {
                    name: "b".into(),
                    points: vec![(2.0, 0.5), (0.0, 1.0)],
                },
            ],
        }
        .write(&path)
        .unwrap();
        let decoder =
            png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&path).unwrap()));
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        assert_eq!((info.width, info.height), (760, 480));
        let has = |c: [u8; 3]| buf.chunks_exact(3).any(|p| p == c);
        assert!(has(PALETTE[0]) && has(PALETTE[1]) && has([0, 0, 0]));
    }
}
