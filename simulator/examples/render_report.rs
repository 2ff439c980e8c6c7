//! Writes the renderer's results under `docs/results/`: a gallery of what
//! a camera sees (`render-gallery.png`), and render time and error against
//! resolution, samples per pixel and shadow-ray offset (`render-error.md`,
//! `render-error.png`).
//!
//! `cargo run --release -p lightstage-simulator --example render_report [-- OUT_DIR]`

use std::path::{Path, PathBuf};
use std::time::Instant;

use lightstage_plot::machine::Machine;
use lightstage_plot::{Gallery, LegendAt, Plot, Series, Tile};
use lightstage_schemas::{DomeCalibration, SimDomeSpec};
use lightstage_simulator::render::{
    CI_SCALE, EnvMap, LinearImage, RenderOptions, Renderer, SensorConfig, SubjectConfig,
};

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
    let full_lin = r.render_linear(cam, &full, 0).expect("full");
    let g = r.gbuffer(cam, 0).expect("gbuffer");
    let mosaic = r
        .expose(cam, &full_lin, &SensorConfig::default())
        .expect("expose");
    let tiles: Vec<(&str, Vec<u8>)> = vec![
        ("all lights 0.25", tonemap(&full_lin)),
        (
            "one light",
            tonemap(&r.render_linear(cam, &olat, 0).expect("olat")),
        ),
        (
            "group of 5",
            tonemap(&r.render_linear(cam, &group, 0).expect("group")),
        ),
        (
            "env map",
            tonemap(&r.render_envmap(cam, &sky, 0).expect("env")),
        ),
        (
            "moving, t = 1 s",
            tonemap(
                &moving
                    .render_linear(cam, &full, 1_000_000_000)
                    .expect("moving"),
            ),
        ),
        (
            "normals",
            g.normal
                .iter()
                .zip(&g.coverage)
                .flat_map(|(n, c)| n.map(|v| ((v * 0.5 + 0.5) * c * 255.0) as u8))
                .collect(),
        ),
        (
            "sensor mosaic",
            mosaic.iter().flat_map(|v| [*v, *v, *v]).collect(),
        ),
    ];
    Gallery {
        tiles: tiles
            .into_iter()
            .map(|(label, rgb)| Tile {
                label: label.into(),
                width: w as u32,
                height: h as u32,
                rgb,
            })
            .collect(),
    }
    .write_png(&out.join("render-gallery.png"))
    .expect("write the gallery");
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
    // Before the timings, so the load average is the one they ran under.
    let machine = Machine::probe();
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
           reference the default 0.05 mm.\n\n\
         | series | parameter | size | time (ms) | relative RMS error |\n\
         |---|---|---|---|---|\n",
    );
    for r in &rows {
        md.push_str(&format!(
            "| {} | {} | {}x{} | {:.2} | {:.2e} |\n",
            r.series, r.param, r.size.0, r.size.1, r.ms, r.error
        ));
    }
    md.push_str(&format!(
        "\n{}\n\nWhat these rows show (each sentence computed from the table):\n\n{}\n",
        machine.sentence(),
        findings(&rows)
    ));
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

use lightstage_plot::sig3;

/// One sentence per series, from its rows: how error and time move from
/// its first row to its last, and where the error is least.
fn findings(rows: &[Row]) -> String {
    let mut names: Vec<&str> = rows.iter().map(|r| r.series).collect();
    names.dedup();
    let mut out = Vec::new();
    for name in names {
        let mine: Vec<&Row> = rows.iter().filter(|r| r.series == name).collect();
        let (Some(first), Some(last)) = (mine.first(), mine.last()) else {
            continue;
        };
        let Some(best) = mine.iter().min_by(|a, b| a.error.total_cmp(&b.error)) else {
            continue;
        };
        let verb = if last.error < first.error {
            "falls"
        } else {
            "rises"
        };
        out.push(format!(
            "- {name}: from {} to {} the error {verb} from {} to {} and the time goes from {} to {} ms; \
             the least error, {}, is at {}.",
            first.param,
            last.param,
            sig3(first.error),
            sig3(last.error),
            sig3(first.ms),
            sig3(last.ms),
            sig3(best.error),
            best.param
        ));
    }
    out.join("\n")
}

fn plot(rows: &[Row], path: &Path) {
    let series = [
        ("resolution", "resolution, 1/64 to 1/8"),
        ("samples", "samples per pixel at 1/64"),
    ]
    .iter()
    .map(|(key, name)| Series {
        name: (*name).into(),
        points: rows
            .iter()
            .filter(|r| r.series == *key)
            .map(|r| (r.ms, r.error))
            .collect(),
    })
    .collect();
    Plot {
        title: "one Group-5 frame, front camera".into(),
        x_label: "time per frame, ms (log)".into(),
        y_label: "relative RMS error (log)".into(),
        series,
        legend_at: LegendAt::UpperRight,
    }
    .write_png(path)
    .expect("write the plot");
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

#[cfg(test)]
mod tests {
    use super::*;

    fn row(series: &'static str, param: &str, ms: f64, error: f64) -> Row {
        Row {
            series,
            param: param.into(),
            size: (1, 1),
            ms,
            error,
        }
    }

    #[test]
    fn findings_follow_the_rows() {
        let rows = [
            row("shadow offset", "0 mm", 1.0, 0.3),
            row("shadow offset", "0.05 mm", 1.0, 0.001),
            row("shadow offset", "8 mm", 1.0, 0.2),
        ];
        let f = findings(&rows);
        assert!(
            f.contains("from 0 mm to 8 mm the error falls from 0.300 to 0.200"),
            "{f}"
        );
        assert!(f.contains("the least error, 0.00100, is at 0.05 mm"), "{f}");
        let rows = [
            row("samples", "1 spp", 1.0, 0.01),
            row("samples", "36 spp", 30.0, 0.02),
        ];
        let f = findings(&rows);
        assert!(f.contains("the error rises from 0.0100 to 0.0200"), "{f}");
        assert!(f.contains("the least error, 0.0100, is at 1 spp"), "{f}");
        assert_eq!(findings(&[]), "");
    }
}
