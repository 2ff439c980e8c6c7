//! Writes the renderer's results under `docs/results/`: a gallery of what
//! a camera sees (`render-gallery.png`), and render time and error against
//! resolution, samples per pixel and shadow-ray offset (`render-error.md`,
//! `render-error.png`).
//!
//! `cargo run --release -p lightstage-simulator --example render_report [-- OUT_DIR]`

use std::path::{Path, PathBuf};
use std::time::Instant;

use lightstage_schemas::{DomeCalibration, SimDomeSpec};
use lightstage_simulator::render::{
    CI_SCALE, EnvMap, LinearImage, RenderOptions, Renderer, SensorConfig, SubjectConfig,
};

/// An RGB8 canvas.
struct Canvas {
    w: usize,
    h: usize,
    px: Vec<u8>,
}

impl Canvas {
    fn new(w: usize, h: usize, bg: [u8; 3]) -> Self {
        Self {
            w,
            h,
            px: (0..w * h).flat_map(|_| bg).collect(),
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
            self.set(
                (x0 + (x1 - x0) * t).round() as i64,
                (y0 + (y1 - y0) * t).round() as i64,
                c,
            );
        }
    }
    fn dot(&mut self, (x, y): (f64, f64), c: [u8; 3]) {
        for dy in -3..=3 {
            for dx in -3..=3 {
                self.set(x.round() as i64 + dx, y.round() as i64 + dy, c);
            }
        }
    }
    /// Text in a 3x5 capitals font, scaled 2x (8 px a character).
    fn text(&mut self, x: i64, y: i64, s: &str, c: [u8; 3]) {
        for (k, ch) in s.chars().enumerate() {
            let rows: [u8; 5] = match ch.to_ascii_uppercase() {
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
                '.' => [0, 0, 0, 0, 2],
                '-' => [0, 0, 7, 0, 0],
                '/' => [1, 1, 2, 4, 4],
                '(' => [1, 2, 2, 2, 1],
                ')' => [4, 2, 2, 2, 4],
                ',' => [0, 0, 0, 2, 4],
                ':' => [0, 2, 0, 2, 0],
                '=' => [0, 7, 0, 7, 0],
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
                _ => [0; 5],
            };
            for (r, bits) in rows.iter().enumerate() {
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
    fn blit(&mut self, x0: usize, y0: usize, w: usize, h: usize, rgb: &[u8]) {
        for y in 0..h {
            for x in 0..w {
                let i = (y * w + x) * 3;
                self.set(
                    (x0 + x) as i64,
                    (y0 + y) as i64,
                    [rgb[i], rgb[i + 1], rgb[i + 2]],
                );
            }
        }
    }
    fn write(&self, path: &Path) {
        let file = std::fs::File::create(path).expect("create the PNG");
        let mut enc =
            png::Encoder::new(std::io::BufWriter::new(file), self.w as u32, self.h as u32);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header().expect("PNG header");
        w.write_image_data(&self.px).expect("PNG data");
    }
}

/// Linear to sRGB-ish 8 bit, scaled so the 99th percentile is white.
fn tonemap(img: &LinearImage) -> Vec<u8> {
    let mut v: Vec<f32> = img.rgb.iter().copied().filter(|v| *v > 0.0).collect();
    v.sort_by(f32::total_cmp);
    let white = v.get(v.len() * 99 / 100).copied().unwrap_or(1.0).max(1e-12);
    img.rgb
        .iter()
        .map(|x| ((x / white).clamp(0.0, 1.0).powf(1.0 / 2.2) * 255.0).round() as u8)
        .collect()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Relative RMS error of `img` against `reference` rendered at a finer
/// grid: each reference pixel is averaged into the test pixel its centre
/// falls in (an area average, valid for any ratio of sizes).
fn rel_rmse(img: &LinearImage, reference: &LinearImage) -> f64 {
    let (w, h) = (img.width as usize, img.height as usize);
    let (rw, rh) = (reference.width as usize, reference.height as usize);
    let mut sum = vec![0.0f64; w * h * 3];
    let mut count = vec![0u32; w * h];
    for y in 0..rh {
        let ty = ((y as f64 + 0.5) * h as f64 / rh as f64) as usize;
        for x in 0..rw {
            let tx = ((x as f64 + 0.5) * w as f64 / rw as f64) as usize;
            let j = ty.min(h - 1) * w + tx.min(w - 1);
            count[j] += 1;
            for c in 0..3 {
                sum[j * 3 + c] += f64::from(reference.rgb[(y * rw + x) * 3 + c]);
            }
        }
    }
    let (mut num, mut den) = (0.0, 0.0);
    for j in 0..w * h {
        for c in 0..3 {
            let r = sum[j * 3 + c] / f64::from(count[j].max(1));
            let d = f64::from(img.rgb[j * 3 + c]) - r;
            num += d * d;
            den += r * r;
        }
    }
    (num / den.max(1e-30)).sqrt()
}

fn front_camera(dome: &DomeCalibration) -> u32 {
    dome.cameras
        .iter()
        .max_by(|a, b| a.position_mm()[2].total_cmp(&b.position_mm()[2]))
        .map_or(0, |c| c.id)
}

/// The five lights nearest a direction.
fn nearest_lights(dome: &DomeCalibration, dir: [f64; 3], k: usize) -> Vec<(u32, f32)> {
    let mut v: Vec<(f64, u32)> = dome
        .lights
        .iter()
        .map(|l| {
            let p = l.position_mm;
            let n = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
            (-(p[0] * dir[0] + p[1] * dir[1] + p[2] * dir[2]) / n, l.id)
        })
        .collect();
    v.sort_by(|a, b| a.0.total_cmp(&b.0));
    v.iter().take(k).map(|&(_, id)| (id, 1.0)).collect()
}

fn gallery(dome: &DomeCalibration, out: &Path) {
    let cam = front_camera(dome);
    let scale = 1.0 / 8.0;
    let r = Renderer::new(dome, SubjectConfig::static_neutral(), scale).expect("renderer");
    let side = r.camera_view(cam).expect("camera");
    let (w, h) = (side.width as usize, side.height as usize);
    let olat = nearest_lights(dome, [0.6, 0.5, 0.6], 1);
    let group = nearest_lights(dome, [-0.7, 0.2, 0.7], 5);
    let full: Vec<(u32, f32)> = dome.lights.iter().map(|l| (l.id, 0.25)).collect();
    let sky = EnvMap::new(
        64,
        32,
        (0..64 * 32)
            .flat_map(|i| {
                let row = i / 64;
                let col = i % 64;
                // A bright warm patch up and to the subject's right, a blue sky.
                if row < 10 && (20..28).contains(&col) {
                    [30.0, 24.0, 16.0]
                } else if row < 16 {
                    [0.2, 0.3, 0.5]
                } else {
                    [0.05, 0.04, 0.03]
                }
            })
            .collect(),
    )
    .expect("env map");
    let moving = Renderer::new(dome, SubjectConfig::moving(), scale).expect("renderer");
    let tiles: Vec<Vec<u8>> = vec![
        tonemap(&r.render_linear(cam, &full, 0).expect("full")),
        tonemap(&r.render_linear(cam, &olat, 0).expect("olat")),
        tonemap(&r.render_linear(cam, &group, 0).expect("group")),
        tonemap(&r.render_envmap(cam, &sky, 0).expect("env")),
        tonemap(
            &moving
                .render_linear(cam, &full, 1_000_000_000)
                .expect("moving"),
        ),
        {
            let g = r.gbuffer(cam, 0).expect("gbuffer");
            g.normal
                .iter()
                .zip(&g.coverage)
                .flat_map(|(n, c)| n.map(|v| ((v * 0.5 + 0.5) * c * 255.0) as u8))
                .collect()
        },
        {
            let lin = r.render_linear(cam, &full, 0).expect("full");
            let mosaic = r
                .expose(cam, &lin, &SensorConfig::default())
                .expect("expose");
            mosaic.iter().flat_map(|v| [*v, *v, *v]).collect()
        },
    ];
    let mut canvas = Canvas::new((w + 4) * tiles.len(), h + 4, [40, 40, 40]);
    for (i, t) in tiles.iter().enumerate() {
        canvas.blit(2 + i * (w + 4), 2, w, h, t);
    }
    canvas.write(&out.join("render-gallery.png"));
}

struct Row {
    series: &'static str,
    param: String,
    size: (u32, u32),
    ms: f64,
    error: f64,
}

/// Median time of `runs` fresh renders of one frame (no caches: a new
/// renderer each time, so geometry and shadows are counted).
fn timed(
    dome: &DomeCalibration,
    scale: f64,
    opts: RenderOptions,
    cam: u32,
    lights: &[(u32, f32)],
    runs: usize,
) -> (LinearImage, f64) {
    let mut times = Vec::new();
    let mut img = None;
    for _ in 0..runs {
        let r = Renderer::with_options(dome, SubjectConfig::static_neutral(), scale, opts)
            .expect("renderer");
        let t = Instant::now();
        let i = r.render_linear(cam, lights, 0).expect("render");
        times.push(t.elapsed().as_secs_f64() * 1e3);
        img = Some(i);
    }
    (img.expect("at least one run"), median(times))
}

fn error_study(dome: &DomeCalibration, out: &Path) {
    let cam = front_camera(dome);
    let lights = nearest_lights(dome, [-0.7, 0.2, 0.7], 5);
    let base = RenderOptions::default();
    let mut rows = Vec::new();

    let (reference, _) = timed(
        dome,
        0.25,
        RenderOptions {
            samples_per_axis: 2,
            ..base
        },
        cam,
        &lights,
        1,
    );
    for (name, s) in [("1/64", 64.0), ("1/32", 32.0), ("1/16", 16.0), ("1/8", 8.0)] {
        let (img, ms) = timed(dome, 1.0 / s, base, cam, &lights, 5);
        rows.push(Row {
            series: "resolution",
            param: format!("scale {name}"),
            size: (img.width, img.height),
            ms,
            error: rel_rmse(&img, &reference),
        });
    }

    let (reference, _) = timed(
        dome,
        CI_SCALE,
        RenderOptions {
            samples_per_axis: 12,
            ..base
        },
        cam,
        &lights,
        1,
    );
    for n in [1u32, 2, 3, 4, 6] {
        let opts = RenderOptions {
            samples_per_axis: n,
            ..base
        };
        let (img, ms) = timed(dome, CI_SCALE, opts, cam, &lights, 5);
        rows.push(Row {
            series: "samples",
            param: format!("{} spp", n * n),
            size: (img.width, img.height),
            ms,
            error: rel_rmse(&img, &reference),
        });
    }

    let (reference, _) = timed(
        dome,
        CI_SCALE,
        RenderOptions {
            samples_per_axis: 4,
            ..base
        },
        cam,
        &lights,
        1,
    );
    for eps in [0.0f32, 0.0005, 0.005, 0.05, 0.5, 2.0, 8.0] {
        let opts = RenderOptions {
            samples_per_axis: 4,
            shadow_epsilon_mm: eps,
            ..base
        };
        let (img, ms) = timed(dome, CI_SCALE, opts, cam, &lights, 3);
        rows.push(Row {
            series: "shadow offset",
            param: format!("{eps} mm"),
            size: (img.width, img.height),
            ms,
            error: rel_rmse(&img, &reference),
        });
    }

    let mut md = String::from(
        "# Render time and error\n\n\
         Written by `cargo run --release -p lightstage-simulator --example render_report`.\n\
         One Group-5 frame (the five lights nearest the subject's front right) of the\n\
         front camera, static subject. Time: median of fresh renders (a new renderer\n\
         each run, so primary rays, shadow rays and shading are all counted), one\n\
         core. Error: relative RMS over the RGB pixels against a reference, the\n\
         reference area-averaged into each test pixel.\n\n\
         - resolution: reference scale 1/4 with 4 samples per pixel;\n\
         - samples: CI scale (1/64) with n x n stratified samples per pixel,\n  \
           reference 144 spp;\n\
         - shadow offset: CI scale, 16 spp, shadow-ray origin offset along the normal,\n  \
           reference the default 0.05 mm. Too small an offset lets f32 rounding\n  \
           shadow a surface by itself (acne); too large leaks light through thin parts\n  \
           and misses contact shadows.\n\n\
         | series | parameter | size | time (ms) | relative RMS error |\n\
         |---|---|---|---|---|\n",
    );
    for r in &rows {
        md.push_str(&format!(
            "| {} | {} | {}x{} | {:.2} | {:.2e} |\n",
            r.series, r.param, r.size.0, r.size.1, r.ms, r.error
        ));
    }
    md.push_str(
        "\n![error against time](render-error.png)\n\n\
         The plot: relative RMS error against time per frame, both on log\n\
         scales; blue: the resolution series, orange: samples per pixel at\n\
         CI scale (the legend and axis labels are in the image).\n",
    );
    std::fs::write(out.join("render-error.md"), md).expect("write the table");
    plot(&rows, &out.join("render-error.png"));
    for r in &rows {
        println!(
            "{:14} {:10} {:>4}x{:<4} {:9.2} ms  error {:.3e}",
            r.series, r.param, r.size.0, r.size.1, r.ms, r.error
        );
    }
}

fn plot(rows: &[Row], path: &Path) {
    let (w, h) = (640.0, 440.0);
    let (left, right, top, bottom) = (70.0, 20.0, 44.0, 56.0);
    let mut c = Canvas::new(w as usize, h as usize, [255, 255, 255]);
    let pts: Vec<&Row> = rows
        .iter()
        .filter(|r| r.series != "shadow offset" && r.error > 0.0)
        .collect();
    let lx = |r: &Row| r.ms.max(1e-3).log10();
    let ly = |r: &Row| r.error.log10();
    let (x0, x1) = (
        pts.iter().map(|r| lx(r)).fold(f64::MAX, f64::min).floor(),
        pts.iter().map(|r| lx(r)).fold(f64::MIN, f64::max).ceil(),
    );
    let (y0, y1) = (
        pts.iter().map(|r| ly(r)).fold(f64::MAX, f64::min).floor(),
        pts.iter().map(|r| ly(r)).fold(f64::MIN, f64::max).ceil(),
    );
    let sx = |v: f64| left + (v - x0) / (x1 - x0).max(1e-9) * (w - left - right);
    let sy = |v: f64| h - bottom - (v - y0) / (y1 - y0).max(1e-9) * (h - top - bottom);
    let black = [0, 0, 0];
    c.line((left, h - bottom), (w - right, h - bottom), black);
    c.line((left, h - bottom), (left, top), black);
    // Decades, labelled with their values.
    let decade = |t: f64| {
        if t >= 0.0 {
            format!("{}", 10f64.powi(t as i32))
        } else {
            format!("{:.*}", (-t) as usize, 10f64.powi(t as i32))
        }
    };
    let mut t = x0;
    while t <= x1 + 1e-9 {
        c.line((sx(t), h - bottom), (sx(t), h - bottom + 6.0), black);
        let label = decade(t);
        c.text(
            sx(t) as i64 - 4 * label.len() as i64,
            (h - bottom + 10.0) as i64,
            &label,
            black,
        );
        t += 1.0;
    }
    let mut t = y0;
    while t <= y1 + 1e-9 {
        c.line((left - 6.0, sy(t)), (left, sy(t)), black);
        c.text(4, sy(t) as i64 - 5, &decade(t), black);
        t += 1.0;
    }
    let x_label = "time per frame, ms (log scale)";
    c.text(
        ((left + w - right) / 2.0) as i64 - 4 * x_label.len() as i64,
        (h - 22.0) as i64,
        x_label,
        black,
    );
    c.text(4, 12, "relative RMS error (log scale)", black);
    let series_list = [
        ("resolution", "resolution, 1/64 to 1/8", [31, 119, 180]),
        ("samples", "samples per pixel at 1/64", [255, 127, 14]),
    ];
    for (k, (_, label, colour)) in series_list.iter().enumerate() {
        let (lx0, ly0) = (w - right - 250.0, top + 10.0 + 18.0 * k as f64);
        c.line((lx0, ly0), (lx0 + 24.0, ly0), *colour);
        c.dot((lx0 + 12.0, ly0), *colour);
        c.text((lx0 + 32.0) as i64, ly0 as i64 - 5, label, black);
    }
    for (series, _, colour) in series_list {
        let s: Vec<(f64, f64)> = pts
            .iter()
            .filter(|r| r.series == series)
            .map(|r| (sx(lx(r)), sy(ly(r))))
            .collect();
        for pair in s.windows(2) {
            c.line(pair[0], pair[1], colour);
        }
        for p in &s {
            c.dot(*p, colour);
        }
    }
    c.write(path);
}

fn main() {
    let out: PathBuf = std::env::args().nth(1).map_or_else(
        || PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../docs/results"),
        PathBuf::from,
    );
    std::fs::create_dir_all(&out).expect("create the output directory");
    let dome = DomeCalibration::simulated(&SimDomeSpec::default());
    gallery(&dome, &out);
    if std::env::args().nth(2).as_deref() != Some("--gallery-only") {
        error_study(&dome, &out);
    }
    println!("wrote {}", out.display());
}
