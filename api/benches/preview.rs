//! Preview thumbnail of one full 2668 x 4096 BayerRG8 frame at 256 px wide:
//! the API's bin-then-demosaic against demosaicing the whole frame first,
//! medians of the same run. `cargo bench -p lightstage-api --bench preview`.

use std::time::Instant;

use lightstage_api::preview::thumbnail;
use lightstage_api::service::PreviewFrame;
use lightstage_dataset::demosaic::{Method, demosaic};
use lightstage_schemas::PixelFormat;

const RUNS: usize = 7;

/// The machine-readable summary line `docs/regen-figures.sh` collects.
fn summary_line(setup: &str, figures: &[(&str, f64, &str)]) -> String {
    lightstage_plot::bench::summary_line("preview", setup, figures)
}

fn median_ms(runs: usize, mut f: impl FnMut()) -> f64 {
    let mut times: Vec<f64> = (0..runs)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    times.sort_by(f64::total_cmp);
    times[runs / 2]
}

fn main() {
    // `--quick`: one run each, for checking the regeneration script.
    let runs = if std::env::args().any(|a| a == "--quick") {
        1
    } else {
        RUNS
    };
    let (w, h) = (2668usize, 4096usize);
    // A deterministic texture, so nothing is constant-folded.
    let pixels: Vec<u8> = (0..w * h).map(|i| ((i * 7919) % 251) as u8).collect();
    let frame = PreviewFrame {
        camera: 0,
        frame: 0,
        width: w as u32,
        height: h as u32,
        pixel_format: "BayerRG8".into(),
        pixels,
    };
    let binned = median_ms(runs, || {
        let t = thumbnail(&frame, 256).expect("a thumbnail");
        std::hint::black_box(t);
    });
    let full = median_ms(runs, || {
        let raw: Vec<f32> = frame.pixels.iter().map(|&v| f32::from(v)).collect();
        let rgb = demosaic(&raw, w, h, PixelFormat::BayerRG8, Method::Bilinear).expect("demosaic");
        std::hint::black_box(rgb);
    });
    println!(
        "preview 2668x4096 -> 256 px: bin+demosaic+PNG median {binned:.1} ms; \
         full-frame bilinear demosaic alone median {full:.1} ms; ratio {:.1}x ({runs} runs each)",
        full / binned
    );
    println!(
        "{}",
        summary_line(
            &format!("one 2668x4096 BayerRG8 frame to 256 px, medians of {runs} runs"),
            &[
                ("bin + demosaic + PNG (the API's thumbnail)", binned, "ms"),
                ("full-frame bilinear demosaic alone", full, "ms"),
                ("ratio full / binned", full / binned, "x"),
            ],
        )
    );
}
